"""Every parameter of a run, in frozen dataclasses, validated once before any collective call.

Validation raises ConfigError with a message that names the parameter (the API's field, the
command line's flag when the command line says it: ``refusal``); since every rank parses the
same arguments, every rank raises the same error before it communicates.
"""

from __future__ import annotations

import math
import re
from dataclasses import asdict, dataclass, field, fields

from .errors import ConfigError

METHODS = ("poisson", "bpa", "alpha")
MERGES = ("zip", "crop")
SOLVERS = ("auto", "open3d", "distributed")
ON_CHUNK_ERROR = ("skip", "fail")
SPLITS = ("uniform", "balanced", "cost")
ORIENTATIONS = ("+z", "sensor", "tangent")
NEIGHBOURHOODS = ("knn", "radius", "hybrid")


def flag(default, name: str, group: str, *, help: str, parse: str | None = None,
         metavar: str | None = None, choices: tuple | None = None):
    """A field that a flag of the command line sets, declared once here: its default, the
    flag, its group in reconstruct's --help (cli/flags.GROUPS), its help text, how its text is
    read (``parse``: the name of a reader in cli/args.py; "switch": a flag without a value;
    None: the text itself), its metavar and choices. cli/flags.add_config_flags makes the
    parsers of reconstruct and plan from it."""
    return field(default=default, metadata={
        "flag": name, "group": group, "help": help, "parse": parse, "metavar": metavar,
        "choices": choices})


FLAG = re.compile(r"--[a-z][a-z-]*")
# reconstruct()'s own arguments, which are not configuration: their flags, for ``refusal``
OWN_ARGUMENTS = {"--workdir": "workdir", "--resume": "resume", "--chunks": "chunks"}
# fields with no flag: set by the run from the store (z_range), or for the Python API only
WITHOUT_FLAGS = ("filters.z_range", "poisson.support_spacings", "min_points")


def refusal(text: str) -> ConfigError:
    """The ConfigError for ``text``, a sentence that names the command line's flags: the
    command line says it so, the Python API with its field names instead."""
    return ConfigError(FLAG.sub(lambda m: FIELDS.get(m.group(), m.group()), text),
                       flag_message=text)


def _positive(value, name: str) -> None:
    if value is not None and not (value > 0 and math.isfinite(value)):
        raise refusal(f"{name} must be a positive number, got {value}")


@dataclass(frozen=True)
class NormalsConfig:
    # neighbours for the PCA plane fit
    k: int = flag(
        16, "--knn", "normals", parse="positive_int",
        help="neighbours for normal estimation (default 16)")
    # knn: k nearest; radius: all within radius; hybrid: both
    neighbourhood: str = flag(
        "knn", "--normals", "normals",
        help="neighbourhood for normals: knn (default), radius or hybrid (radius, at most --knn "
             "neighbours)")
    # for radius and hybrid (store units)
    radius: float | None = flag(
        None, "--normal-radius", "normals", parse="number",
        help="radius for --normals radius/hybrid")
    # +z: aerial scans; sensor: towards a point; tangent: closed
    orient: str = flag(
        "+z", "--orient", "normals",
        help="normal orientation: +z (aerial, default), sensor (towards --sensor) or tangent "
             "(consistent tangent planes, closed objects)")
    # for orient "sensor"
    sensor: tuple[float, float, float] | None = flag(
        None, "--sensor", "normals", parse="triple", metavar="X,Y,Z",
        help="sensor or camera position for --orient sensor")
    # re-estimate even when the store carries normals
    reestimate: bool = flag(
        False, "--reestimate-normals", "normals", parse="switch",
        help="estimate normals even when the store carries them")

    def validate(self) -> None:
        if not (3 <= self.k <= 1000):
            raise refusal(f"--knn must be between 3 and 1000, got {self.k}")
        if self.neighbourhood not in NEIGHBOURHOODS:
            raise refusal(f"--normals must be one of {', '.join(NEIGHBOURHOODS)}, got "
                              f"{self.neighbourhood!r}")
        if self.neighbourhood != "knn" and self.radius is None:
            raise refusal(f"--normals {self.neighbourhood} needs --normal-radius")
        _positive(self.radius, "--normal-radius")
        if self.orient not in ORIENTATIONS:
            raise refusal(f"--orient must be one of {', '.join(ORIENTATIONS)}, got "
                              f"{self.orient!r}")
        if self.orient == "sensor" and (self.sensor is None or len(self.sensor) != 3
                                        or not all(map(math.isfinite, self.sensor))):
            raise refusal("--orient sensor needs --sensor X,Y,Z")


