"""Meshes (PLY, OBJ, STL in millimetres) and point clouds."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from labkit.atomic import atomic_path
from labkit.errors import (
    ConfigError,
    DataFormatError,
)
from labkit.io._common import PathLike, _need_file

# --------------------------------------------------------------------------------------------
# Meshes and point clouds
# --------------------------------------------------------------------------------------------

_MESH_EXT = {".ply", ".obj", ".stl", ".off", ".gltf", ".glb"}


_PLY_TYPES = {
    "char": 1, "int8": 1, "uchar": 1, "uint8": 1, "short": 2, "int16": 2, "ushort": 2,
    "uint16": 2, "int": 4, "int32": 4, "uint": 4, "uint32": 4, "float": 4, "float32": 4,
    "double": 8, "float64": 8,
}  # fmt: skip


@dataclasses.dataclass
class _Counts:
    """What a mesh file's header (or its lines) says it holds."""

    vertices: int
    faces: int
    exact_vertices: bool = True  # OBJ with vt/vn: Open3D may split vertices


def _ply_header(p: Path, data: bytes) -> tuple[str, list[tuple[str, int, list[list[str]]]], int]:
    """Format, elements ``(name, count, properties)`` and header length of a PLY file."""
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise DataFormatError(f"{p}: not a PLY file (no 'ply' ... 'end_header' header)")
    nl = data.find(b"\n", end)
    header_len = len(data) if nl < 0 else nl + 1
    try:
        text = data[:end].decode("ascii")
    except UnicodeDecodeError as exc:
        raise DataFormatError(f"{p}: PLY header is not ASCII text ({exc})") from exc
    fmt, elements = "", []
    for lineno, line in enumerate(text.splitlines(), 1):
        words = line.split()
        try:
            if words[:1] == ["format"]:
                fmt = words[1]
            elif words[:1] == ["element"]:
                count = int(words[2])
                if count < 0:
                    raise ValueError(f"negative count {count}")
                elements.append((words[1], count, []))
            elif words[:1] == ["property"]:
                elements[-1][2].append(words[1:])
        except (IndexError, ValueError) as exc:
            raise DataFormatError(f"{p}:{lineno}: bad PLY header line {line!r} ({exc})") from exc
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise DataFormatError(f"{p}: PLY format {fmt!r} is not ascii or binary")
    return fmt, elements, header_len


def _ply_min_size(p: Path, props: list[list[str]], list_len: int) -> int:
    """Smallest byte size of one binary PLY element (lists of ``list_len`` items)."""
    size = 0
    for prop in props:
        try:
            if prop[0] == "list":
                size += _PLY_TYPES[prop[1]] + list_len * _PLY_TYPES[prop[2]]
            else:
                size += _PLY_TYPES[prop[0]]
        except (IndexError, KeyError) as exc:
            raise DataFormatError(f"{p}: bad PLY property {' '.join(prop)!r}") from exc
    return size


def _ply_counts(p: Path) -> _Counts:
    """Check a PLY file's size (binary) or line count (ASCII) against its header."""
    data = p.read_bytes()
    fmt, elements, header_len = _ply_header(p, data)
    counts = {name: n for name, n, _ in elements}
    nv, nf = counts.get("vertex", 0), counts.get("face", 0)
    body = len(data) - header_len
    if fmt == "ascii":
        rows = sum(1 for ln in data[header_len:].splitlines() if ln.strip())
        need = sum(n for _, n, _ in elements)
        if rows < need:
            raise DataFormatError(
                f"{p}: truncated: header says {nv} vertices and {nf} faces ({need} rows), the "
                f"file holds {rows}. Fix: write the file again, or restore it from a copy"
            )
        return _Counts(nv, nf)
    sizes = [_ply_min_size(p, props, 3 if name == "face" else 0) for name, _, props in elements]
    total = sum(n * size for (_, n, _), size in zip(elements, sizes, strict=True))
    need = 0
    for (name, n, _), size in zip(elements, sizes, strict=True):
        if body < need + n * size:
            room = max(0, body - need) // size
            what = "vertices" if name == "vertex" else f"{name} elements"
            raise DataFormatError(
                f"{p}: truncated: header says {n} {what}, file holds room for {room} "
                f"({body} data bytes; {nv} vertices and {nf} faces need at least "
                f"{total}). Fix: write the file again, or restore it from a copy"
            )
        need += n * size
    _ply_check_lists(p, data, header_len, fmt, elements, nv)
    return _Counts(nv, nf)


_PLY_NP = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
    "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}  # fmt: skip


