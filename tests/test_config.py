import pytest

from mpirecon.config import (
    AlphaConfig,
    BallPivotingConfig,
    NormalsConfig,
    PoissonConfig,
    ReconstructionConfig,
)
from mpirecon.errors import ConfigError


@pytest.mark.parametrize("kwargs", [
    {"grid": (0, 3)}, {"overlap": -0.1}, {"overlap": 0.6}, {"threads": 0},
    {"poisson": PoissonConfig(depth=0)}, {"poisson": PoissonConfig(depth=17)},
    {"poisson": PoissonConfig(depth=8, resolution=0.5)},
    {"poisson": PoissonConfig(resolution=0.0)}, {"poisson": PoissonConfig(resolution=-1.0)},
    {"poisson": PoissonConfig(density_quantile=1.0)}, {"method": "marching-cubes"},
    {"bpa": BallPivotingConfig(radii=(0.5, -1.0))}, {"bpa": BallPivotingConfig(radii=())},
    {"bpa": BallPivotingConfig(radii=(0.0,))}, {"bpa": BallPivotingConfig(clustering=100)},
    {"bpa": BallPivotingConfig(angle_threshold=0)}, {"alpha": AlphaConfig(alpha=0.0)},
    {"alpha": AlphaConfig(alpha=-2.0)}, {"normals": NormalsConfig(neighbourhood="radius")},
    {"normals": NormalsConfig(neighbourhood="hybrid", radius=-1.0)},
    {"normals": NormalsConfig(orient="sensor")}, {"normals": NormalsConfig(orient="down")},
    {"weld_tolerance": -0.1},
])
def test_bad_values_raise_config_error(kwargs):
    with pytest.raises(ConfigError):
        ReconstructionConfig(**kwargs).validate()


def test_defaults_validate_and_serialise():
    config = ReconstructionConfig(grid=(3, 2)).validate()
    d = config.as_dict()
    assert d["grid"] == "3x2" and d["overlap"] == 0.05 and d["poisson"]["density_quantile"] > 0


def test_package_exports_the_embedding_api_without_starting_mpi():
    import subprocess
    import sys

    code = ("import sys, mpirecon\n"
            "from mpirecon import ReconstructionConfig, MpireconError\n"
            "assert 'mpi4py.MPI' not in sys.modules and 'open3d' not in sys.modules\n"
            "from mpirecon import reconstruct\n"
            "assert callable(reconstruct)\n")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)
