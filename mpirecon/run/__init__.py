"""One run of mpirecon, over one run context (context.py): the pipeline (pipeline.py:
reconstruct and merge, the sequence of the stages), this rank's chunks through their two stages
(stages.py), the merged mesh written (write.py), the coverage and the report (finish.py); the
work directory and its kept chunks (workdir.py, held.py), per-chunk time limits (timelimit.py),
per-chunk logs (chunklog.py) and the fault injection the tests use (faults.py)."""
