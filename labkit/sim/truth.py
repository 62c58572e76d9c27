"""Ground truth of the digital twin's scans: surface samples a rig could see, a room's
interior, the figure scan's object box and the true planes of a room's plain walls.

They depend only on the scene (and, for the figure scan, the true rig geometry), so a study
builds them once per scene and reuses them for every run it measures.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = ["observable_samples", "room_truth_samples", "figure_truth", "plain_wall"]


def observable_samples(
    scene,
    viewpoints: np.ndarray,
    n: int,
    seed: int,
    object_ids: Sequence[int] | None = None,
    max_range_m: float = 10.0,
):
    """Ground-truth surface samples that at least one of ``viewpoints`` can see.

    A sample counts when its face points towards a viewpoint and the segment between them is
    not blocked. For the figure scan the viewpoints are a dense orbit of the rig, so that
    completeness measures what the rig could have captured (the inside of a closed cup or
    the face resting on the plinth cannot be seen from anywhere on the circle).

    Parameters
    ----------
    viewpoints : (V, 3) float, metres, world frame
    n : samples drawn on the surface (before visibility); seed : their RNG seed
    object_ids : sample only these objects (None: all)

    Returns
    -------
    points (M, 3), normals (M, 3), object ids (M,) of the visible samples
    """
    pts, nrm, ids = scene.sample_surface(n, np.random.default_rng(seed), object_ids)
    vp = np.asarray(viewpoints, dtype=np.float64).reshape(-1, 3)
    seen = np.zeros(len(pts), bool)
    for v in vp:
        todo = ~seen
        d = v - pts[todo]
        dist = np.linalg.norm(d, axis=1)
        facing = (np.einsum("ij,ij->i", nrm[todo], d) > 0) & (dist < max_range_m)
        cand = np.flatnonzero(todo)[facing]
        if len(cand) == 0:
            continue
        blocked = scene.occluded(np.repeat(v[None], len(cand), 0), pts[cand], margin_m=1e-3)
        seen[cand[~blocked]] = True
    return pts[seen], nrm[seen], ids[seen]


def room_truth_samples(scene, n: int, seed: int):
    """Interior surface samples of a room scene: inside the room's box, without the faces
    resting on the floor (never visible) and without the corridor beyond the door.

    Returns
    -------
    points (M, 3), normals (M, 3), object ids (M,)
    """
    sx, sy, h = scene.meta["size_m"]
    pts, nrm, ids = scene.sample_surface(n, np.random.default_rng(seed))
    eps = 0.02
    inside = (
        (np.abs(pts[:, 0]) <= sx / 2 + eps)
        & (np.abs(pts[:, 1]) <= sy / 2 + eps)
        & (pts[:, 2] >= -eps)
        & (pts[:, 2] <= h + eps)
    )
    # faces that only look into the wall's inside (outer faces of walls) or into the floor
    resting = (nrm[:, 2] < -0.9) & (pts[:, 2] < 0.01)
    keep = inside & ~resting
    # wall faces pointing outwards (the outer face of an inner wall box) are not interior
    centre = np.array([0.0, 0.0, h / 2])
    outward = np.einsum("ij,ij->i", nrm, pts - centre) > 0
    on_shell = (
        (np.abs(np.abs(pts[:, 0]) - sx / 2) < eps)
        | (np.abs(np.abs(pts[:, 1]) - sy / 2) < eps)
        | (pts[:, 2] < eps)
        | (pts[:, 2] > h - eps)
    )
    keep &= ~(on_shell & outward)
    return pts[keep], nrm[keep], ids[keep]


def figure_truth(
    scene,
    true_rig: Any,
    *,
    n: int,
    seed: int,
    crop_center: Sequence[float],
    crop_size: Sequence[float],
    orbit_step_deg: float = 5,
):
    """Ground truth of the figure scan: the object and its support inside the crop box, as
    far as a camera anywhere on the rig's circle (every ``orbit_step_deg``) could see it.

    Returns
    -------
    samples : (M, 3) observable surface samples; mesh : the objects' mesh (for exact
    point-to-surface distances); samples_all : every sample in the box (full surface)
    """
    ids = [o.object_id for o in scene.objects if o.region != "floor"]
    orbit = [true_rig.T_world_cam(a)[:3, 3] for a in np.arange(0.0, 360.0, orbit_step_deg)]
    pts, _, _ = observable_samples(scene, orbit, n, seed, ids)
    lo = np.asarray(crop_center) - 0.5 * np.asarray(crop_size)
    hi = np.asarray(crop_center) + 0.5 * np.asarray(crop_size)
    inside = np.all((pts >= lo) & (pts <= hi), axis=1)
    all_pts, _, _ = scene.sample_surface(n, np.random.default_rng(seed), ids)
    all_in = all_pts[np.all((all_pts >= lo) & (all_pts <= hi), axis=1)]
    return pts[inside], scene.mesh(ids), all_in


def plain_wall(scene, name: str, margin_m: float = 0.25):
    """True plane of a room's plain wall and its interior bounds.

    Returns
    -------
    n : (3,) unit normal into the room; offset : float, ``n . x = offset`` on the wall;
    bounds : (lo, hi) (3,) each, the wall's interior ``margin_m`` away from its edges
    (unbounded along the normal)
    """
    n, d = scene.planes[name]
    n = np.asarray(n, dtype=np.float64)
    offset = -float(d)
    sx, sy, h = scene.meta["size_m"]
    lo = np.array([-sx / 2 + margin_m, -sy / 2 + margin_m, margin_m])
    hi = np.array([sx / 2 - margin_m, sy / 2 - margin_m, h - margin_m])
    axis = int(np.argmax(np.abs(n)))
    lo[axis], hi[axis] = -10.0, 10.0
    return n, offset, (lo, hi)
