"""The live view: fed while a sequence fuses, an image rewritten on disk (and a widget)."""

from __future__ import annotations

import json

import numpy as np
import pytest

o3d = pytest.importorskip("open3d")

from labkit import recon as R  # noqa: E402
from labkit.recon.live import LiveView, project_points, shade  # noqa: E402


def test_projected_points_and_their_shading():
    xs, ys = np.meshgrid(np.linspace(-1, 1, 60), np.linspace(-0.8, 0.8, 50))
    plane = np.stack([xs.ravel(), ys.ravel(), np.full(xs.size, 2.0)], 1)  # z = 2 m, facing
    depth = project_points(plane, np.eye(4), 80.0, 80.0, 39.5, 29.5, 80, 60)
    assert depth.shape == (60, 80)
    assert np.all(depth[depth > 0] == pytest.approx(2.0)) and (depth > 0).mean() > 0.5
    lit = shade(depth, 80.0, 80.0)
    inner = lit[25:35, 35:45, 0]
    assert inner.min() >= 250  # a plane facing the camera is lit fully


@pytest.fixture(scope="module")
def arc_frames():
    from tests.recon.test_dense import _arc, _frames

    return _frames(_arc(12, 3.0))


def test_the_view_is_fed_every_frame_and_writes_its_last_image(arc_frames, tmp_path):
    import cv2

    view = LiveView(tmp_path / "live.png", min_interval_s=0.0, widget=False)
    rec = R.reconstruct(arc_frames, R.ReconstructionParams(), progress=False, live=view)
    assert view.frames_seen == len(arc_frames) and view.updates == len(arc_frames)
    img = cv2.imread(str(tmp_path / "live.png"))
    assert img is not None and img.shape == view.image.shape
    assert img.shape[1] == 3 * view.panel_width
    panel = img[:-28, view.panel_width : 2 * view.panel_width]
    assert (panel.max(axis=2) > 0).mean() > 0.3  # the model, seen from the last pose
    assert rec.timings["live"] > 0
    assert not list(tmp_path.glob(".*.tmp"))  # written through a temporary name


def test_the_interval_limits_the_images_and_the_last_frame_is_drawn(arc_frames, tmp_path):
    view = LiveView(tmp_path / "live.png", min_interval_s=3600.0, widget=False)
    R.reconstruct(arc_frames, R.ReconstructionParams(), progress=False, live=view)
    assert view.frames_seen == len(arc_frames)
    assert view.updates == 2  # the first frame, then the last one at close()


def test_cli_live_writes_the_view_into_the_run_folder(tmp_path):
    from conftest import require_dataset

    from labkit.cli import main

    out = tmp_path / "run"
    rc = main(["reconstruct", str(require_dataset("shelf_bin")), "--quick", "--live",
               "--out", str(out)])
    assert rc == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["live_frames"] == m["frames"] == 12 and m["live_updates"] >= 2
    assert (out / "live.png").stat().st_size > 5000
    run = json.loads((out / "run.json").read_text())
    assert run["config"]["live"] is True
