"""One run of mpirecon: the pipeline (pipeline.py: the sequence of stages over one run context,
the only module that sequences them), the work directory and its kept chunks (workdir.py,
held.py), per-chunk time limits (timelimit.py), per-chunk logs (chunklog.py) and the fault
injection the tests use (faults.py)."""