def _ply_check_lists(
    p: Path, data: bytes, offset: int, fmt: str, elements: list, nv: int
) -> None:
    """Walk the list properties of a binary PLY: sizes and face indices (0 .. nv-1) checked.

    Open3D's reader does not check face indices, and an index past the vertices crashes it.
    """
    end = "<" if fmt == "binary_little_endian" else ">"
    for name, n, props in elements:
        lists = [pr for pr in props if pr[0] == "list"]
        if not lists:
            offset += n * _ply_min_size(p, props, 0)
            continue
        dts = [(np.dtype(end + _PLY_NP[pr[1]]), np.dtype(end + _PLY_NP[pr[2]])) if pr[0] == "list"
               else np.dtype(end + _PLY_NP[pr[0]]) for pr in props]  # fmt: skip
        idx = None
        if len(props) == 1:  # the usual face element: only the triangles' vertex indices
            cnt_t, idx_t = dts[0]
            row = cnt_t.itemsize + 3 * idx_t.itemsize
            if n * row <= len(data) - offset:
                block = np.frombuffer(data, np.uint8, n * row, offset).reshape(n, row)
                if np.all(block[:, : cnt_t.itemsize].copy().view(cnt_t).ravel() == 3):
                    idx = block[:, cnt_t.itemsize :].copy().view(idx_t)
                    offset += n * row
        if idx is None:
            idx, offset = _ply_walk(p, data, offset, n, dts, name)
        if name == "face" and idx.size and (idx.min() < 0 or idx.max() >= nv):
            raise DataFormatError(
                f"{p}: a face refers to vertex {int(idx.max())} (or {int(idx.min())}), but the "
                f"header says {nv} vertices: the file is damaged. Fix: write it again, or "
                "restore it from a copy"
            )


def _ply_walk(p: Path, data: bytes, offset: int, n: int, dts: list, name: str):
    """Row by row through ``n`` binary PLY rows with list properties; (indices, new offset)."""
    idx: list[np.ndarray] = []
    try:
        for _ in range(n):
            for dt in dts:
                if isinstance(dt, tuple):
                    k = int(np.frombuffer(data, dt[0], 1, offset)[0])
                    offset += dt[0].itemsize
                    if k < (3 if name == "face" else 0):
                        raise ValueError(f"a list of {k} items")
                    idx.append(np.frombuffer(data, dt[1], k, offset).astype(np.int64))
                    offset += k * dt[1].itemsize
                else:
                    offset += dt.itemsize
        if offset > len(data):
            raise ValueError("past the end of the file")
    except ValueError as exc:
        raise DataFormatError(
            f"{p}: truncated or damaged: a {name} row cannot be read ({exc}). Fix: write it "
            "again, or restore it from a copy"
        ) from exc
    return (np.concatenate(idx) if idx else np.zeros(0, np.int64)), offset


def _stl_counts(p: Path) -> _Counts:
    """Triangles of a binary STL (80-byte header + uint32 count, 50 bytes a triangle), or of
    an ASCII STL (``endfacet`` lines)."""
    data = p.read_bytes()
    n = int.from_bytes(data[80:84], "little") if len(data) >= 84 else -1
    if n >= 0 and len(data) == 84 + 50 * n:
        return _Counts(3 * n, n, exact_vertices=False)
    if data.lstrip()[:5].lower() == b"solid":
        facets = data.lower().count(b"endfacet")
        return _Counts(3 * facets, facets, exact_vertices=False)
    if n < 0:
        raise DataFormatError(f"{p}: {len(data)} bytes, too short for an STL file")
    raise DataFormatError(
        f"{p}: truncated or damaged binary STL: header says {n} triangles "
        f"({84 + 50 * n} bytes), the file has {len(data)} bytes. Fix: export it again"
    )


def _obj_counts(p: Path) -> _Counts:
    """``v`` and ``f`` lines of an OBJ file."""
    nv = nf = 0
    split = False
    for raw in p.read_bytes().splitlines():
        word = raw.split(None, 1)[:1]
        if word == [b"v"]:
            nv += 1
        elif word == [b"f"]:
            nf += 1
        elif word in ([b"vt"], [b"vn"]):
            split = True
    return _Counts(nv, nf, exact_vertices=not split)


def _expected_counts(p: Path) -> _Counts | None:
    ext = p.suffix.lower()
    reader = {".ply": _ply_counts, ".stl": _stl_counts, ".obj": _obj_counts}.get(ext)
    return reader(p) if reader else None


