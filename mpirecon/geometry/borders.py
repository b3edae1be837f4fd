"""A chunk mesh's borders on the planes it shares with its neighbours: which sides face a
neighbour, the boundary polylines lying exactly on each such plane (SeamCurves), the vertices at
interior grid corners, and the edges along which the surface folds on a plane.

Stage 2 of a chunk (surface/chunk.py) computes them; the zipper and the weld (merge/) use them.
Pure numpy.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .grid import Chunk
from .mesh import Mesh
from .topology import chains_from_edges, directed_boundary_edges, edge_use_counts

SIDE_AXIS = {"xmin": 0, "xmax": 0, "ymin": 1, "ymax": 1}


@dataclass
class SeamCurves:
    """One side of a seam: polylines of local vertex indices and their (t, z) coordinates in
    the plane (t: the horizontal coordinate along the seam). Usually one chunk's border on one
    of its sides; joined (``join_sides``), the borders of several chunks on one plane (the
    column line of a k-d split), each chain then with its own chunk in ``chain_chunks``."""

    chunk: int
    side: str
    chains: list[np.ndarray]
    coords: list[np.ndarray]   # per chain, (len, 2) float64
    value: float = 0.0         # where the plane is, on the side's axis
    chain_chunks: list[int] | None = None  # per chain; None: every chain is ``chunk``'s

    def chunk_of(self, k: int) -> int:
        return self.chunk if self.chain_chunks is None else self.chain_chunks[k]

    def positions(self) -> dict[tuple[int, int], np.ndarray]:
        """(chunk, local vertex) -> x, y, z of every vertex on these polylines."""
        axis = SIDE_AXIS[self.side]
        out = {}
        for k, (chain, tz) in enumerate(zip(self.chains, self.coords)):
            chunk = self.chunk_of(k)
            for v, (t, z) in zip(chain.tolist(), tz.tolist()):
                xyz = [0.0, 0.0, z]
                xyz[axis], xyz[1 - axis] = self.value, t
                out[(chunk, v)] = np.array(xyz)
        return out


@dataclass
class ChunkBorders:
    """What the merge plan needs of one finished chunk's edges: its seam polylines per side
    (SeamCurves; merge "zip" of chunks solved alone), its vertices at interior grid corners,
    the seam-plane edges two of its own triangles use, and, for a cut of the one distributed
    mesh, its vertices that other chunks also hold (local indices, indices in that mesh)."""

    chunk: int
    seams: dict = field(default_factory=dict)     # side -> SeamCurves
    corners: dict = field(default_factory=dict)   # (x, y) of a corner -> {(chunk, vertex)}
    folds: list = field(default_factory=list)     # (u, v) local vertex pairs
    shared: tuple | None = None


def join_sides(sides: list[SeamCurves]) -> SeamCurves:
    """Several chunks' borders on one plane as one side of a seam (their chains together)."""
    if len(sides) == 1:
        return sides[0]
    chains, coords, owners = [], [], []
    for side in sides:
        for k, (chain, tz) in enumerate(zip(side.chains, side.coords)):
            chains.append(chain)
            coords.append(tz)
            owners.append(side.chunk_of(k))
    return SeamCurves(sides[0].chunk, sides[0].side, chains, coords, sides[0].value, owners)


def seam_curves(mesh: Mesh, chunk_id: int, side: str, value: float,
                border: np.ndarray | None = None) -> SeamCurves:
    """The chunk's boundary polylines lying exactly on the plane of ``side`` (at ``value``).
    ``border``: the mesh's directed boundary edges, when the caller already has them."""
    axis = SIDE_AXIS[side]
    along = 1 - axis
    edges = directed_boundary_edges(mesh.triangles) if border is None else border
    if len(edges):
        on_plane = mesh.vertices[:, axis] == value
        edges = edges[on_plane[edges[:, 0]] & on_plane[edges[:, 1]]]
    chains = chains_from_edges(edges)
    coords = [mesh.vertices[c][:, [along, 2]] for c in chains]
    return SeamCurves(chunk_id, side, chains, coords, float(value))


def neighbour_sides(ix: int, iy: int, nx: int, ny: int) -> dict[str, tuple[int, int]]:
    """The sides of chunk (ix, iy) that face another chunk, and that chunk's (ix, iy)."""
    sides = {}
    if ix > 0:
        sides["xmin"] = (ix - 1, iy)
    if ix < nx - 1:
        sides["xmax"] = (ix + 1, iy)
    if iy > 0:
        sides["ymin"] = (ix, iy - 1)
    if iy < ny - 1:
        sides["ymax"] = (ix, iy + 1)
    return sides


def seam_vertex_mask(mesh: Mesh, chunk: Chunk, nx: int, ny: int) -> np.ndarray:
    """The chunk's vertices lying exactly on one of its sides that face a neighbour."""
    on = np.zeros(mesh.n_vertices, dtype=bool)
    for side in neighbour_sides(chunk.ix, chunk.iy, nx, ny):
        axis = 0 if side in ("xmin", "xmax") else 1
        on |= mesh.vertices[:, axis] == getattr(chunk.core, side)
    return on


def seam_folds(mesh: Mesh, chunk: Chunk, nx: int, ny: int) -> list[tuple[int, int]]:
    """Edges with both ends on the chunk's seam planes that two of its own triangles use (the
    surface folds along a plane): no strip triangle may take such an edge as a third."""
    on = seam_vertex_mask(mesh, chunk, nx, ny)
    touching = on[mesh.triangles].sum(axis=1) >= 2 if mesh.n_triangles else np.zeros(0, bool)
    if not touching.any():
        return []
    edges, counts = edge_use_counts(mesh.triangles[touching])
    folded = edges[(counts >= 2) & on[edges[:, 0]] & on[edges[:, 1]]]
    return [(int(u), int(v)) for u, v in folded]


def seam_borders(mesh: Mesh, chunk: Chunk, nx: int, ny: int):
    """The chunk's boundary polylines on each side that faces a neighbour, and its vertices on
    each of its corners inside the grid (where seams meet), keyed by the corner's x, y."""
    core = chunk.core
    border = directed_boundary_edges(mesh.triangles)  # one pass over the mesh for all sides
    seams = {side: seam_curves(mesh, chunk.id, side, getattr(core, side), border)
             for side in neighbour_sides(chunk.ix, chunk.iy, nx, ny)}
    corners = {}
    for gx, x in ((chunk.ix, core.xmin), (chunk.ix + 1, core.xmax)):
        for gy, y in ((chunk.iy, core.ymin), (chunk.iy + 1, core.ymax)):
            if 0 < gx < nx and 0 < gy < ny:
                at = np.flatnonzero((mesh.vertices[:, 0] == x) & (mesh.vertices[:, 1] == y))
                corners[(float(x), float(y))] = {(chunk.id, int(i)) for i in at}
    return seams, corners
