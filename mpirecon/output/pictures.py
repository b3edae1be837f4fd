"""The three pictures: the plan over the point density, a shaded preview of a mesh, and the
per-rank timeline of a run (its stages and the solver's phases; older reports: its chunks).
matplotlib (the "plot" extra) is imported only here, only when a picture is asked for, and
drawn off-screen (Agg)."""

from __future__ import annotations

import numpy as np

from ..errors import ConfigError, InputError, OutputError
from ..geometry.arrays import sums_by_index

PREVIEW_TRIANGLES = 150_000   # what matplotlib shades in a few seconds


def _pyplot():
    try:
        import matplotlib
    except ImportError:
        raise ConfigError("pictures need matplotlib: pip install 'mpirecon[plot]'") from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: str) -> None:
    try:
        fig.savefig(path, dpi=90)
    except OSError as exc:
        raise OutputError(f"{path}: cannot write the picture: {exc}") from None
    finally:
        import matplotlib.pyplot as plt

        plt.close(fig)


def plot_plan(meta, plan, path: str) -> None:
    """The store's points per cell (log scale), the chunks' core boxes over it, each filled by
    its predicted time and labelled with its id, rank and predicted peak memory."""
    from matplotlib.collections import PatchCollection
    from matplotlib.patches import Rectangle

    from ..store.format import read_cell_offsets

    plt = _pyplot()
    ncx, ncy = meta.cell_shape
    counts = np.diff(read_cell_offsets(meta)).reshape(ncy, ncx).astype(float)
    (x0, y0), cs = meta.cell_origin, meta.cell_size
    fig, ax = plt.subplots(figsize=(8, 8 * min(2.0, max(0.5, ncy / ncx))))
    image = ax.imshow(np.log10(1 + counts), origin="lower", cmap="Greys",
                      extent=(x0, x0 + ncx * cs, y0, y0 + ncy * cs))
    fig.colorbar(image, ax=ax, shrink=0.6, label="log10(1 + points per store cell)")
    seconds = np.array([c.seconds for c in plan.costs])
    boxes = [Rectangle((c.core.xmin, c.core.ymin), c.core.width, c.core.height)
             for c in plan.chunks]
    patches = PatchCollection(boxes, cmap="plasma", alpha=0.45, edgecolor="black",
                              linewidth=1.2)
    patches.set_array(seconds)
    ax.add_collection(patches)
    fig.colorbar(patches, ax=ax, shrink=0.6, label="predicted seconds (one thread)")
    for chunk, owner, cost in zip(plan.chunks, plan.owners, plan.costs):
        ax.text((chunk.core.xmin + chunk.core.xmax) / 2, (chunk.core.ymin + chunk.core.ymax) / 2,
                f"{chunk.id}\nrank {owner}\n{cost.peak_rss / 1e9:.2f} GB", ha="center",
                va="center", fontsize=8, color="black",
                bbox={"facecolor": "white", "alpha": 0.7, "linewidth": 0})
    ax.set_title(f"plan: {len(plan.chunks)} chunks on {plan.n_ranks} ranks, cell "
                 f"{plan.cell:.3g}; largest rank peak {plan.largest_peak / 1e9:.2f} GB")
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    ax.ticklabel_format(useOffset=False, style="plain")
    ax.tick_params(axis="x", labelrotation=30)
    fig.tight_layout()
    _save(fig, path)


def decimate(vertices: np.ndarray, triangles: np.ndarray, colors, target: int):
    """At most about ``target`` triangles, by clustering vertices on a voxel grid (each
    cluster's mean position and colour): fast on millions of triangles, and it keeps the
    shape at the picture's scale."""
    if len(triangles) <= target:
        return vertices, triangles, colors
    corner = vertices.min(axis=0)
    local = vertices - corner
    voxel = float(np.max(np.ptp(vertices, axis=0))) / 2000
    for _ in range(12):  # coarser voxels until the count fits
        small_v, small_t, small_c = cluster_vertices(local, triangles, colors, voxel)
        if len(small_t) <= target:
            break
        voxel *= 1.5
    return small_v + corner, small_t, small_c


