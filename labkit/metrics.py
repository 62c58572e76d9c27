"""Reconstruction metrics against ground truth.

All inputs are ``(N, 3)`` arrays in metres (or Open3D point clouds); results in millimetres or
percent as their names say. Definitions follow Tanks and Temples (Knapitsch et al. 2017):
precision is the share of reconstructed points within ``tau`` of the ground truth, recall
(completeness) the share of ground-truth samples within ``tau`` of the reconstruction, and the
F-score their harmonic mean.
"""

from __future__ import annotations

import numpy as np

from labkit.errors import ConfigError

__all__ = [
    "as_points",
    "nearest_distances",
    "reconstruction_metrics",
    "voxel_gap_pct",
    "distinct",
    "fragments",
    "room_box",
    "observed_volume",
    "missing_volume_pct",
    "raw_points",
    "plane_fit",
    "plane_residuals",
    "wall_rms",
    "seam_gap_mm",
    "drift_per_2m_mm",
    "align_umeyama",
    "trajectory_errors",
]


def as_points(cloud) -> np.ndarray:
    """``(N, 3)`` float64 array from an array or an Open3D point cloud / mesh."""
    if hasattr(cloud, "points"):
        return np.asarray(cloud.points, dtype=np.float64)
    if hasattr(cloud, "vertices"):
        return np.asarray(cloud.vertices, dtype=np.float64)
    pts = np.asarray(cloud, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ConfigError(f"points have shape {pts.shape}: expected (N, 3)")
    return pts


def nearest_distances(source, target, max_m: float | None = None) -> np.ndarray:
    """Distance (metres) from every source point to its nearest target point (KD-tree).

    With ``max_m`` the search stops at that radius and a point with no target point within
    it gets ``inf`` (the distances below ``max_m`` are exact): enough to count the points
    within a threshold, and several times faster than the full search."""
    from scipy.spatial import cKDTree

    src, tgt = as_points(source), as_points(target)
    if len(tgt) == 0:
        return np.full(len(src), np.inf)
    bound = np.inf if max_m is None else float(max_m)
    d, _ = cKDTree(tgt).query(src, k=1, workers=-1, distance_upper_bound=bound)
    return d


def reconstruction_metrics(recon, gt_samples, tau_m: float, gt_mesh=None) -> dict[str, float]:
    """Accuracy, completeness and F-score of a reconstruction.

    Parameters
    ----------
    recon : (N, 3) reconstructed points, metres
    gt_samples : (M, 3) points sampled uniformly on the ground-truth surface (200k or more)
    tau_m : float, metres
        Distance threshold (2 mm for the figure, 10 mm for rooms).
    gt_mesh : open3d.geometry.TriangleMesh, optional
        When given, the reconstruction-to-truth distance is the exact point-to-surface
        distance (Open3D ray-casting scene) instead of the distance to the nearest sample.

    Returns
    -------
    dict with ``accuracy_mm`` (mean recon -> truth distance), ``accuracy_median_mm``,
    ``precision_pct``, ``completeness_pct`` (truth samples within tau of recon),
    ``fscore`` (in [0, 1]), ``tau_mm``, ``points``.
    """
    if tau_m <= 0:
        raise ConfigError(f"tau_m={tau_m}: must be positive (metres)")
    rec, gt = as_points(recon), as_points(gt_samples)
    if len(rec) == 0:
        return {
            "accuracy_mm": float("nan"),
            "accuracy_median_mm": float("nan"),
            "precision_pct": 0.0,
            "completeness_pct": 0.0,
            "fscore": 0.0,
            "tau_mm": 1000 * tau_m,
            "points": 0,
        }
    if gt_mesh is not None:
        d_acc = mesh_distances(rec, gt_mesh)
    else:
        d_acc = nearest_distances(rec, gt)
    d_comp = nearest_distances(gt, rec, max_m=tau_m)  # only whether within tau counts
    precision = float(np.mean(d_acc < tau_m))
    recall = float(np.mean(d_comp < tau_m))
    f = 0.0 if precision + recall == 0 else 2 * precision * recall / (precision + recall)
    return {
        "accuracy_mm": 1000 * float(d_acc.mean()),
        "accuracy_median_mm": 1000 * float(np.median(d_acc)),
        "precision_pct": 100 * precision,
        "completeness_pct": 100 * recall,
        "fscore": f,
        "tau_mm": 1000 * tau_m,
        "points": int(len(rec)),
    }


def fragments(cloud, eps_m: float = 0.004, min_points: int = 30) -> int:
    """Number of connected pieces of a cloud (DBSCAN, ``eps_m``) with >= ``min_points``:
    how fragmented a scan's surface is (the figure scan's "fragments"; no ground truth)."""
    import open3d as o3d

    if len(cloud.points) == 0:
        return 0
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        labels = np.asarray(cloud.cluster_dbscan(eps=eps_m, min_points=10))
    labels = labels[labels >= 0]
    if len(labels) == 0:
        return 0
    return int(np.sum(np.bincount(labels) >= min_points))


def mesh_distances(points, mesh) -> np.ndarray:
    """Exact unsigned distance (metres) from points to a triangle mesh's surface."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    q = o3d.core.Tensor(as_points(points).astype(np.float32))
    return scene.compute_distance(q).numpy().astype(np.float64)


def _packed_voxels(*indices: np.ndarray) -> list[np.ndarray]:
    """The distinct voxels of each (N, 3) int64 index array as sorted 1-D int64 keys, one
    encoding for all (a voxel has the same key in each), so that sets of voxels compare with
    1-D set operations: a sort of N numbers instead of ``np.unique(axis=0)``'s sort of
    3-column rows (:func:`voxel_gap_pct` on a million points: 0.13 against 1.98 s)."""
    nonempty = [i for i in indices if len(i)]
    if not nonempty:
        return [np.zeros(0, np.int64) for _ in indices]
    lo = np.min([i.min(axis=0) for i in nonempty], axis=0)
    span = np.max([i.max(axis=0) for i in nonempty], axis=0) - lo + 1
    if float(np.prod(span.astype(np.float64))) >= 2.0**62:  # too wide to pack: rows instead
        dt = np.dtype((np.void, 8 * 3))
        return [np.unique(np.ascontiguousarray(i).view(dt).ravel()) for i in indices]
    return [distinct((i[:, 0] - lo[0]) * (span[1] * span[2]) + (i[:, 1] - lo[1]) * span[2]
                     + (i[:, 2] - lo[2])) for i in indices]


def distinct(keys: np.ndarray) -> np.ndarray:
    """The sorted distinct values of a 1-D array: ``np.unique(keys)``, by a sort and a
    comparison of neighbours (numpy 2.4's ``np.unique`` of a million int64 keys took 0.9 s,
    this 25 ms)."""
    k = np.sort(np.asarray(keys).ravel())
    if len(k) == 0:
        return k
    keep = np.empty(len(k), bool)
    keep[0] = True
    np.not_equal(k[1:], k[:-1], out=keep[1:])
    return k[keep]


def voxel_gap_pct(recon, gt_samples, voxel_m: float = 0.05) -> float:
    """Share (%) of voxels holding ground-truth surface that hold no reconstructed point.

    The study's "missing-data volume" at 5 cm voxels. The voxel grid is anchored at the
    world origin so that two reconstructions of the same scene are compared on one grid.
    """
    if voxel_m <= 0:
        raise ConfigError(f"voxel_m={voxel_m}: must be positive (metres)")
    gt_idx = np.floor(as_points(gt_samples) / voxel_m).astype(np.int64)
    rec = as_points(recon)
    if len(rec) == 0:
        return 100.0
    gt_keys, rec_keys = _packed_voxels(gt_idx, np.floor(rec / voxel_m).astype(np.int64))
    at = np.minimum(np.searchsorted(rec_keys, gt_keys), len(rec_keys) - 1)
    hit = rec_keys[at] == gt_keys  # both sorted and distinct
    return 100.0 * float(1.0 - hit.mean())


def plane_fit(points) -> tuple[np.ndarray, float]:
    """Least-squares plane ``n . x = d`` through points (SVD); returns unit ``n`` and ``d``."""
    pts = as_points(points)
    if len(pts) < 3:
        raise ConfigError(f"plane_fit needs at least 3 points, got {len(pts)}")
    c = pts.mean(axis=0)
    _, _, vt = np.linalg.svd(pts - c, full_matrices=False)
    n = vt[-1]
    return n, float(n @ c)


def plane_residuals(points, normal, offset) -> np.ndarray:
    """Signed distances (metres) of points to the plane ``normal . x = offset``."""
    n = np.asarray(normal, dtype=np.float64)
    norm = np.linalg.norm(n)
    return (as_points(points) @ n - offset) / norm


def wall_rms(points, normal, offset, *, band_m: float = 0.05, bounds=None) -> dict[str, float]:
    """RMS residual of the points on a plane wall, to the true plane and to a fitted plane.

    Parameters
    ----------
    points : (N, 3) reconstructed points (or mesh vertices), metres
    normal, offset : the true wall plane ``normal . x = offset``
    band_m : points within this distance of the true plane count as the wall's
    bounds : ((xmin, ymin, zmin), (xmax, ymax, zmax)), optional
        Restrict to the wall's extent (away from corners and furniture).

    Returns
    -------
    dict with ``wall_rms_mm`` (to the true plane), ``wall_rms_fit_mm`` (to the plane fitted to
    the same points, which a real user can measure too), ``wall_points``.
    """
    pts = as_points(points)
    if bounds is not None:
        lo, hi = (np.asarray(b, dtype=np.float64) for b in bounds)
        pts = pts[np.all((pts >= lo) & (pts <= hi), axis=1)]
    r = plane_residuals(pts, normal, offset)
    on = np.abs(r) < band_m
    pts, r = pts[on], r[on]
    if len(pts) < 3:
        return {"wall_rms_mm": float("nan"), "wall_rms_fit_mm": float("nan"), "wall_points": 0}
    n_fit, d_fit = plane_fit(pts)
    r_fit = plane_residuals(pts, n_fit, d_fit)
    return {
        "wall_rms_mm": 1000 * float(np.sqrt(np.mean(r**2))),
        "wall_rms_fit_mm": 1000 * float(np.sqrt(np.mean(r_fit**2))),
        "wall_points": int(len(pts)),
    }


def seam_gap_mm(
    points_a,
    points_b,
    normal,
    offset,
    *,
    band_m: float = 0.05,
    radius_m: float = 0.02,
    min_neighbours: int = 5,
) -> float:
    """Median gap (mm) between two reconstructions of the same wall where they overlap.

    For every wall point of ``b`` with at least ``min_neighbours`` wall points of ``a`` within
    ``radius_m`` (measured in the wall plane), the gap is the distance along the wall normal
    between the point and the mean of those neighbours. Returns NaN without overlap.
    """
    from scipy.spatial import cKDTree

    n = np.asarray(normal, dtype=np.float64)
    n = n / np.linalg.norm(n)
    a, b = as_points(points_a), as_points(points_b)
    a = a[np.abs(plane_residuals(a, n, offset)) < band_m]
    b = b[np.abs(plane_residuals(b, n, offset)) < band_m]
    if len(a) < min_neighbours or len(b) == 0:
        return float("nan")
    # in-plane coordinates
    e1 = np.cross(n, [1.0, 0, 0] if abs(n[0]) < 0.9 else [0, 1.0, 0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    a2, b2 = np.c_[a @ e1, a @ e2], np.c_[b @ e1, b @ e2]
    tree = cKDTree(a2)
    neigh = tree.query_ball_point(b2, r=radius_m, workers=-1)
    ha, hb = a @ n, b @ n
    gaps = [
        abs(hb[i] - ha[idx].mean()) for i, idx in enumerate(neigh) if len(idx) >= min_neighbours
    ]
    return 1000 * float(np.median(gaps)) if gaps else float("nan")


def drift_per_2m_mm(estimated_positions, true_positions, *, at_end: bool = False) -> float:
    """Position error (mm) per 2 m of true path, averaged over the stops after the first
    (``at_end``: of the last stop alone).

    For stop k the error ``|est_k - true_k|`` is divided by the true path length from stop 0
    to stop k and multiplied by 2 m (the study quotes wheel-odometry drift as 3-4 cm per
    2 m). The mean weighs an error that does not grow (one registration's offset, carried
    by every later stop) by 2 m over the first hop's length; the last stop's alone is the
    error the whole path accumulated, per 2 m of it.

    Parameters
    ----------
    estimated_positions, true_positions : (K, 2 or 3) positions of the stops, metres, in a
        common frame whose origin is the first stop (K >= 2).
    """
    est = np.asarray(estimated_positions, dtype=np.float64)
    true = np.asarray(true_positions, dtype=np.float64)
    if est.shape != true.shape or len(est) < 2:
        raise ConfigError("drift_per_2m_mm needs matching (K >= 2) estimated and true positions")
    path = np.cumsum(np.linalg.norm(np.diff(true, axis=0), axis=1))
    err = np.linalg.norm(est[1:] - true[1:], axis=1)
    ok = path > 1e-6
    if at_end:
        return 1000 * float(err[-1] * 2.0 / path[-1]) if ok[-1] else float("nan")
    if not np.any(ok):
        return float("nan")
    return 1000 * float(np.mean(err[ok] * 2.0 / path[ok]))


# --------------------------------------------------------------------------------------------
# Trajectories (TUM RGB-D benchmark definitions, Sturm et al. 2012)
# --------------------------------------------------------------------------------------------


def _positions(poses) -> np.ndarray:
    P = np.asarray(poses, dtype=np.float64)
    if P.ndim != 3 or P.shape[1:] != (4, 4):
        raise ConfigError(f"poses have shape {P.shape}: expected (N, 4, 4) camera-to-world")
    return P


def align_umeyama(estimated, reference, *, with_scale: bool = False) -> np.ndarray:
    """The similarity (rigid unless ``with_scale``) that best maps estimated camera centres
    onto the reference ones in the least-squares sense (Umeyama 1991).

    Parameters
    ----------
    estimated, reference : (N, 4, 4) camera-to-world poses (or (N, 3) positions), N >= 3

    Returns
    -------
    (4, 4) float64 ``S`` with ``S @ estimated[i]`` aligned to ``reference[i]``.
    """
    a = np.asarray(estimated, dtype=np.float64)
    b = np.asarray(reference, dtype=np.float64)
    a = a[:, :3, 3] if a.ndim == 3 else a
    b = b[:, :3, 3] if b.ndim == 3 else b
    if a.shape != b.shape or a.ndim != 2 or a.shape[1] != 3:
        raise ConfigError(f"trajectories of shapes {a.shape} and {b.shape}: expected equal (N, 3)")
    if len(a) < 3:
        raise ConfigError(f"aligning trajectories needs at least 3 poses, got {len(a)}")
    ma, mb = a.mean(0), b.mean(0)
    A, B = a - ma, b - mb
    U, D, Vt = np.linalg.svd(B.T @ A / len(a))
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1.0
    R = U @ S @ Vt
    scale = float(np.trace(np.diag(D) @ S) / A.var(0).sum()) if with_scale else 1.0
    T = np.eye(4)
    T[:3, :3] = scale * R
    T[:3, 3] = mb - scale * R @ ma
    return T


def _rot_angle_deg(R: np.ndarray) -> np.ndarray:
    c = (np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


def trajectory_errors(estimated, reference, *, valid=None, delta: int = 1) -> dict[str, float]:
    """Absolute trajectory error and relative pose error of an estimated trajectory.

    Definitions of the TUM RGB-D benchmark: the ATE is measured on camera centres after the
    rigid (SE(3), no scale) Umeyama alignment of the estimate onto the reference; the RPE
    compares relative motions over ``delta`` frames, ``E_i = (Q_i^-1 Q_{i+d})^-1
    (P_i^-1 P_{i+d})``, translational part in metres and rotation angle in degrees (RMSE over
    all pairs; independent of any alignment).

    Parameters
    ----------
    estimated, reference : (N, 4, 4) camera-to-world poses, frame for frame
    valid : (N,) bool, optional
        Frames that have a reference pose (others are left out of both errors).
    delta : int, frames
        Step of the relative pose error.

    Returns
    -------
    dict with ``ate_rmse_m``, ``ate_mean_m``, ``ate_median_m``, ``ate_max_m``,
    ``rpe_trans_m``, ``rpe_rot_deg``, ``rpe_delta_frames``, ``gt_frames``, ``path_length_m``
    (of the reference).
    """
    P, Q = _positions(estimated), _positions(reference)
    if P.shape != Q.shape:
        raise ConfigError(f"{len(P)} estimated poses for {len(Q)} reference poses")
    ok = np.ones(len(P), bool) if valid is None else np.asarray(valid, bool)
    if ok.shape != (len(P),):
        raise ConfigError(f"valid has shape {ok.shape}: expected ({len(P)},)")
    if delta < 1:
        raise ConfigError(f"delta={delta}: must be >= 1 frame")
    idx = np.flatnonzero(ok)
    S = align_umeyama(P[idx], Q[idx])
    aligned = P[idx, :3, 3] @ S[:3, :3].T + S[:3, 3]
    err = np.linalg.norm(aligned - Q[idx, :3, 3], axis=1)
    pairs = [(i, i + delta) for i in range(len(P) - delta) if ok[i] and ok[i + delta]]
    out = {
        "ate_rmse_m": float(np.sqrt(np.mean(err**2))),
        "ate_mean_m": float(err.mean()),
        "ate_median_m": float(np.median(err)),
        "ate_max_m": float(err.max()),
        "gt_frames": int(len(idx)),
        "rpe_delta_frames": int(delta),
        "path_length_m": float(np.linalg.norm(np.diff(Q[idx, :3, 3], axis=0), axis=1).sum()),
    }
    if pairs:
        i, j = np.array(pairs).T
        rel_p = np.linalg.inv(P[i]) @ P[j]
        rel_q = np.linalg.inv(Q[i]) @ Q[j]
        E = np.linalg.inv(rel_q) @ rel_p
        out["rpe_trans_m"] = float(np.sqrt(np.mean(np.sum(E[:, :3, 3] ** 2, axis=1))))
        out["rpe_rot_deg"] = float(np.sqrt(np.mean(_rot_angle_deg(E[:, :3, :3]) ** 2)))
    return out


# --------------------------------------------------------------------------------------------
# Missing data of a room scan: the study's "missing-data volume at 5 cm voxels"
# --------------------------------------------------------------------------------------------


def room_box(points, *, quantile: float = 0.005, yaw_step_deg: float = 1.0, bin_m: float = 0.02):
    """The room a scan's points enclose, without ground truth.

    The horizontal orientation is the yaw, searched in ``yaw_step_deg`` steps over +-45 deg,
    whose box around all but ``quantile`` of the points on each side has the smallest floor
    area (the scan's own axes kept unless another yaw's box is 0.5 % smaller), so that a room
    scanned at an angle to its walls gets its own box. In that frame each horizontal side of
    the box is the wall: the ``bin_m`` slab of points on that side of the median that spans
    the most of the room's width (10 cm cells along the other axis, points within 15 cm of the
    floor and the ceiling left out; a wall runs from corner to corner, a cupboard's front or
    a corridor seen through a door does not), so that what lies beyond a door or a window
    does not widen the room. Vertically the box holds all but ``quantile`` of the points (a
    low camera may never see the ceiling).

    Returns
    -------
    (R, lo, hi): ``R`` (3, 3) rotation from the scan's frame to the box's frame (a yaw about
    z), ``lo`` and ``hi`` the box's corners in the box's frame (metres)
    """
    pts = as_points(points)
    if len(pts) < 10:
        raise ConfigError(
            f"room_box: {len(pts)} points; a room's extent needs a scan with points"
        )
    if not 0 <= quantile < 0.5:
        raise ConfigError(f"room_box: quantile={quantile}: must be in [0, 0.5)")
    if len(pts) > 200_000:
        pts = pts[np.random.default_rng(0).choice(len(pts), 200_000, replace=False)]
    yaws = np.arange(-45.0, 45.0, yaw_step_deg)
    yaws = yaws[np.argsort(np.abs(yaws), kind="stable")]  # 0 first: the scan's own axes
    best = None
    for yaw in np.deg2rad(yaws):
        c, s = np.cos(yaw), np.sin(yaw)
        R = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
        q = (pts[::4] @ R.T)[:, :2]  # the floor's extent: z plays no part
        lo, hi = np.quantile(q, [quantile, 1 - quantile], axis=0)
        area = float(np.prod(hi - lo))
        if best is None or area < best[0] * 0.995:  # a clearly smaller box, not noise
            best = (area, R)
    R = best[1]
    q = pts @ R.T
    lo, hi = np.quantile(q, [quantile, 1 - quantile], axis=0)
    upright = q[(q[:, 2] > lo[2] + 0.15) & (q[:, 2] < hi[2] - 0.15)]  # off floor and ceiling
    if len(upright) >= 10:
        q = upright
    for ax in (0, 1):
        a0, a1 = np.quantile(q[:, ax], [0.0005, 0.9995])
        n_bins = int(np.ceil((a1 - a0) / bin_m))
        if n_bins < 4:
            continue
        b = np.clip(((q[:, ax] - a0) / bin_m).astype(np.int64), 0, n_bins - 1)
        cell = np.floor(q[:, 1 - ax] / 0.1).astype(np.int64)
        cell -= cell.min()
        pairs = distinct(b * (int(cell.max()) + 1) + cell)
        span = np.bincount(pairs // (int(cell.max()) + 1), minlength=n_bins)  # 10 cm cells
        mid = int(np.clip((np.median(q[:, ax]) - a0) / bin_m, 1, n_bins - 2))
        lo[ax] = a0 + bin_m * int(np.argmax(span[:mid]))
        hi[ax] = a0 + bin_m * (mid + 1 + int(np.argmax(span[mid + 1:])) + 1)
    return R, lo, hi


def observed_volume(
    depths,
    poses,
    intrinsics,
    box,
    *,
    voxel_m: float = 0.05,
    depth_max_m: float = 6.0,
) -> dict[str, np.ndarray]:
    """Which ``voxel_m`` voxels of a box the frames looked at, and which they observed.

    A voxel is *in view* when its centre lies in the view frustum of at least one frame
    (in front of the camera, inside the image, at most ``depth_max_m`` deep), and *observed*
    when a frame that looks at it measured depth there: its centre is at most half a voxel
    diagonal behind the depth of the pixel it projects to (free space in front of a surface,
    or the surface itself). What is in view and not observed is missing: hidden behind a
    nearer surface, or where the sensor returned no depth (glass, dark or shiny surfaces,
    grazing angles, beyond ``depth_max_m``). Projective, as a TSDF integrates.

    Parameters
    ----------
    depths : sequence of (H, W) float depth maps, metres, 0 = invalid
    poses : (N, 4, 4) camera-to-world poses of the frames
    intrinsics : the frames' :class:`labkit.camera.Intrinsics` (one for all)
    box : ``(R, lo, hi)`` from :func:`room_box`

    Returns
    -------
    dict of (X, Y, Z) bool grids ``in_view`` and ``observed``, the grid's ``centres`` (world
    frame, (X, Y, Z, 3)) and its ``shape``
    """
    from labkit.camera import project

    if voxel_m <= 0:
        raise ConfigError(f"voxel_m={voxel_m}: must be positive (metres)")
    poses = np.asarray(poses, dtype=np.float64)
    if len(depths) != len(poses):
        raise ConfigError(f"observed_volume: {len(depths)} depth maps but {len(poses)} poses")
    R, lo, hi = box
    shape = tuple(int(n) for n in np.maximum(np.ceil((np.asarray(hi) - lo) / voxel_m), 1))
    idx = np.indices(shape).reshape(3, -1).T
    centres = ((idx + 0.5) * voxel_m + lo) @ np.asarray(R)  # box frame -> world
    in_view = np.zeros(len(centres), bool)
    observed = np.zeros(len(centres), bool)
    slack = 0.5 * np.sqrt(3.0) * voxel_m
    w, h = intrinsics.width, intrinsics.height
    for depth, T in zip(depths, poses, strict=True):
        pc = (centres - T[:3, 3]) @ T[:3, :3]
        uv, z = project(pc, intrinsics)
        ui, vi = np.rint(uv[:, 0]), np.rint(uv[:, 1])
        look = (z > 0) & (z <= depth_max_m) & (ui >= 0) & (ui < w) & (vi >= 0) & (vi < h)
        look &= np.isfinite(ui)
        d = np.zeros(len(z))
        d[look] = np.asarray(depth)[vi[look].astype(int), ui[look].astype(int)]
        valid = look & (d > 0) & (d <= depth_max_m)
        in_view |= look
        observed |= valid & (z <= d + slack)
    return {
        "in_view": in_view.reshape(shape),
        "observed": observed.reshape(shape),
        "centres": centres.reshape(*shape, 3),
        "shape": np.array(shape),
    }


def missing_volume_pct(
    depths, poses, intrinsics, *, voxel_m: float = 0.05, depth_max_m: float = 6.0, box=None,
    points=None,
) -> float:
    """The study's "missing-data volume at 5 cm voxels", without ground truth: the share (%)
    of the room's volume in the scan's field of view that no frame observed
    (:func:`observed_volume`), the room being ``box`` or the :func:`room_box` of ``points``
    (the scan's cloud). The inside of solid furniture is never observed and counts as missing,
    for a static and a mobile scan alike. See ``docs/decisions.md`` for why this reading."""
    if box is None:
        if points is None:
            raise ConfigError("missing_volume_pct: give the room's box or the scan's points")
        box = room_box(points)
    grid = observed_volume(depths, poses, intrinsics, box, voxel_m=voxel_m,
                           depth_max_m=depth_max_m)
    seen = int(grid["in_view"].sum())
    if seen == 0:
        return 100.0
    return 100.0 * (1.0 - grid["observed"][grid["in_view"]].sum() / seen)


def raw_points(depths, depth_max_m: float = 6.0) -> int:
    """Points the frames hold before any merge: valid depths (0 < z <= ``depth_max_m``)
    summed over the frames, the study's count ("about 2.1 M -> 5.4 M points")."""
    return int(sum(int(np.count_nonzero((d > 0) & (d <= depth_max_m))) for d in depths))
