"""The flags that several commands take, each declared once here with one help text:
reconstruct's and plan's sizing of the run, reconstruct's and merge's extra outputs, and the
options that shape a store (ingest, and reconstruct given point files).
tests/test_cli_errors.py checks that no other flag is declared twice."""

from __future__ import annotations

from .args import add_frame_flags, memory, number, positive_int


def add_extra_outputs(group) -> None:
    """--report, --tiles, the frame flags and --3dtiles (reconstruct and merge)."""
    group.add_argument("--report", default=None, help="write the JSON report here")
    group.add_argument("--tiles", default=None, metavar="DIR",
                       help="also write one PLY per chunk and an index tiles.json into DIR")
    add_frame_flags(group)
    group.add_argument("--3dtiles", dest="tiles3d", default=None, metavar="DIR",
                       help="also write a 3D Tiles 1.1 tileset with levels of detail into DIR "
                            "(tileset.json, one glb per tile; needs the store's CRS)")


def add_threads(group) -> None:
    group.add_argument("--threads", type=positive_int, default=None,
                       help="threads per rank (default: node cores / ranks on the node)")


def add_split_and_overlap(group) -> None:
    group.add_argument("--split", default="uniform",
                       help="uniform: equal chunk widths (default); balanced: a k-d split, "
                            "columns at point-count quantiles of x, then each column's rows "
                            "at its own quantiles of y; cost: the same at quantiles of the "
                            "predicted time (both from the cell index)")
    group.add_argument("--overlap", type=number, default=0.05,
                       help="fraction of a chunk's width read beyond each side (default 0.05)")


def add_depth_or_resolution(group) -> None:
    size = group.add_mutually_exclusive_group()
    size.add_argument("--depth", type=positive_int, default=None,
                      help="octree depth per chunk, 1..16: the finest cell at which the "
                           "largest chunk fits it (default 9)")
    size.add_argument("--resolution", type=number, default=None,
                      help="finest cell width in store units (instead of --depth)")


def add_solver(group, choices=None) -> None:
    group.add_argument("--solver", default="auto", choices=choices,
                       help="distributed: one Poisson solve over all chunks by PoissonRecon's "
                            "server (rank 0) and clients (the ranks), built by "
                            "scripts/build_poissonrecon.sh: seamless; open3d: Open3D's "
                            "Poisson, one solve per chunk; auto (default): distributed, unless "
                            "the run has --workdir or --chunks or the programs are missing, "
                            "and open3d if the distributed solve fails")


def add_solver_sizing(group) -> None:
    """The distributed solve's slabs and the memory of its processes."""
    group.add_argument("--solver-slabs", type=positive_int, default=None,
                       help="distributed solve: slabs along x, dealt out to the ranks' clients "
                            "(default: from the surface's size and --solver-slab-memory; at "
                            "most 4096); the mesh depends on the slabs, never on the ranks")
    group.add_argument("--solver-slab-memory", type=memory, default=None, metavar="SIZE",
                       help="distributed solve: the memory a client may take for one slab "
                            "(default 1G), which sets the number of slabs; a client holds one "
                            "slab at a time, whatever its share")
    group.add_argument("--solver-server-memory", type=memory, default=None, metavar="SIZE",
                       help="distributed solve: the memory the server (beside rank 0) may take "
                            "(default 1G); it solves the whole space down to the partitions, "
                            "so it caps how many slabs a large survey can have")


def add_store_options(group) -> None:
    """The flags that shape a store, for ``ingest`` and for ``reconstruct`` given point files."""
    group.add_argument("--cell-size", type=number, default=None,
                       help="x-y cell width of the store's index (default: extent / 512)")
    group.add_argument("--batch", type=positive_int, default=1_000_000,
                       help="points read at a time per rank: bounds memory (default 1000000)")
    group.add_argument("--crs", default=None, metavar="EPSG:N|WKT",
                       help="the coordinate system of inputs that record none (XYZ, NPY, LAS "
                            "without one); inputs that record another are refused")
    group.add_argument("--allow-mixed-crs", action="store_true",
                       help="ingest files whose coordinate systems differ (refused by "
                            "default)")
    group.add_argument("--allow-scattered", action="store_true",
                       help="ingest files that lie so far apart that one is likely in other "
                            "units or another coordinate system (refused by default)")
