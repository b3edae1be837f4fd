"""The command line, one module per command: the only place that names MPI.COMM_WORLD, installs
logging handlers, sets thread variables, and turns errors into exit statuses."""

from .main import main

__all__ = ["main"]
