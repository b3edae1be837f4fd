"""On PYTHONPATH, this folder makes Open3D impossible to import, as on a system where it is not
installed, in the process and in every process it starts with the same environment (mpirun's
ranks): ``import open3d`` raises ModuleNotFoundError and importlib.util.find_spec as well.
tests/test_end_to_end.py runs the default path this way."""

import sys


class _WithoutOpen3D:
    def find_spec(self, name, path=None, target=None):
        if name == "open3d" or name.startswith("open3d."):
            raise ModuleNotFoundError(f"No module named {name!r} (hidden by tests/no_open3d)",
                                      name=name)
        return None


sys.meta_path.insert(0, _WithoutOpen3D())
