"""The flags that several commands take, each declared once: the configuration's, made from
its fields' own metadata (config.flag) for reconstruct, plan and merge alike; reconstruct's and
merge's extra outputs; the options that shape a store (ingest, and reconstruct given point
files). tests/test_cli_errors.py checks that no other flag is declared twice."""

from __future__ import annotations

from .args import (
    add_frame_flags,
    grid,
    int_list,
    memory,
    number,
    number_list,
    positive_int,
    triple,
    word_list,
)


def add_extra_outputs(group) -> None:
    """--report, --tiles, the frame flags and --3dtiles (reconstruct and merge)."""
    group.add_argument("--report", default=None, help="write the JSON report here")
    group.add_argument("--tiles", default=None, metavar="DIR",
                       help="also write one PLY per chunk and an index tiles.json into DIR")
    add_frame_flags(group)
    group.add_argument("--3dtiles", dest="tiles3d", default=None, metavar="DIR",
                       help="also write a 3D Tiles 1.1 tileset with levels of detail into DIR "
                            "(tileset.json, one glb per tile; needs the store's CRS)")


# reconstruct's --help groups the configuration's flags by their fields' group (config.flag)
GROUPS = {"chunks": "chunks", "poisson": "poisson",
          "surfaces": "ball pivoting (--method bpa) and alpha shapes (--method alpha)",
          "normals": "normals", "seams": "seams", "points": "points", "runs": "runs"}
READERS = {"number": number, "positive_int": positive_int, "memory": memory,
           "int_list": int_list, "number_list": number_list, "triple": triple,
           "word_list": word_list, "grid": grid}
EXCLUSIVE = ({"--depth", "--resolution"},)  # a command line gives one of these at most


def add_config_flags(parser, names=None) -> dict:
    """The configuration's flags, each made from its field's metadata (config.flag): its
    default, help, metavar, choices and reader. ``names``: only these, into ``parser``
    itself (plan, merge); None: every one, into the group of ``GROUPS`` its field names,
    made in that order (reconstruct). Returns the groups made, by name."""
    from ..config import config_flags

    declared = config_flags()
    groups: dict = {}
    if names is None:
        groups = {key: parser.add_argument_group(title) for key, title in GROUPS.items()}
    exclusive: dict = {}
    for name, (_, field) in declared.items():
        if names is not None and name not in names:
            continue
        container = parser if names is not None else groups[field.metadata["group"]]
        pair = next((p for p in EXCLUSIVE if name in p), None)
        if pair is not None:
            key = (id(container), frozenset(pair))
            if key not in exclusive:
                exclusive[key] = container.add_mutually_exclusive_group()
            container = exclusive[key]
        _add_flag(container, name, field)
    missing = set(names or ()) - set(declared)
    if missing:
        raise ValueError(f"not flags of the configuration: {sorted(missing)}")
    return groups


def _add_flag(container, name: str, field) -> None:
    meta = field.metadata
    if meta["parse"] == "switch":
        container.add_argument(name, action="store_true", help=meta["help"])
        return
    container.add_argument(name, type=READERS.get(meta["parse"]), default=field.default,
                           metavar=meta["metavar"], choices=meta["choices"], help=meta["help"])


def add_vertical_datum(group) -> None:
    """--vertical-datum: ingest, reconstruct (point files, or over a store's) and merge."""
    group.add_argument("--vertical-datum", default=None, metavar="EPSG:N|ellipsoidal",
                       help="the heights' vertical datum where the inputs do not record it "
                            "(most LAS files do not: e.g. EPSG:5720 for NGF-IGN69, EPSG:5703 "
                            "for NAVD88), or 'ellipsoidal'; 3D Tiles move gravity-related "
                            "heights to the ellipsoid with PROJ's geoid grid. With reconstruct "
                            "and merge it overrides the store's")


def add_store_options(group) -> None:
    """The flags that shape a store, for ``ingest`` and for ``reconstruct`` given point files."""
    group.add_argument("--cell-size", type=number, default=None,
                       help="x-y cell width of the store's index (default: extent / 512)")
    group.add_argument("--batch", type=positive_int, default=1_000_000,
                       help="points read at a time per rank: bounds memory (default 1000000)")
    group.add_argument("--crs", default=None, metavar="EPSG:N|WKT",
                       help="the coordinate system of inputs that record none (XYZ, NPY, LAS "
                            "without one); inputs that record another are refused")
    add_vertical_datum(group)
    group.add_argument("--allow-mixed-crs", action="store_true",
                       help="ingest files whose coordinate systems differ (refused by "
                            "default)")
    group.add_argument("--allow-scattered", action="store_true",
                       help="ingest files that lie so far apart that one is likely in other "
                            "units or another coordinate system (refused by default)")
