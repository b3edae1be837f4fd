"""Every parameter of a run, in frozen dataclasses, validated once before any collective call.

Validation raises ConfigError with a message that names the parameter (the API's field, the
command line's flag when the command line says it: ``refusal``); since every rank parses the
same arguments, every rank raises the same error before it communicates.
"""

from __future__ import annotations

import math
import re
from dataclasses import asdict, dataclass, field

from .errors import ConfigError

METHODS = ("poisson", "bpa", "alpha")
MERGES = ("zip", "crop")
SOLVERS = ("auto", "open3d", "distributed")
ON_CHUNK_ERROR = ("skip", "fail")
SPLITS = ("uniform", "balanced", "cost")
ORIENTATIONS = ("+z", "sensor", "tangent")
NEIGHBOURHOODS = ("knn", "radius", "hybrid")


# the command line's flag -> the field of the Python API that it sets (cli/reconstruct.py makes
# the configuration from this table; a test checks it against the dataclasses and the parser)
FIELDS = {
    "--grid": "grid", "--split": "split", "--overlap": "overlap", "--method": "method",
    "--threads": "threads", "--merge": "merge", "--seam-tolerance": "seam_tolerance",
    "--weld-tolerance": "weld_tolerance", "--on-chunk-error": "on_chunk_error",
    "--chunk-timeout": "chunk_timeout", "--solve-timeout": "solve_timeout",
    "--max-memory-per-rank": "max_memory_per_rank", "--min-coverage": "min_coverage",
    "--force": "force", "--reestimate-normals": "normals.reestimate",
    "--linear-fit": "poisson.linear_fit",
    "--knn": "normals.k", "--normals": "normals.neighbourhood",
    "--normal-radius": "normals.radius", "--orient": "normals.orient",
    "--sensor": "normals.sensor", "--ball-radius": "bpa.radii",
    "--clustering-radius": "bpa.clustering", "--angle-threshold": "bpa.angle_threshold",
    "--fill-holes": "bpa.fill_holes", "--alpha": "alpha.alpha",
    "--keep-classes": "filters.keep_classes", "--drop-classes": "filters.drop_classes",
    "--bbox": "filters.bbox", "--voxel": "filters.voxel",
    "--duplicate-tolerance": "filters.duplicate_tolerance",
    "--keep-z-outliers": "filters.keep_z_outliers", "--returns": "filters.returns",
    "--depth": "poisson.depth",
    "--resolution": "poisson.resolution", "--scale": "poisson.scale",
    "--samples-per-node": "poisson.samples_per_node", "--point-weight": "poisson.point_weight",
    "--full-depth": "poisson.full_depth", "--trim-quantile": "poisson.density_quantile",
    "--support-radius": "poisson.support_radius", "--solver": "poisson.solver",
    "--solver-slabs": "poisson.slabs", "--solver-slab-memory": "poisson.slab_memory",
    "--solver-server-memory": "poisson.server_memory",
    # reconstruct()'s own arguments
    "--workdir": "workdir", "--resume": "resume", "--chunks": "chunks",
}
OWN_ARGUMENTS = ("workdir", "resume", "chunks")  # FIELDS' entries that are not configuration
# fields with no flag: set by the run from the store (z_range), or for the Python API only
WITHOUT_FLAGS = ("filters.z_range", "poisson.support_spacings", "min_points")
FLAG = re.compile(r"--[a-z][a-z-]*")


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
    k: int = 16                    # neighbours for the PCA plane fit
    neighbourhood: str = "knn"     # knn: k nearest; radius: all within radius; hybrid: both
    radius: float | None = None    # for radius and hybrid (store units)
    orient: str = "+z"             # +z: aerial scans; sensor: towards a point; tangent: closed
    sensor: tuple[float, float, float] | None = None   # for orient "sensor"
    reestimate: bool = False       # re-estimate even when the store carries normals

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
    radii: tuple[float, ...] | None = None  # None: from the point spacing (RADII_SPACINGS)
    clustering: float = 0.0        # percent of the smallest radius: closer points are merged
    angle_threshold: float | None = None  # degrees; triangles bending more are rejected
    fill_holes: float | None = None  # fill holes whose border is shorter than this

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
    alpha: float | None = None     # None: ALPHA_SPACINGS x the point spacing

    def validate(self) -> None:
        _positive(self.alpha, "--alpha")