@dataclass(frozen=True)
class BallPivotingConfig:
    # None: from the point spacing (RADII_SPACINGS)
    radii: tuple[float, ...] | None = flag(
        None, "--ball-radius", "surfaces", parse="number_list", metavar="R[,R...]",
        help="bpa: ball radii (default 1.5, 3 and 6 x the point spacing)")
    # percent of the smallest radius: closer points are merged
    clustering: float = flag(
        0.0, "--clustering-radius", "surfaces", parse="number", metavar="PERCENT",
        help="bpa: merge points closer than this percentage of the smallest radius before pivoting"
             " (default 0: none)")
    # degrees; triangles bending more are rejected
    angle_threshold: float | None = flag(
        None, "--angle-threshold", "surfaces", parse="number", metavar="DEGREES",
        help="bpa: reject triangles whose normal deviates more than this from their neighbours' "
             "(default: none)")
    # fill holes whose border is shorter than this
    fill_holes: float | None = flag(
        None, "--fill-holes", "surfaces", parse="number", metavar="SIZE",
        help="bpa: close holes whose border is shorter than SIZE")

    def validate(self) -> None:
        if self.radii is not None:
            if not self.radii:
                raise refusal("--ball-radius needs at least one radius")
            for r in self.radii:
                _positive(r, "--ball-radius")
        if not (0 <= self.clustering < 100) or not math.isfinite(self.clustering):
            raise refusal(f"--clustering-radius must be in [0, 100) percent, got "
                              f"{self.clustering}")
        if self.angle_threshold is not None and not (0 < self.angle_threshold <= 180):
            raise refusal(f"--angle-threshold must be in (0, 180] degrees, got "
                              f"{self.angle_threshold}")
        _positive(self.fill_holes, "--fill-holes")


@dataclass(frozen=True)
class AlphaConfig:
    # None: ALPHA_SPACINGS x the point spacing
    alpha: float | None = flag(
        None, "--alpha", "surfaces", parse="number",
        help="alpha: the alpha radius (default 3 x the point spacing)")

    def validate(self) -> None:
        _positive(self.alpha, "--alpha")


RETURNS = ("first", "last", "intermediate", "only")  # of a pulse's returns (as PDAL names them)


@dataclass(frozen=True)
class PointFilter:
    """Which of the store's points a run uses (applied as each chunk reads its points)."""

    # ASPRS classes to keep (e.g. 2, 6)
    keep_classes: tuple[int, ...] | None = flag(
        None, "--keep-classes", "points", parse="int_list", metavar="C[,C...]",
        help="use only points of these classes (e.g. 2,6: ground and buildings)")
    # classes to drop (e.g. noise: 7, 18)
    drop_classes: tuple[int, ...] | None = flag(
        None, "--drop-classes", "points", parse="int_list", metavar="C[,C...]",
        help="leave out points of these classes (e.g. 7,18: noise)")
    # xmin ymin xmax ymax
    bbox: tuple[float, float, float, float] | None = flag(
        None, "--bbox", "points", parse="number_list", metavar="XMIN,YMIN,XMAX,YMAX",
        help="mesh only this x-y box of the store")
    # keep one point per voxel of this size
    voxel: float | None = flag(
        None, "--voxel", "points", parse="number", metavar="SIZE",
        help="decimate: one point per voxel of SIZE (quick previews)")
    # points closer than this (3-D) to an earlier point are left out; None: a tenth of the
    # point spacing (filters.DUPLICATE_SPACINGS); 0: every point is kept
    duplicate_tolerance: float | None = flag(
        None, "--duplicate-tolerance", "points", parse="number", metavar="D",
        help="leave out points closer than D (3-D) to another point: exact and near duplicates "
             "(default: a tenth of the point spacing; 0: keep every point)")
    # keep these returns of each pulse: first, last, intermediate, only (PDAL's)
    returns: tuple[str, ...] | None = flag(
        None, "--returns", "points", parse="word_list", metavar="R[,R...]",
        help="use only these returns of each pulse: first, last (of several), intermediate, only "
             "(single returns); e.g. last,only for the ground under trees, first,only for the "
             "canopy and roofs")
    # keep the points isolated beyond the store's surface_z (store/zrange.py)
    keep_z_outliers: bool = flag(
        False, "--keep-z-outliers", "points", parse="switch",
        help="keep the points that ingest found isolated far above or below every surface (birds, "
             "multipath; 'mpirecon info' counts them): the lattice then spans them too, and its "
             "cells grow with it")
    z_range: tuple[float, float] | None = None   # set by the run from the store: points
    #                                              beyond are left out

    def validate(self) -> None:
        for name, classes in (("--keep-classes", self.keep_classes),
                              ("--drop-classes", self.drop_classes)):
            if classes is not None and not all(0 <= c <= 255 and float(c).is_integer()
                                               for c in classes):
                raise refusal(f"{name} must be classes 0..255, got {list(classes)}")
        if self.bbox is not None and (len(self.bbox) != 4 or not all(map(math.isfinite,
                                                                        self.bbox))
                                      or not (self.bbox[0] < self.bbox[2]
                                              and self.bbox[1] < self.bbox[3])):
            raise refusal(f"--bbox must be XMIN,YMIN,XMAX,YMAX with min < max, got "
                              f"{self.bbox}")
        if self.returns is not None and (not self.returns
                                         or not set(self.returns) <= set(RETURNS)):
            raise refusal(f"--returns must be some of {','.join(RETURNS)}, got "
                          f"{','.join(self.returns) or '(none)'}")
        _positive(self.voxel, "--voxel")
        if self.duplicate_tolerance is not None and not (self.duplicate_tolerance >= 0 and
                                                         math.isfinite(self.duplicate_tolerance)):
            raise refusal(f"--duplicate-tolerance must be 0 or more, got "
                              f"{self.duplicate_tolerance}")


