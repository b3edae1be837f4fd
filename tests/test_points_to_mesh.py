"""Point files straight to a mesh (issue 42): ``reconstruct TILES... -o MESH`` ingests them with
its own ranks into a store beside the output, the next run with the same files reuses it, and
a changed file is ingested again; the store's reuse decided on the files' paths, sizes, times
and ingest's options (store/reuse.py)."""

import json
import os
import shutil

import h5py
import pytest
from conftest import MONTPELLIER, run_mpirecon

from mpirecon.errors import InputError
from mpirecon.store.ingest import ingest
from mpirecon.store.reuse import options_record, why_ingest

RUN = ["--depth", "7", "--threads", "1"]


def stages(report_path):
    report = json.load(open(report_path))
    return report, {(row["rank"], row["stage"]) for row in report["timeline"]}


def test_tiles_are_ingested_once_reused_and_ingested_again_when_one_changes(tmp_path):
    tiles = tmp_path / "tiles"
    tiles.mkdir()
    for path in MONTPELLIER[:2]:  # two of the six tiles keep the three runs short
        shutil.copy(path, tiles)
    given = sorted(str(p) for p in tiles.iterdir())
    out = tmp_path / "out"
    out.mkdir()
    mesh, store = str(out / "m.ply"), str(out / "m.store.h5")

    first = run_mpirecon(["reconstruct", *given, "-o", mesh, "--report", str(out / "1.json"),
                          *RUN], n=2)
    assert first.returncode == 0, first.stderr[-3000:]
    assert f"ingesting 2 input files into the store {store} on 2 ranks" in first.stderr
    report, seen = stages(out / "1.json")
    assert {(0, "ingest"), (1, "ingest")} <= seen  # in the job's timeline, on both ranks
    record = report["resolved"]["store"]
    assert record["path"] == store and record["reused"] is False
    assert record["ingest_seconds"] > 0 and record["input_files"] == 2
    first_mesh = open(mesh, "rb").read()

    # the directory given instead of its files: the same two files, so the same store
    second = run_mpirecon(["reconstruct", str(tiles), "-o", mesh, "--report",
                           str(out / "2.json"), *RUN], n=2)
    assert second.returncode == 0, second.stderr[-3000:]
    assert f"reusing the store {store}: made from these 2 input files" in second.stderr
    assert "ingesting" not in second.stderr
    report, seen = stages(out / "2.json")
    assert not any(stage == "ingest" for _, stage in seen)
    assert report["resolved"]["store"]["reused"] is True
    assert open(mesh, "rb").read() == first_mesh  # the same store, the same mesh

    shutil.copy(MONTPELLIER[2], given[1])  # another tile's points under the same name
    third = run_mpirecon(["reconstruct", *given, "-o", mesh, "--report", str(out / "3.json"),
                          *RUN], n=2)
    assert third.returncode == 0, third.stderr[-3000:]
    assert f"{given[1]} has changed since it was ingested: its size went from" in third.stderr
    _, seen = stages(out / "3.json")
    assert (0, "ingest") in seen
    assert open(mesh, "rb").read() != first_mesh
    assert [s["path"] for s in json.loads(h5py.File(store, "r").attrs["sources"])] == given


def test_a_store_and_its_files_agree_until_one_changes(tmp_path):
    tile = str(tmp_path / "a.laz")
    shutil.copy(MONTPELLIER[0], tile)
    store = str(tmp_path / "s.h5")
    options = options_record(None, None, False, False)
    assert why_ingest(store, [tile], options) == "there is no store there yet"
    ingest([tile], store)
    assert why_ingest(store, [tile], options) is None
    assert "other options" in why_ingest(store, [tile], options_record(2.0, None, False, False))
    other = str(tmp_path / "b.laz")
    shutil.copy(MONTPELLIER[1], other)
    assert "made from 1 file, not these 2" in why_ingest(store, [tile, other], options)
    assert f"{tile} where this run gives {other}" in why_ingest(store, [other], options)
    os.utime(tile, ns=(1, 1))
    assert why_ingest(store, [tile], options) == (f"{tile} has changed since it was ingested: "
                                                  "it was modified")
    with h5py.File(store, "a") as f:  # a store made before ingest recorded sizes and times
        f.attrs["sources"] = json.dumps([{"path": tile, "points": 1}])
    assert "made by an older mpirecon" in why_ingest(store, [tile], options)


def test_a_file_that_is_not_a_store_is_never_overwritten(tmp_path):
    tile = MONTPELLIER[0]
    text = tmp_path / "notes.h5"
    text.write_text("my notes")
    with pytest.raises(InputError, match="not a point store; it is left alone"):
        why_ingest(str(text), [tile], options_record(None, None, False, False))
    mesh = tmp_path / "mesh.h5"
    with h5py.File(mesh, "w") as f:
        f["vertices"] = [1.0]
    proc = run_mpirecon(["reconstruct", tile, "-o", str(tmp_path / "m.ply"), "--store",
                         str(mesh), *RUN], n=2, timeout=120)
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert "not a point store; it is left alone: give --store another path" in proc.stderr
    assert h5py.File(mesh, "r")["vertices"][0] == 1.0
    assert not os.path.exists(tmp_path / "m.ply")


def test_chunk_jobs_given_point_files_read_a_store_made_before_and_never_ingest(tmp_path):
    job = ["reconstruct", MONTPELLIER[0], "--workdir", str(tmp_path / "W"), "--chunks", "0",
           *RUN]
    proc = run_mpirecon(job, n=2, timeout=120)
    assert proc.returncode == 2
    assert "--chunks jobs share one store: name it with --store" in proc.stderr
    assert os.listdir(tmp_path) == []  # refused before any file was made
    store = str(tmp_path / "s.h5")
    proc = run_mpirecon([*job, "--store", store], n=2, timeout=120)
    assert proc.returncode == 2 and "--chunks jobs never ingest" in proc.stderr
    assert not os.path.exists(store)
    ingest([MONTPELLIER[0]], store)
    proc = run_mpirecon([*job, "--store", store, "--solver", "open3d"], n=2, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert f"reusing the store {store}" in proc.stderr
