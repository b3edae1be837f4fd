"""mpirecon: distributed surface reconstruction of very large point clouds with MPI.

    from mpirecon import reconstruct, ReconstructionConfig
    report = reconstruct("city.h5", "city.ply", ReconstructionConfig(grid=(6, 6)), comm)

``reconstruct`` runs on any communicator (it duplicates it), returns the report on every rank
and raises the same MpireconError on every rank when the run fails. ``merge`` makes the mesh of
a work directory's chunks. The package only logs to ``logging.getLogger("mpirecon")`` (a
NullHandler: nothing is printed unless the application configures logging).

The layers, lowest first (each imports only those before it; tests/test_layers.py):
_version, errors, config, atomic; geometry/, parallel/, store/, context (the run context),
surface/, merge/, poissonrecon/, planning/, output/, run/, cli/.
"""

import logging as _logging

from ._version import __version__  # noqa: F401 (the package's version, mpirecon/_version.py)

__all__ = ["reconstruct", "merge", "ReconstructionConfig", "PoissonConfig", "NormalsConfig",
           "BallPivotingConfig", "AlphaConfig", "PointFilter", "MpireconError"]

_logging.getLogger(__name__).addHandler(_logging.NullHandler())


def __getattr__(name):
    # lazy: importing the package must not initialise MPI or load Open3D
    if name in ("reconstruct", "merge"):
        from .run import pipeline
        return getattr(pipeline, name)
    if name in ("ReconstructionConfig", "PoissonConfig", "NormalsConfig", "BallPivotingConfig",
                "AlphaConfig", "PointFilter"):
        from . import config
        return getattr(config, name)
    if name == "MpireconError":
        from .errors import MpireconError
        return MpireconError
    raise AttributeError(f"module 'mpirecon' has no attribute {name!r}")
