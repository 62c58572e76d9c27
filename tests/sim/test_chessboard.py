"""The chessboard target: detectable by OpenCV, with exact ground truth."""

from __future__ import annotations

import cv2
import numpy as np

from labkit.camera import project
from labkit.sim import chessboard_object_points, d435_rgb, render_chessboard_views


def test_opencv_finds_all_corners_and_calibration_recovers_intrinsics():
    views = render_chessboard_views(18, np.random.default_rng(0), d435_rgb(supersample=2))
    assert len(views.images) == 18 and views.T_cam_board.shape == (18, 4, 4)
    found, obj, img, errs = 0, [], [], []
    for k, im in enumerate(views.images):
        assert im.shape == (480, 640, 3) and im.dtype == np.uint8
        gray = cv2.cvtColor(im, cv2.COLOR_RGB2GRAY)
        ok, corners = cv2.findChessboardCorners(gray, views.pattern_size)
        if not ok or len(corners) != 54:
            continue
        corners = cv2.cornerSubPix(
            gray, corners, (5, 5), (-1, -1),
            (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 1e-3),
        )
        found += 1
        c = corners.reshape(-1, 2)
        truth = views.image_points[k]
        # OpenCV may order the corners from either end
        if np.abs(c[::-1] - truth).max() < np.abs(c - truth).max():
            c = c[::-1]
        errs.append(np.sqrt(np.mean(np.sum((c - truth) ** 2, axis=1))))
        obj.append(views.object_points)
        img.append(corners)
    assert found >= 15
    assert np.median(errs) < 0.3  # detected corners sit on the true projections
    # the board (white border included) covers 30-60 % of the image
    s = views.square_size_m
    outline = np.array([[-2 * s, -2 * s, 0], [10 * s, -2 * s, 0], [10 * s, 7 * s, 0],
                        [-2 * s, 7 * s, 0]])
    for T in views.T_cam_board:
        uv, _ = project(outline @ T[:3, :3].T + T[:3, 3], views.intrinsics)
        assert 0.25 < cv2.contourArea(uv.astype(np.float32)) / (640 * 480) < 0.65
    rms, K, dist, _, _ = cv2.calibrateCamera(obj, img, (640, 480), None, None)
    assert rms < 0.3  # the study's target reprojection error
    assert abs(K[0, 0] / views.intrinsics.fx - 1) < 0.01
    assert abs(K[0, 2] - views.intrinsics.cx) < 5


def test_object_points_layout():
    p = chessboard_object_points(0.03)
    assert p.shape == (54, 3) and p.dtype == np.float32
    assert np.allclose(p[1] - p[0], [0.03, 0, 0]) and np.allclose(p[9] - p[0], [0, 0.03, 0])
