"""mpirecon installs where clusters are: on RHEL/Rocky/Alma 8 (glibc 2.28), x86_64 and aarch64,
at the oldest and the newest Python that ``requires-python`` claims, every dependency of the
default path comes as a wheel. Asked of the package registry as ``pip install`` asks it: pip
resolves the dependencies for that platform's tags (manylinux_2_28 and every older one) and
that Python, wheels only, without installing anything.

The Open3D extra is checked where it installs, as docs/usage.md says: Open3D 0.20 (every
method) on glibc 2.35 (Debian 12, Ubuntu 22.04) at both ends, 0.18 (ball pivoting and alpha
shapes) on glibc 2.28 up to Python 3.11, and none there at the newest Python."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor

import pytest
from conftest import claimed_pythons, project

GLIBC = (2, 28)  # RHEL 8; RHEL 9 has 2.34
ARCHES = ("x86_64", "aarch64")


def manylinux_tags(arch: str, glibc=GLIBC) -> list[str]:
    """Every platform tag a system of ``glibc`` accepts, newest first (pip does not expand
    --platform manylinux_2_28 to the older ones itself)."""
    tags = [f"manylinux_2_{minor}_{arch}" for minor in range(glibc[1], 16, -1)]
    return tags + [f"manylinux2014_{arch}"]


def resolve(requirements: list[str], python: str, arch: str, tmp_path,
            glibc=GLIBC) -> subprocess.CompletedProcess:
    """pip's resolution of ``requirements`` for CPython ``python`` on ``glibc`` and
    ``arch``, wheels only: its report in tmp_path/report.json."""
    abi = "cp" + python.replace(".", "")
    cmd = [sys.executable, "-m", "pip", "install", "--dry-run", "--ignore-installed",
           "--quiet", "--report", str(tmp_path / "report.json"), "--only-binary=:all:",
           "--target", str(tmp_path / "target"), "--python-version", python,
           "--implementation", "cp", "--abi", abi]
    for tag in manylinux_tags(arch, glibc):
        cmd += ["--platform", tag]
    return subprocess.run(cmd + requirements, capture_output=True, text=True, timeout=600)


def resolved(tmp_path) -> dict[str, str]:
    """name -> wheel file of what the dry run would install."""
    with open(tmp_path / "report.json") as fh:
        report = json.load(fh)
    return {item["metadata"]["name"].lower(): item["download_info"]["url"].rsplit("/", 1)[-1]
            for item in report["install"]}


def refused(proc) -> str:
    lines = [line for line in proc.stderr.splitlines() if not line.startswith("WARNING")]
    return "\n".join(lines[-8:])


@pytest.mark.parametrize("arch", ARCHES)
@pytest.mark.parametrize("end", ("oldest", "newest"))
def test_every_dependency_has_a_wheel_for_glibc_2_28(end, arch, tmp_path):
    python = claimed_pythons()[0 if end == "oldest" else 1]
    dependencies = project()["dependencies"]
    proc = resolve(dependencies, python, arch, tmp_path)
    assert proc.returncode == 0, (f"Python {python} on glibc 2.28 {arch}: pip cannot install "
                                  f"every dependency from wheels:\n{refused(proc)}")
    wheels = resolved(tmp_path)
    for requirement in dependencies:
        name = re.match(r"[A-Za-z0-9_.-]+", requirement).group().lower()
        if ";" in requirement:  # for other Pythons only (tomli)
            continue
        assert name in wheels, f"{name} is not in the resolution: {sorted(wheels)}"
        assert wheels[name].endswith(".whl")
        tag = wheels[name][:-4].split("-")[-1]
        assert tag == "any" or arch in tag, wheels[name]


@pytest.mark.parametrize("arch", ARCHES)
def test_the_open3d_extra_installs_as_the_docs_say(arch, tmp_path):
    extra = project()["optional-dependencies"]["open3d"]
    # the markers pick open3d-cpu on x86_64 and open3d elsewhere; as the target is another
    # machine, the one for that machine is asked for by name
    name = "open3d-cpu" if arch == "x86_64" else "open3d"
    spec = next(r.split(";")[0].strip() for r in extra if r.startswith(name + ">"))
    oldest, newest = claimed_pythons()
    cases = ((oldest, (2, 35), "0.20."), (newest, (2, 35), "0.20."), ("3.11", GLIBC, "0.18."),
             (newest, GLIBC, None))
    for python, glibc, _ in cases:
        (tmp_path / f"{python}-{glibc[1]}").mkdir()
    with ThreadPoolExecutor(len(cases)) as pool:  # the registry answers them side by side
        procs = list(pool.map(lambda c: resolve([spec], c[0], arch,
                                                tmp_path / f"{c[0]}-{c[1][1]}", glibc=c[1]),
                              cases))
    for (python, glibc, release), proc in zip(cases, procs):
        where = tmp_path / f"{python}-{glibc[1]}"
        if release is None:
            assert proc.returncode != 0, (f"Open3D now has a glibc 2.{glibc[1]} wheel for "
                                          f"Python {python}: say so in docs/usage.md")
            continue
        assert proc.returncode == 0, refused(proc)
        assert resolved(where)[name].startswith(name.replace("-", "_") + "-" + release), \
            (python, glibc, resolved(where)[name])
