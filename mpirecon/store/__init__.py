"""The point store: its HDF5 format (format.py), reading boxes of it (reader.py), building it
from LAS/LAZ/PLY/XYZ/NPY files on many ranks in bounded memory (ingest.py, inputs.py), and the
filters applied to the points as a chunk reads them (filters.py). Ingest and reads take a
communicator; the rest is pure."""
