"""The package's version, at the bottom of the layers so that any module may name it (it is in
the work directory's hash: chunks made by another version are redone). pyproject.toml says the
same; tests/test_layers.py checks that they agree."""

__version__ = "0.3.0"
