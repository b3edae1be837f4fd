"""The LiDAR class of each vertex of a chunk's mesh, from the points nearest it, and the ASPRS
names of the classes (LAS 1.4, point formats 6 to 10).

A vertex takes the class that most of its CLASS_NEIGHBOURS nearest points have (ties: the
class of the nearest of the tied), so that a stray point (a bird over a roof, a wire above
the ground) does not decide it; the points are the chunk's, as the run read them (its filters
applied). Pure numpy and scipy; no MPI."""

from __future__ import annotations

import numpy as np

CLASS_NEIGHBOURS = 8
BLOCK = 100_000  # vertices a query at a time (k x k bytes each while counting)

# ASPRS LAS 1.4 R15, Table 17 (point formats 6-10); 19-63 reserved, 64-255 user-definable
ASPRS_CLASSES = {
    0: "Created, never classified", 1: "Unclassified", 2: "Ground", 3: "Low Vegetation",
    4: "Medium Vegetation", 5: "High Vegetation", 6: "Building", 7: "Low Point (noise)",
    8: "Reserved", 9: "Water", 10: "Rail", 11: "Road Surface", 12: "Reserved",
    13: "Wire - Guard (Shield)", 14: "Wire - Conductor (Phase)", 15: "Transmission Tower",
    16: "Wire-structure Connector (Insulator)", 17: "Bridge Deck", 18: "High Noise",
}


def class_name(code: int) -> str:
    if code in ASPRS_CLASSES:
        return ASPRS_CLASSES[code]
    return "Reserved" if code < 64 else f"User Definable {code}"


def vertex_classes(vertices: np.ndarray, points: np.ndarray, classes: np.ndarray,
                   k: int = CLASS_NEIGHBOURS) -> np.ndarray:
    """Each vertex's class: the majority of the classes of its ``k`` nearest ``points`` (3-D),
    a tie going to the class of the nearest of the tied; 1 (unclassified) without points."""
    if len(vertices) == 0 or len(points) == 0:
        return np.full(len(vertices), 1, dtype=np.uint8)
    from scipy.spatial import cKDTree

    k = min(k, len(points))
    tree, out = cKDTree(points), np.empty(len(vertices), dtype=np.uint8)
    for start in range(0, len(vertices), BLOCK):  # k x k comparisons a vertex: in blocks
        _, nearest = tree.query(vertices[start:start + BLOCK], k=k)
        votes = np.asarray(classes, dtype=np.uint8)[nearest.reshape(-1, k)]
        # how many of the k share each one's class; the first (nearest) of the most wins
        counts = (votes[:, :, None] == votes[:, None, :]).sum(axis=2)
        out[start:start + len(votes)] = votes[np.arange(len(votes)), counts.argmax(axis=1)]
    return out
