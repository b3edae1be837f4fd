"""mpirecon: distributed surface reconstruction of very large point clouds with MPI."""

__version__ = "0.1.0"