def cluster_vertices(vertices: np.ndarray, triangles: np.ndarray, colors, voxel: float):
    """The mesh with each voxel's vertices made one (their mean position and colour), and
    only the triangles left with three distinct corners, each once (the first kept)."""
    cell = np.floor(vertices / voxel).astype(np.int64)
    cell -= cell.min(axis=0)
    span = cell.max(axis=0) + 1
    key = (cell[:, 0] * span[1] + cell[:, 1]) * span[2] + cell[:, 2]
    _, label = np.unique(key, return_inverse=True)
    label = label.reshape(-1)
    count = np.bincount(label).astype(np.float64)
    means = sums_by_index(label, vertices, len(count)) / count[:, None]
    new_colors = (None if colors is None
                  else sums_by_index(label, colors, len(count)) / count[:, None])
    tri = label[triangles]
    tri = tri[(tri[:, 0] != tri[:, 1]) & (tri[:, 1] != tri[:, 2]) & (tri[:, 0] != tri[:, 2])]
    _, first = np.unique(np.sort(tri, axis=1), axis=0, return_index=True)
    return means, tri[np.sort(first)], new_colors


def preview(mesh_path: str, out: str, azimuth: float = -60.0, elevation: float = 45.0,
            target: int = PREVIEW_TRIANGLES) -> dict:
    """A shaded oblique view of the mesh (its vertex colours where it has them, lit from the
    north-west), decimated to about ``target`` triangles; its figures."""
    from matplotlib.collections import PolyCollection

    from .read import read_mesh

    plt = _pyplot()
    mesh = read_mesh(mesh_path)
    if mesh.n_triangles == 0:
        raise InputError(f"{mesh_path}: the mesh has no triangles to show")
    vertices, triangles, colors = decimate(mesh.vertices, mesh.triangles, mesh.colors, target)
    centre = vertices.mean(axis=0)
    p = vertices - centre  # centred: georeferenced coordinates would lose their digits
    az, el = np.radians(azimuth), np.radians(elevation)
    # camera: turn by the azimuth about z, then tilt by the elevation
    right = np.array([np.cos(az), np.sin(az), 0.0])
    forward = np.array([-np.sin(az), np.cos(az), 0.0])
    up = np.cos(el) * np.array([0.0, 0.0, 1.0]) - np.sin(el) * forward
    view = np.sin(el) * np.array([0.0, 0.0, 1.0]) + np.cos(el) * forward  # towards the eye
    u, v, depth = p @ right, p @ up, p @ view
    tri = p[triangles]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    normals[normals @ view < 0] *= -1  # light whichever side faces the camera
    light = np.array([-0.5, 0.5, 1.0]) / np.sqrt(1.5)
    shade = 0.35 + 0.65 * np.clip(normals @ light, 0, 1)
    base = (colors[triangles].mean(axis=1) / 255.0 if colors is not None
            else np.array([0.75, 0.72, 0.65]))
    face = np.clip(base * shade[:, None], 0, 1)
    face = face if face.ndim == 2 else np.repeat(face[None], len(triangles), axis=0)
    order = np.argsort(depth[triangles].mean(axis=1))  # far first: the painter's algorithm
    polygons = np.stack([u[triangles], v[triangles]], axis=-1)[order]
    fig, ax = plt.subplots(figsize=(8, 6.2))
    ax.add_collection(PolyCollection(polygons, facecolors=face[order], edgecolors="face",
                                     linewidths=0.1))
    ax.set_xlim(u.min(), u.max())
    ax.set_ylim(v.min(), v.max())
    ax.set_aspect("equal")
    ax.axis("off")
    ax.set_title(f"{mesh_path.rsplit('/', 1)[-1]}: {mesh.n_triangles} triangles"
                 + (f" (shown: {len(triangles)})" if len(triangles) < mesh.n_triangles else ""))
    fig.tight_layout()
    _save(fig, out)
    return {"triangles": mesh.n_triangles, "shown": int(len(triangles))}


def plot_timeline(report: dict, out: str) -> None:
    """The run's timeline: its stages per rank (plot_stages) where the report has them, else
    its chunks (plot_chunks: reports of mpirecon before the stages were timed)."""
    if report.get("timeline"):
        plot_stages(report, out)
    else:
        plot_chunks(report, out)


SOLVER = "solver: "  # the solver's own phases (poissonrecon/phases.py) begin so


