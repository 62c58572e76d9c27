"""Artefacts appear whole or not at all, never through a link (labkit.atomic)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from labkit import atomic
from labkit.errors import ConfigError


def test_a_failed_writer_leaves_the_previous_file_and_no_temporary(tmp_path):
    path = tmp_path / "table.csv"
    path.write_text("old\n")
    with pytest.raises(RuntimeError, match="disk gone"):
        with atomic.atomic_path(path) as tmp:
            tmp.write_text("half")
            raise RuntimeError("disk gone")
    assert path.read_text() == "old\n"
    assert os.listdir(tmp_path) == ["table.csv"]


def test_the_temporary_keeps_the_extension_for_writers_that_read_it(tmp_path):
    import open3d as o3d

    from labkit import io

    mesh = o3d.geometry.TriangleMesh.create_box()
    io.write_mesh(tmp_path / "box.ply", mesh)
    io.write_mesh(tmp_path / "box.stl", mesh)
    assert len(io.read_mesh(tmp_path / "box.ply").vertices) == 8
    assert sorted(os.listdir(tmp_path)) == ["box.ply", "box.stl"]
    assert atomic.is_temporary(f".box.{os.getpid()}.tmp.ply")
    assert not atomic.is_temporary("box.ply") and not atomic.is_temporary(".hidden")


def test_a_link_is_refused_and_its_target_left_alone(tmp_path):
    elsewhere = tmp_path / "elsewhere.txt"
    elsewhere.write_text("a file outside the run folder\n")
    out = tmp_path / "out"
    out.mkdir()
    (out / "trajectory.txt").symlink_to(elsewhere)
    with pytest.raises(ConfigError, match=r"trajectory\.txt is a symbolic link .*elsewhere"):
        atomic.atomic_write_text(out / "trajectory.txt", "new\n")
    assert elsewhere.read_text() == "a file outside the run folder\n"


def test_reconstruct_refuses_a_linked_output_before_any_work(tmp_path, monkeypatch):
    from labkit.runner import reconstruct

    elsewhere = tmp_path / "precious.ply"
    elsewhere.write_bytes(b"not yours")
    out = tmp_path / "run"
    out.mkdir()
    (out / "mesh.ply").symlink_to(elsewhere)

    def never(*a, **k):
        raise AssertionError("the sequence was opened: the link was not refused first")

    monkeypatch.setattr(reconstruct, "open_sequence", never)
    for overwrite in (False, True):
        with pytest.raises(ConfigError, match=r"mesh\.ply is a symbolic link"):
            reconstruct.run(tmp_path / "nowhere", out, overwrite=overwrite)
    assert elsewhere.read_bytes() == b"not yours"


_WRITER = r"""
import sys
import numpy as np
import open3d as o3d
import pandas as pd
from labkit import io, results
out = sys.argv[1]
rng = np.random.default_rng(0)
pts = rng.normal(size=(200_000, 3))
pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
table = pd.DataFrame({"a": np.arange(200_000), "b": rng.normal(size=200_000)})
print("ready", flush=True)
while True:
    io.write_point_cloud(f"{out}/cloud.ply", pcd)
    print("wrote", flush=True)
    results.write_table(table, out, "results")
    print("wrote", flush=True)
    io.write_depth_png(f"{out}/depth.png", np.full((480, 640), 1.5, np.float32), 1000.0)
    print("wrote", flush=True)
"""


def test_files_under_their_final_names_are_whole_after_random_kills(tmp_path):
    """kill -9 at seeded random moments of a writer's output loop: every file under its
    final name reads back complete (the point count against the PLY header, the CSV's rows,
    the PNG's pixels)."""
    import cv2
    import pandas as pd

    from labkit import io

    rng = np.random.default_rng(28)
    checked = 0
    for k in range(8):
        out = tmp_path / f"kill{k}"
        out.mkdir()
        proc = subprocess.Popen(
            [sys.executable, "-c", _WRITER, str(out)], stdout=subprocess.PIPE, text=True
        )
        assert proc.stdout.readline().strip() == "ready"
        # kill after a seeded random number of completed files (events, not times): the
        # writer is then inside the next file's write, whichever of the three it is, on a
        # slow machine as on a fast one
        for _ in range(int(rng.integers(1, 7))):
            assert proc.stdout.readline().strip() == "wrote"
        proc.kill()
        proc.wait()
        if (out / "cloud.ply").exists():
            assert len(io.read_point_cloud(out / "cloud.ply").points) == 200_000
            checked += 1
        if (out / "results.csv").exists():
            assert len(pd.read_csv(out / "results.csv")) == 200_000
            checked += 1
        if (out / "depth.png").exists():
            img = cv2.imread(str(out / "depth.png"), cv2.IMREAD_UNCHANGED)
            assert img is not None and img.shape == (480, 640) and (img == 1500).all()
            checked += 1
        stray = [p.name for p in out.iterdir() if p.name.startswith(".")]
        assert all(atomic.is_temporary(n) for n in stray), stray
    assert checked >= 8  # every kill came after one whole cloud.ply at least


def test_a_linked_folder_inside_the_run_folder_is_refused_before_any_work(tmp_path):
    from labkit.runner.experiment import RunFolder

    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    out = tmp_path / "run"
    out.mkdir()
    (out / "frames").symlink_to(elsewhere)
    with pytest.raises(ConfigError, match=r"a folder inside --out: .*frames is a symbolic link"):
        RunFolder(out, "demo", {}).prepare()
    assert not (out / "run.json").exists() and not any(elsewhere.iterdir())


def test_the_command_line_names_its_flags_in_the_fix(tmp_path, capsys):
    from labkit.cli import main

    empty = tmp_path / "not_a_recording"
    empty.mkdir()
    (empty / "notes.txt").write_text("nothing here\n")
    assert main(["reconstruct", str(empty), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "--format" in err and "no known RGB-D layout" in err


def test_reconstruct_after_a_failure_before_any_output_reuses_the_folder(tmp_path, capsys):
    from conftest import require_dataset

    from labkit.cli import main

    wrong = tmp_path / "wrong_layout"
    wrong.mkdir()
    (wrong / "notes.txt").write_text("not a recording\n")
    out = tmp_path / "out"
    assert main(["reconstruct", str(wrong), "--out", str(out)]) == 2
    assert json.loads((out / "run.json").read_text())["status"] == "failed"
    # the fix: the right folder, the same --out, no --overwrite
    shelf = str(require_dataset("shelf_bin"))
    assert main(["reconstruct", shelf, "--quick", "--out", str(out)]) == 0
    record = json.loads((out / "run.json").read_text())
    assert record["status"] == "ok" and record["replaced_failed_run"]