RETURNS = ("first", "last", "intermediate", "only")  # of a pulse's returns (as PDAL names them)


@dataclass(frozen=True)
class PointFilter:
    """Which of the store's points a run uses (applied as each chunk reads its points)."""

    keep_classes: tuple[int, ...] | None = None  # ASPRS classes to keep (e.g. 2, 6)
    drop_classes: tuple[int, ...] | None = None  # classes to drop (e.g. noise: 7, 18)
    bbox: tuple[float, float, float, float] | None = None  # xmin ymin xmax ymax
    voxel: float | None = None                   # keep one point per voxel of this size
    # points closer than this (3-D) to an earlier point are left out; None: a tenth of the
    # point spacing (filters.DUPLICATE_SPACINGS); 0: every point is kept
    duplicate_tolerance: float | None = None
    returns: tuple[str, ...] | None = None       # keep these returns of each pulse:
    #                                              first, last, intermediate, only (PDAL's)
    keep_z_outliers: bool = False                # keep the points isolated beyond the
    #                                              store's surface_z (store/zrange.py)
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
    depth: int | None = None          # octree depth per chunk ...
    resolution: float | None = None   # ... or the finest cell width in store units (metres)
    scale: float = 1.1                # the Poisson cube: this many times the extent it covers
    samples_per_node: float = 1.5
    point_weight: float = 2.0
    full_depth: int = 5
    linear_fit: bool = False
    density_quantile: float = 0.02    # trim vertices below this quantile of Poisson density
    support_radius: float | None = None  # trim vertices farther (x-y) from the data; None: auto
    support_spacings: float = 4.0     # auto support radius = this x the x-y point spacing
    solver: str = "auto"              # open3d: one solve per chunk; distributed: one solve
    #                                   over all chunks by PoissonRecon's server and clients;
    #                                   auto: distributed where the run can use it
    #                                   (poissonrecon/solve.choose_solver)
    slabs: int | None = None          # distributed: slabs along x; None: from slab_memory
    slab_memory: float | None = None  # distributed: bytes a client may take for one slab;
    #                                   None: planning/costmodel.SLAB_MEMORY
    server_memory: float | None = None  # distributed: bytes the server may take (its
    #                                   predicted peak caps the partitions, so the slabs); None:
    #                                   planning/costmodel.SERVER_MEMORY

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
    grid: tuple[int, int] = (1, 1)
    split: str = "uniform"          # uniform: equal widths; balanced: a k-d split at
    #                                 point-count quantiles; cost: at quantiles of predicted
    #                                 time (costmodel)
    overlap: float = 0.05           # fraction of a chunk's width added on each side
    method: str = "poisson"
    threads: int | None = None      # threads per rank; None: node cores / ranks on the node
    min_points: int = 50            # a chunk with fewer points is reported empty, not meshed
    merge: str = "zip"              # zip: clip exactly and stitch the seams; crop: the seed's
    seam_tolerance: float | None = None  # farthest gap the zipper closes; None: 4 cell widths
    weld_tolerance: float | None = None  # seam vertices this close become one; None: cell / 10
    on_chunk_error: str = "skip"    # skip: mesh the others, mark the output incomplete; fail
    chunk_timeout: float | None = None  # seconds for one chunk's surface; None: no limit
    solve_timeout: float | None = None  # seconds for the whole distributed solve; None: none
    max_memory_per_rank: float | None = None  # bytes; None: the node's memory / its ranks
    force: bool = False             # run a plan predicted not to fit that memory
    min_coverage: float = MIN_COVERAGE  # fail (exit 5) a mesh covering less of its input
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
