"""mpirecon: distributed surface reconstruction of very large point clouds with MPI.

    from mpirecon import reconstruct, ReconstructionConfig
    report = reconstruct("city.h5", "city.ply", ReconstructionConfig(grid=(6, 6)), comm)

``reconstruct`` runs on any communicator (it duplicates it), returns the report on every rank
and raises the same MpireconError on every rank when the run fails.
"""

__version__ = "0.3.0"  # in the work directory hash: chunks of another version are redone

__all__ = ["reconstruct", "ReconstructionConfig", "PoissonConfig", "NormalsConfig",
           "BallPivotingConfig", "AlphaConfig", "MpireconError"]


def __getattr__(name):
    # lazy: importing the package must not initialise MPI or load Open3D
    if name == "reconstruct":
        from .run.pipeline import reconstruct
        return reconstruct
    if name in ("ReconstructionConfig", "PoissonConfig", "NormalsConfig", "BallPivotingConfig",
                "AlphaConfig"):
        from . import config
        return getattr(config, name)
    if name == "MpireconError":
        from .errors import MpireconError
        return MpireconError
    raise AttributeError(f"module 'mpirecon' has no attribute {name!r}")