def _check_read(p: Path, what: str, n_read: int, points, want: _Counts | None,
                n_faces: int | None = None, triangles=None) -> None:
    """Compare what Open3D read with the header's counts; refuse non-finite coordinates."""
    if n_read == 0:
        raise DataFormatError(f"{p}: Open3D read no {what} from it")
    if want is not None:
        if (n_read != want.vertices) if want.exact_vertices else (n_read < 3 and want.faces):
            raise DataFormatError(
                f"{p}: the file says {want.vertices} vertices, Open3D read {n_read} (damaged "
                "or truncated). Fix: write the file again, or restore it from a copy"
            )
        if n_faces is not None and n_faces < want.faces:
            raise DataFormatError(
                f"{p}: the file says {want.faces} faces, Open3D read {n_faces} triangles "
                "(damaged or truncated). Fix: write the file again, or restore it from a copy"
            )
    pts = np.asarray(points)
    if not np.all(np.isfinite(pts)):
        bad = int(np.count_nonzero(~np.all(np.isfinite(pts), axis=1)))
        raise DataFormatError(
            f"{p}: {bad} of {len(pts)} {what} have NaN or inf coordinates. Fix: remove them "
            "(e.g. pcd.remove_non_finite_points()) and write the file again"
        )
    if triangles is not None and len(triangles):
        tri = np.asarray(triangles)
        if tri.min() < 0 or tri.max() >= n_read:
            raise DataFormatError(
                f"{p}: a face refers to vertex {int(tri.max())} of {n_read} (or below 0)"
            )


def read_mesh(path: PathLike, *, stl_units: str = "mm"):
    """Read a triangle mesh (PLY, OBJ, STL, ...) with Open3D, checked against its header.

    ``stl_units`` says what an STL file holds: ``"mm"`` (labkit's own STL files and the
    study's) returns the coordinates as stored, in millimetres; ``"m->m"`` is not offered
    because STL has no units field. Use ``mesh.scale(1e-3, center=(0, 0, 0))`` for metres.

    Raises
    ------
    DataFormatError
        The file is truncated (a PLY's size or lines, a binary STL's size, fewer vertices or
        faces than its header or lines say), damaged, or has NaN/inf vertex coordinates.
    """
    import open3d as o3d

    p = _need_file(path)
    if p.suffix.lower() not in _MESH_EXT:
        raise ConfigError(f"{p}: unknown mesh extension; use one of {sorted(_MESH_EXT)}")
    want = _expected_counts(p)
    mesh = o3d.io.read_triangle_mesh(str(p))
    _check_read(p, "vertices", len(mesh.vertices), mesh.vertices, want,
                len(mesh.triangles), mesh.triangles)
    return mesh


def write_mesh(path: PathLike, mesh, *, stl_scale: float = 1000.0) -> Path:
    """Write a mesh in metres; an STL is scaled by ``stl_scale`` (x1000: millimetres).

    Vertex and triangle normals are computed for STL, which stores facet normals.
    """
    import copy

    import open3d as o3d

    p = Path(path)
    ext = p.suffix.lower()
    if ext not in _MESH_EXT:
        raise ConfigError(f"{p}: unknown mesh extension; use one of {sorted(_MESH_EXT)}")
    p.parent.mkdir(parents=True, exist_ok=True)
    out = mesh
    if ext == ".stl":
        out = copy.deepcopy(mesh)
        out.scale(stl_scale, center=(0.0, 0.0, 0.0))
        out.compute_triangle_normals()
        out.compute_vertex_normals()
    with atomic_path(p) as tmp:
        if not o3d.io.write_triangle_mesh(str(tmp), out):
            raise DataFormatError(f"{p}: Open3D could not write the mesh")
    return p


def read_point_cloud(path: PathLike):
    """Read a point cloud (PLY, PCD, XYZ, ...) with Open3D, checked against its header.

    Raises
    ------
    DataFormatError
        The file is truncated (a PLY's size or lines against its header), Open3D read no
        points, or some points have NaN/inf coordinates.
    """
    import open3d as o3d

    p = _need_file(path)
    want = _expected_counts(p) if p.suffix.lower() in (".ply", ".obj") else None
    pcd = o3d.io.read_point_cloud(str(p))
    _check_read(p, "points", len(pcd.points), pcd.points, want)
    return pcd


def write_point_cloud(path: PathLike, pcd) -> Path:
    import open3d as o3d

    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(p) as tmp:
        if not o3d.io.write_point_cloud(str(tmp), pcd):
            raise DataFormatError(f"{p}: Open3D could not write the point cloud")
    return p