@dataclass(frozen=True)
class PoissonConfig:
    # octree depth per chunk ...
    depth: int | None = flag(
        None, "--depth", "poisson", parse="positive_int",
        help="octree depth per chunk, 1..16: the finest cell at which the largest chunk fits it "
             "(default 9)")
    # ... or the finest cell width in store units (metres)
    resolution: float | None = flag(
        None, "--resolution", "poisson", parse="number",
        help="finest cell width in store units (instead of --depth)")
    # the Poisson cube: this many times the extent it covers
    scale: float = flag(
        1.1, "--scale", "poisson", parse="number",
        help="the Poisson cube is this many times the extent it covers (default 1.1: a 5%% margin "
             "on each side, at least 8 cells)")
    samples_per_node: float = flag(
        1.5, "--samples-per-node", "poisson", parse="number",
        help="fewest points in an octree node before it is refined no more (default 1.5; more "
             "smooths noisy data)")
    point_weight: float = flag(
        2.0, "--point-weight", "poisson", parse="number",
        help="screening: how strongly the surface is held to the points (default 2; 0 is "
             "unscreened Poisson)")
    full_depth: int = flag(
        5, "--full-depth", "poisson", parse="positive_int",
        help="depth to which the octree is complete everywhere (default 5)")
    linear_fit: bool = flag(
        False, "--linear-fit", "poisson", parse="switch",
        help="place the iso-surface's vertices by linear fit of the implicit function (sharper, "
             "noisier)")
    # trim vertices below this quantile of Poisson density
    density_quantile: float = flag(
        0.02, "--trim-quantile", "poisson", parse="number",
        help="trim vertices below this quantile of Poisson density (default 0.02)")
    # trim vertices farther (x-y) from the data; None: auto
    support_radius: float | None = flag(
        None, "--support-radius", "poisson", parse="number",
        help="trim vertices farther than this (x-y) from any input point (default: 4 x the store's"
             " x-y point spacing, at least 1.5 cells)")
    support_spacings: float = 4.0     # auto support radius = this x the x-y point spacing
    # open3d: one solve per chunk; distributed: one solve over all chunks by PoissonRecon's server
    # and clients; auto: distributed where the run can use it (poissonrecon/solve.choose_solver)
    solver: str = flag(
        "auto", "--solver", "poisson",
        help="distributed: one Poisson solve over all chunks by PoissonRecon's server (rank 0) and"
             " clients (the ranks), built by scripts/build_poissonrecon.sh: seamless; open3d: "
             "Open3D's Poisson, one solve per chunk; auto (default): distributed, unless the run "
             "has --workdir or --chunks or the programs are missing, and open3d if the distributed"
             " solve fails")
    # distributed: slabs along the data's longer side; None: from slab_memory
    slabs: int | None = flag(
        None, "--solver-slabs", "poisson", parse="positive_int",
        help="distributed solve: slabs along the data's longer side, dealt out to the ranks' "
             "clients (default: from the surface's size and --solver-slab-memory; at most "
             "4096); the mesh depends on the slabs, never on the ranks")
    # distributed: the axis the slabs follow; auto: the data's longer side (poissonrecon/slabs)
    slab_axis: str = flag(
        "auto", "--solver-axis", "poisson", choices=("auto", "x", "y"),
        help="distributed solve: the axis the slabs follow (auto, default: the data's longer "
             "horizontal side, so that the cuts between slabs run across the shorter one: a "
             "slab's padding grows with its cuts' length)")
    # distributed: bytes a client may take for one slab; None: planning/costmodel.SLAB_MEMORY
    slab_memory: float | None = flag(
        None, "--solver-slab-memory", "poisson", parse="memory", metavar="SIZE",
        help="distributed solve: the memory a client may take for one slab (default 1G), which "
             "sets the number of slabs; a client holds one slab at a time, whatever its share")
    # distributed: bytes the server may take (its predicted peak caps the partitions, so the slabs);
    # None: planning/costmodel.SERVER_MEMORY
    server_memory: float | None = flag(
        None, "--solver-server-memory", "poisson", parse="memory", metavar="SIZE",
        help="distributed solve: the memory the server (beside rank 0) may take (default 1G); it "
             "solves the whole space down to the partitions, so it caps how many slabs a large "
             "survey can have")

    def validate(self) -> None:
        if self.depth is not None and self.resolution is not None:
            raise refusal("--depth and --resolution are mutually exclusive; give one")
        if self.depth is not None and not (1 <= self.depth <= 16):
            raise refusal(f"--depth must be between 1 and 16, got {self.depth}")
        if self.resolution is not None and not (self.resolution > 0
                                                and math.isfinite(self.resolution)):
            raise refusal(f"--resolution must be a positive number, got {self.resolution}")
        if not (1.0 <= self.scale <= 4.0):
            raise refusal(f"--scale must be between 1 and 4, got {self.scale}")
        if not (self.samples_per_node >= 1.0 and math.isfinite(self.samples_per_node)):
            raise refusal(f"--samples-per-node must be at least 1, got "
                              f"{self.samples_per_node}")
        if not (self.point_weight >= 0 and math.isfinite(self.point_weight)):
            raise refusal(f"--point-weight must be 0 or more, got {self.point_weight}")
        if not (0 <= self.full_depth <= 16):
            raise refusal(f"--full-depth must be between 0 and 16, got {self.full_depth}")
        if not (0.0 <= self.density_quantile < 1.0):
            raise refusal(f"--trim-quantile must be in [0, 1), got {self.density_quantile}")
        if self.support_radius is not None and not (self.support_radius > 0
                                                    and math.isfinite(self.support_radius)):
            raise refusal(f"--support-radius must be positive, got {self.support_radius}")
        if not (self.support_spacings > 0):
            raise refusal("support spacings must be positive")
        if self.slabs is not None and not (1 <= self.slabs <= MAX_SLABS):
            raise refusal(f"--solver-slabs must be between 1 and {MAX_SLABS}, got "
                              f"{self.slabs}")
        if self.slab_memory is not None and not (self.slab_memory > 0
                                                 and math.isfinite(self.slab_memory)):
            raise refusal(f"--solver-slab-memory must be a positive size, got "
                          f"{self.slab_memory}")
        if self.server_memory is not None and not (self.server_memory > 0
                                                   and math.isfinite(self.server_memory)):
            raise refusal(f"--solver-server-memory must be a positive size, got "
                          f"{self.server_memory}")
        if self.solver not in SOLVERS:
            raise refusal(f"--solver must be one of {', '.join(SOLVERS)}, got "
                              f"{self.solver!r}")

    @property
    def effective_depth_rule(self) -> str:
        if self.resolution is not None:
            return f"resolution {self.resolution}"
        return f"depth {self.depth if self.depth is not None else DEFAULT_DEPTH}"


