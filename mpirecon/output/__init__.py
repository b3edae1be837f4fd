"""The run's deliverables: the merged mesh as PLY (ply.py) or HDF5 (mesh_h5.py), tiles
(tiles.py), reading a mesh back (read.py), the report (report.py) and the pictures
(pictures.py). Every file is written under a temporary name and renamed (atomic.py); the
writers of merged outputs take a communicator."""
