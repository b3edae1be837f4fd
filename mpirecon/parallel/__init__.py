"""What every collective part of mpirecon shares: agreeing on errors across ranks and running
on the root (collective.py), streaming chunk meshes to rank 0 (streaming.py), HDF5 files
written by all ranks atomically (h5files.py), progress lines (progress.py), and facts about the
node and the launch (node.py)."""
