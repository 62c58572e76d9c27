"""Mesh primitives the scene builders assemble: boxes, cylinders, lathed profiles, rods, quads."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

# --------------------------------------------------------------------------------------------
# Mesh primitives used by the builders
# --------------------------------------------------------------------------------------------


def box(size: Sequence[float], center: Sequence[float], yaw_rad: float = 0.0):
    """Axis-aligned box (then yawed about z) ``size = (sx, sy, sz)`` m centred at ``center``."""
    import open3d as o3d

    sx, sy, sz = (float(s) for s in size)
    m = o3d.geometry.TriangleMesh.create_box(sx, sy, sz)
    m.translate((-sx / 2, -sy / 2, -sz / 2))
    if yaw_rad:
        c, s = np.cos(yaw_rad), np.sin(yaw_rad)
        m.rotate(np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]]), center=(0, 0, 0))
    m.translate(tuple(float(c) for c in center))
    return m


def box_minmax(lo: Sequence[float], hi: Sequence[float]):
    """Axis-aligned box from its min and max corners (metres)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    return box(hi - lo, (lo + hi) / 2)


def cylinder(radius: float, height: float, base_center: Sequence[float], resolution: int = 32):
    """Upright (z) closed cylinder standing on ``base_center``."""
    import open3d as o3d

    m = o3d.geometry.TriangleMesh.create_cylinder(radius, height, resolution, 1)
    m.translate((base_center[0], base_center[1], base_center[2] + height / 2))
    return m


def lathe(profile_rz: np.ndarray, center: Sequence[float] = (0, 0, 0), segments: int = 48):
    """Surface of revolution about the vertical axis through ``center``.

    ``profile_rz`` is an (M, 2) polyline of (radius, height) pairs in metres; a point with
    radius 0 closes the surface there. The profile may go up the outside and back down the
    inside (a cup), which gives a real concavity.
    """
    import open3d as o3d

    prof = np.asarray(profile_rz, dtype=np.float64)
    ang = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    ring_v = prof[:, 0][:, None, None] * np.stack([np.cos(ang), np.sin(ang)], -1)[None]
    verts = np.concatenate(
        [ring_v, np.broadcast_to(prof[:, 1][:, None, None], (len(prof), segments, 1))], axis=2
    ).reshape(-1, 3)
    faces = []
    for i in range(len(prof) - 1):
        for j in range(segments):
            a = i * segments + j
            b = i * segments + (j + 1) % segments
            c = (i + 1) * segments + j
            d = (i + 1) * segments + (j + 1) % segments
            faces.append((a, b, d))
            faces.append((a, d, c))
    m = o3d.geometry.TriangleMesh(
        o3d.utility.Vector3dVector(verts + np.asarray(center, float)),
        o3d.utility.Vector3iVector(np.asarray(faces, dtype=np.int32)),
    )
    m.remove_degenerate_triangles()
    m.remove_duplicated_vertices()
    m.remove_unreferenced_vertices()
    m.compute_triangle_normals()
    return m


def rod(p0: Sequence[float], p1: Sequence[float], radius: float, resolution: int = 16):
    """Closed cylinder of ``radius`` from point ``p0`` to ``p1`` (metres)."""
    import open3d as o3d

    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    axis = p1 - p0
    length = float(np.linalg.norm(axis))
    m = o3d.geometry.TriangleMesh.create_cylinder(radius, length, resolution, 1)
    z = np.array([0, 0, 1.0])
    a = axis / length
    v = np.cross(z, a)
    s, c = np.linalg.norm(v), float(z @ a)
    if s < 1e-12:
        R = np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    else:
        K = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
        R = np.eye(3) + K + K @ K * ((1 - c) / s**2)
    m.rotate(R, center=(0, 0, 0))
    m.translate((p0 + p1) / 2)
    return m


def plane_quad(corner: Sequence[float], edge_u: Sequence[float], edge_v: Sequence[float]):
    """Two-triangle rectangle ``corner + a*edge_u + b*edge_v``, a, b in [0, 1]."""
    import open3d as o3d

    c, u, v = (np.asarray(x, float) for x in (corner, edge_u, edge_v))
    verts = np.stack([c, c + u, c + u + v, c + v])
    m = o3d.geometry.TriangleMesh(
        o3d.utility.Vector3dVector(verts),
        o3d.utility.Vector3iVector(np.array([[0, 1, 2], [0, 2, 3]])),
    )
    m.compute_triangle_normals()
    return m
