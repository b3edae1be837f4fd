"""The plan of a run, made on rank 0 before any point is read: the cost and memory models
(costmodel.py), the grid, the assignment of chunks to ranks, and the refusal of a plan that does
not fit the memory (plan.py). No MPI."""
