"""From a chunk's points to its surface, with no MPI: normals, the methods (screened Poisson,
ball pivoting, alpha shapes), the one lattice all chunks solve on, the trims, the two stages of
a chunk (chunk.py: its surface, then trimmed and clipped), and how much of its input a mesh
covers."""
