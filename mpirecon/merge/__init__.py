"""Making one mesh of the chunks, on rank 0 from the small data the chunks send: zipping the
seams of chunks solved alone (seams.py, stitch.py), welding (weld.py), where each chunk goes in
the merged mesh (layout.py), the merge plan (plan.py), and the merged mesh's figures put
together from per-chunk pieces (quality.py). No MPI."""