def plot_stages(report: dict, out: str) -> None:
    """One row per rank: a bar per stage span (parallel/timeline.py), coloured by stage, and under
    it, thinner, the distributed solver's own phases (its client's waits and work, from its
    log). The title says how much of the run went outside the solve."""
    from matplotlib.patches import Patch

    plt = _pyplot()
    rows = report["timeline"]
    stages = list(dict.fromkeys(r["stage"] for r in rows))
    palette = plt.get_cmap("tab20").colors
    colour = {stage: palette[i % len(palette)] for i, stage in enumerate(stages)}
    n_ranks = report.get("ranks_used") or 1 + max(r["rank"] for r in rows)
    fig, ax = plt.subplots(figsize=(11, max(3.5, 1.6 + 0.7 * n_ranks)))
    for r in rows:
        phase = r["stage"].startswith(SOLVER)
        ax.barh(r["rank"] + (0.32 if phase else 0.0), max(r["end"] - r["start"], 1e-3),
                left=r["start"], height=0.22 if phase else 0.5, color=colour[r["stage"]],
                edgecolor="black", linewidth=0.3)
    ax.set_yticks(range(n_ranks))
    ax.set_yticklabels([f"rank {r}" for r in range(n_ranks)])
    ax.invert_yaxis()
    ax.set_xlabel("seconds since the run started (thin bars: the solver's own phases)")
    total = report["totals"]["seconds"]
    solve = [sum(r["end"] - r["start"] for r in rows if r["rank"] == k and r["stage"] == "solve")
             for k in range(n_ranks)]
    outside = f"; outside the solve {100 * (1 - max(solve) / total):.0f}%" if max(solve) else ""
    ax.set_title(f"{report['totals']['chunks']} chunks on {n_ranks} ranks in {total:.1f} s"
                 f"{outside}")
    ax.legend(handles=[Patch(color=colour[s], label=s) for s in stages], fontsize=7,
              loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    _save(fig, out)


def plot_chunks(report: dict, out: str) -> None:
    """One row per rank, one bar per chunk from its start for its surface's seconds (stage 1:
    normals and the method), coloured by status; chunks taken from a work directory are drawn
    hatched. The grey band is the rest: trimming and clipping every chunk (stage 2), the seams
    and the write."""
    from matplotlib.patches import Patch

    plt = _pyplot()
    chunks = [c for c in report.get("chunks", []) if c.get("started") is not None]
    if not chunks:
        raise InputError("the report has no chunk start times (made before mpirecon 0.1 "
                         "timed them)")
    colour = {"done": "tab:blue", "empty": "tab:gray", "failed": "tab:red"}
    n_ranks = report.get("ranks_used", 1 + max(c["rank"] for c in chunks))
    fig, ax = plt.subplots(figsize=(10, max(3.5, 1.2 + 0.5 * n_ranks)))
    stage_one_end = 0.0
    for c in chunks:
        seconds = c.get("surface_seconds") or c["seconds"]
        width = max(seconds, 1e-3) if not c.get("reused") else 0.0
        stage_one_end = max(stage_one_end, c["started"] + width)
        ax.barh(c["rank"], width or 0.05, left=c["started"], height=0.6,
                color=colour.get(c["status"], "black"), edgecolor="black", linewidth=0.5,
                hatch="//" if c.get("reused") else None)
        if width > 0.04 * report["totals"]["seconds"]:
            ax.text(c["started"] + width / 2, c["rank"], str(c["id"]), ha="center",
                    va="center", fontsize=7, color="white")
    ax.set_yticks(range(n_ranks))
    ax.set_yticklabels([f"rank {r}" for r in range(n_ranks)])
    ax.invert_yaxis()
    ax.set_xlabel("seconds since the run started")
    total = report["totals"]["seconds"]
    if total > stage_one_end:
        ax.axvspan(stage_one_end, total, color="0.85", zorder=0)
        ax.text((stage_one_end + total) / 2, (n_ranks - 1) / 2, "trim, clip,\nseams, write",
                ha="center", va="center", fontsize=8)
    busy = [sum(c.get("surface_seconds") or c["seconds"] for c in chunks
                if c["rank"] == r and not c.get("reused")) for r in range(n_ranks)]
    mean = sum(busy) / max(len(busy), 1)
    ax.set_title(f"{len(chunks)} chunks on {n_ranks} ranks in {total:.1f} s; surfaces: "
                 f"busiest rank / mean busy {max(busy) / mean if mean else 0:.2f}")
    ax.legend(handles=[Patch(color=v, label=k) for k, v in colour.items()]
              + [Patch(facecolor="white", edgecolor="black", hatch="//", label="kept")],
              loc="lower right", fontsize=7)
    fig.tight_layout()
    _save(fig, out)
