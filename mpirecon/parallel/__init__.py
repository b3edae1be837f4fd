"""What every collective part of mpirecon shares: agreeing on errors across ranks and running
on the root (collective.py), streaming chunk meshes to rank 0 (streaming.py), HDF5 files
written by all ranks atomically (h5files.py), progress lines (progress.py), facts about the
node, the launch and the process (node.py) and each rank's timeline of stages (timeline.py)."""