DEFAULT_DEPTH = 9
# a run whose mesh covers less of its input points fails (exit 5): docs/reliability.md has the
# coverage of honest meshes (0.97 and more) and of a trim that removed the surface (near 0)
MIN_COVERAGE = 0.5
MAX_SLABS = 4096  # the distributed solve's slabs, at most (poissonrecon/slabs.py)


@dataclass(frozen=True)
class ReconstructionConfig:
    grid: tuple[int, int] = flag(
        (1, 1), "--grid", "chunks", parse="grid",
        help="chunks along x and y, NXxNY (default 1x1)")
    # uniform: equal widths; balanced: a k-d split at point-count quantiles; cost: at quantiles of
    # predicted time (costmodel)
    split: str = flag(
        "uniform", "--split", "chunks",
        help="uniform: equal chunk widths (default); balanced: a k-d split, columns at point-count"
             " quantiles of x, then each column's rows at its own quantiles of y; cost: the same "
             "at quantiles of the predicted time (both from the cell index)")
    # fraction of a chunk's width added on each side
    overlap: float = flag(
        0.05, "--overlap", "chunks", parse="number",
        help="fraction of a chunk's width read beyond each side (default 0.05)")
    method: str = flag(
        "poisson", "--method", "chunks",
        help="poisson (screened Poisson, default), bpa (ball pivoting) or alpha (alpha shapes)")
    # threads per rank; None: node cores / ranks on the node
    threads: int | None = flag(
        None, "--threads", "chunks", parse="positive_int",
        help="threads per rank (default: node cores / ranks on the node)")
    min_points: int = 50            # a chunk with fewer points is reported empty, not meshed
    # zip: clip exactly and stitch the seams; crop: the seed's
    merge: str = flag(
        "zip", "--merge", "seams",
        help="zip: clip chunks exactly at their boxes and stitch the seams (default); crop: keep "
             "triangles by centroid and concatenate")
    # farthest gap the zipper closes; None: 4 cell widths
    seam_tolerance: float | None = flag(
        None, "--seam-tolerance", "seams", parse="number",
        help="largest gap between two chunks' surfaces that the seam stitcher closes (default: 4 "
             "finest cell widths)")
    # seam vertices this close become one; None: cell / 10
    weld_tolerance: float | None = flag(
        None, "--weld-tolerance", "seams", parse="number",
        help="seam vertices of two chunks at most this far apart become one vertex (default: a "
             "tenth of the finest cell width; 0: no welding)")
    # skip: mesh the others, mark the output incomplete; fail
    on_chunk_error: str = flag(
        "skip", "--on-chunk-error", "runs", choices=ON_CHUNK_ERROR,
        help="skip (default): a chunk that cannot be meshed is reported and left out, the others "
             "are written (exit status 3, output marked incomplete); fail: the whole run stops, "
             "nothing is written")
    # seconds for one chunk's surface; None: no limit
    chunk_timeout: float | None = flag(
        None, "--chunk-timeout", "runs", parse="number", metavar="SECONDS",
        help="stop a chunk whose surface takes longer and report it failed (it then runs in a "
             "child process; default: no limit)")
    # seconds for the whole distributed solve; None: none
    solve_timeout: float | None = flag(
        None, "--solve-timeout", "poisson", parse="number", metavar="SECONDS",
        help="distributed solve: stop it (and fail, or with --solver auto fall back to chunk-by-"
             "chunk solves) when it takes longer (default: no limit)")
    # bytes; None: the node's memory / its ranks
    max_memory_per_rank: float | None = flag(
        None, "--max-memory-per-rank", "runs", parse="memory", metavar="SIZE",
        help="refuse, before reading any point, a plan predicted to need more per rank (4GB, "
             "512MiB; default: the node's memory / its ranks)")
    # run a plan predicted not to fit that memory
    force: bool = flag(
        False, "--force", "runs", parse="switch",
        help="run even when the plan is predicted not to fit the memory")
    # fail (exit 5) a mesh covering less of its input
    min_coverage: float = flag(
        MIN_COVERAGE, "--min-coverage", "runs", parse="number", metavar="FRACTION",
        help="fail (exit status 5, output marked incomplete) when the mesh covers less than this "
             "fraction of the input points (within 3 cells of a vertex; default "
             f"{MIN_COVERAGE:g}; 0: never)")
    normals: NormalsConfig = field(default_factory=NormalsConfig)
    poisson: PoissonConfig = field(default_factory=PoissonConfig)
    bpa: BallPivotingConfig = field(default_factory=BallPivotingConfig)
    alpha: AlphaConfig = field(default_factory=AlphaConfig)
    filters: PointFilter = field(default_factory=PointFilter)

    def validate(self) -> "ReconstructionConfig":
        nx, ny = self.grid
        if nx < 1 or ny < 1:
            raise refusal(f"--grid counts must be at least 1, got {nx}x{ny}")
        if nx * ny > 1_000_000:
            raise refusal(f"--grid {nx}x{ny} has more than a million chunks")
        if not (0.0 <= self.overlap <= 0.5) or not math.isfinite(self.overlap):
            raise refusal(f"--overlap must be between 0 and 0.5, got {self.overlap}")
        if self.split not in SPLITS:
            raise refusal(f"--split must be one of {', '.join(SPLITS)}, got {self.split!r}")
        if self.method not in METHODS:
            raise refusal(f"--method {self.method!r} is not available; available: "
                              f"{', '.join(METHODS)}")
        if self.threads is not None and not (1 <= self.threads <= 1024):
            raise refusal(f"--threads must be between 1 and 1024, got {self.threads}")
        if self.merge not in MERGES:
            raise refusal(f"--merge must be one of {', '.join(MERGES)}, got {self.merge!r}")
        if self.seam_tolerance is not None and not (self.seam_tolerance > 0
                                                    and math.isfinite(self.seam_tolerance)):
            raise refusal(f"--seam-tolerance must be positive, got {self.seam_tolerance}")
        if self.weld_tolerance is not None and not (self.weld_tolerance >= 0
                                                    and math.isfinite(self.weld_tolerance)):
            raise refusal(f"--weld-tolerance must be 0 or more, got {self.weld_tolerance}")
        if self.on_chunk_error not in ON_CHUNK_ERROR:
            raise refusal(f"--on-chunk-error must be one of {', '.join(ON_CHUNK_ERROR)}, "
                              f"got {self.on_chunk_error!r}")
        _positive(self.chunk_timeout, "--chunk-timeout")
        _positive(self.solve_timeout, "--solve-timeout")
        _positive(self.max_memory_per_rank, "--max-memory-per-rank")
        if not (0.0 <= self.min_coverage <= 1.0):
            raise refusal(f"--min-coverage must be between 0 and 1, got {self.min_coverage}")
        if self.min_points < 3:
            raise refusal(f"min points per chunk must be at least 3, got {self.min_points}")
        self.normals.validate()
        self.poisson.validate()
        if self.poisson.solver == "distributed" and self.method != "poisson":
            raise refusal(f"--solver distributed is a Poisson solver; --method "
                              f"{self.method} does not use it")
        self.bpa.validate()
        self.alpha.validate()
        self.filters.validate()
        return self

    def as_dict(self) -> dict:
        d = asdict(self)
        d["grid"] = f"{self.grid[0]}x{self.grid[1]}"
        return d


