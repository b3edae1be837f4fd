"""Geometry on numbers and arrays, with no MPI and no files: boxes, the grid of chunks and its
k-d splits, the assignment of chunks to ranks; mesh arrays and their topology (edges, borders,
manifoldness); exact clipping at a box; point spacing; point-to-mesh distances. Every other
layer builds on these; they import nothing of mpirecon but its errors."""
