"""The external distributed solver (Kazhdan and Hoppe's PoissonRecon server and clients): its
programs and file formats (programs.py), the pure slab arithmetic (slabs.py), its processes on
the ranks (processes.py), cutting its mesh back into the chunks (cut.py), and the collective
solve that ties them together (solve.py, which takes a communicator)."""