def config_from_dict(values: dict) -> ReconstructionConfig:
    """The configuration that ``ReconstructionConfig.as_dict`` wrote (a work directory's
    run.json), validated."""
    values = dict(values)
    nx, ny = (int(n) for n in str(values.pop("grid")).lower().split("x"))

    def tuples(d: dict) -> dict:  # JSON gives lists back where the dataclasses hold tuples
        return {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}

    parts = {"normals": NormalsConfig, "poisson": PoissonConfig, "bpa": BallPivotingConfig,
             "alpha": AlphaConfig, "filters": PointFilter}
    nested = {name: cls(**tuples(values.pop(name, {}))) for name, cls in parts.items()}
    return ReconstructionConfig(grid=(nx, ny), **tuples(values), **nested).validate()


def config_flags() -> dict:
    """Every flag of the configuration -> (its field's dotted name, the field), in the order
    of the dataclasses: the one table of flags (config_from_args, refusal, the parsers)."""
    out = {}

    def walk(cls, prefix: str) -> None:
        for f in fields(cls):
            if "flag" in f.metadata:
                out[f.metadata["flag"]] = (prefix + f.name, f)
            elif isinstance(f.default_factory, type):  # a section: its own fields
                walk(f.default_factory, f"{f.name}.")

    walk(ReconstructionConfig, "")
    return out


# the command line's flag -> the field of the Python API that it sets
FIELDS = {**{name: dotted for name, (dotted, _) in config_flags().items()}, **OWN_ARGUMENTS}
