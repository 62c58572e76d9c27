"""An on-disk cache of simulated RGB-D frames (``LABKIT_RENDER_CACHE``).

The same seed and set-up give the same frames, so studies that render a frame again (a drift
study's "odometry only" and "registered" variants, a 1-stop scan that is the first 12 frames
of a 2-stop scan, every rerun of ``make reproduce``) can read it back instead: one 640x480
frame costs ~0.18 s to render and a few milliseconds to load.

:class:`RenderCache` wraps a renderer (default :func:`labkit.sim.sensor.render_frame`) and
is called like it, ``cache(scene, T_world_cam, rng, **kwargs)``. An entry's key is a SHA-256
of everything that decides the pixels:

- the cache format version, the renderer's module and qualified name, and the source text of
  the renderer's module, :mod:`labkit.sim.sensor`, :mod:`labkit.sim.scene` and
  :mod:`labkit.camera` (camera rays), read once per process; a change to the renderer's code
  invalidates every entry;
- the versions of numpy, scipy, open3d and OpenCV (random streams, ray casting, resizing);
- :func:`scene_fingerprint` (geometry, ids, materials, lights, ambient), computed from the
  scene's content on every call, as a scene can change between frames;
- ``T_world_cam`` (float64 bytes), the generator's ``bit_generator.state`` before the render
  (or the int seed), and every other argument of the renderer after its defaults are filled
  in (so ``depth_config=None`` and no ``depth_config`` share an entry), encoded exactly
  (dataclass fields, array bytes; not ``repr``, which rounds arrays).

An entry (``<key>.npz``, uncompressed ``np.savez``: compression costs more than rendering)
holds every field of the :class:`~labkit.sim.sensor.RenderResult` and the generator's state
after the render; a hit rebuilds the result exactly (dtypes, ``None`` fields,
:class:`~labkit.camera.Intrinsics`) and moves the caller's generator to that state, so the
next frame's noise is what it would have been. Integer images are stored in the narrowest
dtype that holds them and cast back (lossless).

Entries are written to a temporary file in the same folder and renamed (``os.replace``),
so several processes can share one folder; an unreadable or corrupt entry is deleted and
rendered again (a logged warning, never an error). When the folder grows past ``max_bytes``
the least recently used entries (by mtime; a hit touches its file) are deleted.

What the cache does not see: changes to code outside the hashed modules that the renderer
calls (e.g. a callable texture's helper functions: the texture's own code, defaults and
closure are hashed, not the globals it reads), and a scene whose meshes were edited in place
without resetting its ray caster (the uncached render would still use the old geometry).
Turn the cache off (``LABKIT_RENDER_CACHE=off``) when working on such code, or delete the
folder.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import inspect
import json
import logging
import os
import sys
import tempfile
import time
import types
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from labkit.camera import Intrinsics
from labkit.errors import ConfigError
from labkit.sim.sensor import RenderResult, render_frame

__all__ = [
    "CACHE_FORMAT",
    "DEFAULT_MAX_BYTES",
    "RenderCache",
    "scene_fingerprint",
    "shared_cache",
]

log = logging.getLogger(__name__)

CACHE_FORMAT = 1
"""Version of the key and entry layout; bump it when either changes."""

DEFAULT_MAX_BYTES = 12 * 10**9
"""Default size limit of a cache folder (12 GB: a full ``make reproduce`` renders about 800
frames of about 8 MB; env ``LABKIT_RENDER_CACHE_MAX_GB``)."""

_HASHED_MODULES = ("labkit.sim.sensor", "labkit.sim.scene", "labkit.camera")
_RESULT_FIELDS = tuple(f.name for f in dataclasses.fields(RenderResult))
_TMP_PREFIX = ".tmp-"
_STALE_TMP_S = 3600.0  # a temporary file older than this was left by a killed writer


# --------------------------------------------------------------------------------------------
# Canonical hashing
# --------------------------------------------------------------------------------------------


class _Uncacheable(Exception):
    """A render whose inputs cannot be hashed exactly: it is rendered, not cached."""


def _feed(h: Any, obj: Any, depth: int = 0) -> None:
    """Feed an exact, process-independent encoding of ``obj`` into the hash ``h``."""
    if depth > 32:
        raise _Uncacheable("an argument nests deeper than 32 levels")
    d = depth + 1
    if obj is None or isinstance(obj, (bool, int, str, bytes)):
        h.update(f"{type(obj).__name__}:{obj!r};".encode())
    elif isinstance(obj, float):
        h.update(f"float:{obj!r};".encode())
    elif isinstance(obj, np.ndarray):
        a = np.ascontiguousarray(obj)
        h.update(f"ndarray:{a.dtype.str}:{a.shape};".encode())
        h.update(a.tobytes() if a.dtype != object else repr(a.tolist()).encode())
    elif isinstance(obj, np.generic):
        h.update(f"{type(obj).__name__}:{obj.item()!r};".encode())
    elif dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        h.update(f"dataclass:{_qualname(type(obj))}{{".encode())
        for f in dataclasses.fields(obj):
            h.update(f"{f.name}=".encode())
            _feed(h, getattr(obj, f.name), d)
        h.update(b"}")
    elif isinstance(obj, dict):
        h.update(f"dict:{len(obj)}{{".encode())
        for k in sorted(obj, key=repr):
            _feed(h, k, d)
            _feed(h, obj[k], d)
        h.update(b"}")
    elif isinstance(obj, (list, tuple)):
        h.update(f"{type(obj).__name__}:{len(obj)}[".encode())
        for v in obj:
            _feed(h, v, d)
        h.update(b"]")
    elif callable(obj) or isinstance(obj, types.CodeType):
        _feed_callable(h, obj, d)
    else:
        h.update(f"object:{_qualname(type(obj))}".encode())
        _feed(h, getattr(obj, "__dict__", repr(obj)), d)


def _feed_callable(h: Any, obj: Any, depth: int) -> None:
    """Functions by name, byte code, constants, defaults and closure; partials and bound
    methods by their parts; other callables by type and attributes."""
    if isinstance(obj, types.CodeType):
        h.update(f"code:{obj.co_name}:{obj.co_names!r}:".encode())
        h.update(obj.co_code)
        for c in obj.co_consts:  # nested code objects: their repr holds a memory address
            _feed(h, c, depth)
    elif isinstance(obj, types.FunctionType):
        h.update(f"function:{_qualname(obj)};".encode())
        _feed(h, obj.__code__, depth)
        _feed(h, obj.__defaults__, depth)
        _feed(h, obj.__kwdefaults__, depth)
        cells = [c.cell_contents for c in (obj.__closure__ or ()) if _cell_filled(c)]
        _feed(h, cells, depth)
    elif isinstance(obj, functools.partial):
        h.update(b"partial:")
        _feed(h, [obj.func, obj.args, obj.keywords], depth)
    elif isinstance(obj, types.MethodType):
        h.update(b"method:")
        _feed(h, [obj.__func__, obj.__self__], depth)
    elif isinstance(obj, (types.BuiltinFunctionType, type)):
        h.update(f"named:{_qualname(obj)};".encode())
    else:
        h.update(f"callable:{_qualname(type(obj))}".encode())
        _feed(h, getattr(obj, "__dict__", None), depth)


def _cell_filled(cell: Any) -> bool:
    try:
        cell.cell_contents  # noqa: B018 - raises ValueError for an empty cell
    except ValueError:
        return False
    return True


def _qualname(obj: Any) -> str:
    return f"{getattr(obj, '__module__', '?')}.{getattr(obj, '__qualname__', repr(obj))}"


def _feed_mesh(h: Any, mesh: Any) -> None:
    v = np.asarray(mesh.vertices, dtype=np.float64)
    f = np.asarray(mesh.triangles, dtype=np.int64)
    _feed(h, v)
    _feed(h, f)
    has_colors = getattr(mesh, "has_vertex_colors", None)
    if has_colors is not None and has_colors():
        _feed(h, np.asarray(mesh.vertex_colors, dtype=np.float64))


def scene_fingerprint(scene: Any) -> str:
    """SHA-256 of everything in a :class:`~labkit.sim.scene.Scene` that decides its pixels.

    Per object its name, object id, material id, region and the mesh's vertices, triangles
    and vertex colours (if any); every material's fields (a callable texture by module,
    qualified name, byte code, constants, defaults and closure); the lights; the ambient
    term. ``planes``, ``meta`` and ``name`` are left out: they do not change a pixel. Mesh
    normals are left out too: the ray caster computes face normals from the triangles.
    Computed from the content on each call (a few ms for ~100k vertices).
    """
    h = hashlib.sha256(f"scene:{CACHE_FORMAT};".encode())
    for o in scene.objects:
        _feed(h, [o.name, o.object_id, o.material_id, o.region])
        _feed_mesh(h, o.mesh)
    _feed(h, dict(scene.materials))
    _feed(h, list(scene.lights))
    _feed(h, float(scene.ambient))
    return h.hexdigest()


@functools.cache
def _source_hash(module_names: tuple[str, ...]) -> str:
    """SHA-256 of the source files of these modules (read once per process: the code that
    runs is the code that was imported)."""
    h = hashlib.sha256()
    for name in module_names:
        mod = sys.modules.get(name)
        if mod is None:
            __import__(name)
            mod = sys.modules[name]
        try:
            path = inspect.getsourcefile(mod) or ""
            h.update(f"{name}:".encode() + Path(path).read_bytes())
        except (OSError, TypeError):  # no source (frozen, interactive): key on the name only
            h.update(f"{name}:<no source>".encode())
    return h.hexdigest()


@functools.cache
def _library_versions() -> str:
    import cv2
    import open3d
    import scipy

    return f"numpy {np.__version__}, scipy {scipy.__version__}, open3d {open3d.__version__}, " \
           f"cv2 {cv2.__version__}"


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"{type(obj).__name__} is not JSON serialisable")


def _rng_state_json(rng: np.random.Generator) -> str:
    return json.dumps(rng.bit_generator.state, sort_keys=True, default=_json_default)


# --------------------------------------------------------------------------------------------
# Entries
# --------------------------------------------------------------------------------------------


def _narrowest_int(a: np.ndarray) -> np.ndarray:
    """``a`` in the narrowest integer dtype of its kind that holds its values (lossless)."""
    if a.dtype.kind not in "iu" or a.size == 0 or a.dtype.itemsize == 1:
        return a
    lo, hi = int(a.min()), int(a.max())
    kinds = (np.uint8, np.uint16, np.uint32) if a.dtype.kind == "u" else (np.int8, np.int16,
                                                                           np.int32)
    for t in kinds:
        info = np.iinfo(t)
        if np.dtype(t).itemsize < a.dtype.itemsize and info.min <= lo and hi <= info.max:
            return a.astype(t)
    return a


def _entry_arrays(result: RenderResult, rng_after: str | None) -> dict[str, np.ndarray]:
    """The arrays of one entry: every result field plus a JSON header describing them."""
    fields: dict[str, Any] = {}
    arrays: dict[str, np.ndarray] = {}
    for name in _RESULT_FIELDS:
        value = getattr(result, name)
        if value is None:
            fields[name] = {"kind": "none"}
        elif isinstance(value, Intrinsics):
            fields[name] = {"kind": "intrinsics", "value": dataclasses.asdict(value)}
        elif isinstance(value, np.ndarray):
            fields[name] = {"kind": "array", "dtype": value.dtype.str}
            arrays[name] = _narrowest_int(value)
        else:
            raise TypeError(f"RenderResult.{name} is a {type(value).__name__}")
    header = {"format": CACHE_FORMAT, "fields": fields, "rng_after": rng_after}
    arrays["__header__"] = np.array(json.dumps(header, default=_json_default))
    return arrays


def _result_from_entry(data: Any) -> tuple[RenderResult, str | None]:
    """Rebuild the :class:`RenderResult` and the post-render generator state of an entry."""
    header = json.loads(str(data["__header__"][()]))
    if header.get("format") != CACHE_FORMAT:
        raise ValueError(f"entry format {header.get('format')!r}, expected {CACHE_FORMAT}")
    values: dict[str, Any] = {}
    for name in _RESULT_FIELDS:
        spec = header["fields"][name]
        if spec["kind"] == "none":
            values[name] = None
        elif spec["kind"] == "intrinsics":
            d = dict(spec["value"])
            d["dist"] = tuple(float(x) for x in d["dist"])
            values[name] = Intrinsics(**d)
        else:
            a = data[name]
            want = np.dtype(spec["dtype"])
            values[name] = a if a.dtype == want else a.astype(want)
    return RenderResult(**values), header["rng_after"]


# --------------------------------------------------------------------------------------------
# The cache
# --------------------------------------------------------------------------------------------


def _max_bytes_from_env() -> int:
    raw = os.environ.get("LABKIT_RENDER_CACHE_MAX_GB", "").strip()
    if not raw:
        return DEFAULT_MAX_BYTES
    try:
        gb = float(raw)
    except ValueError:
        gb = float("nan")
    if not gb >= 0:
        raise ConfigError(
            f"LABKIT_RENDER_CACHE_MAX_GB={raw!r}: expected a size in GB >= 0 (default 12)"
        )
    return int(gb * 1e9)


class RenderCache:
    """A renderer that keeps its frames on disk (see the module docstring).

    Parameters
    ----------
    folder : str or Path
        Where the entries live (created on the first store); several processes may share it.
    renderer : callable, default :func:`labkit.sim.sensor.render_frame`
        ``renderer(scene, T_world_cam, rng, **kwargs) -> RenderResult``; its noise comes from
        ``rng`` (a numpy Generator or an int seed).
    max_bytes : int, optional
        Size limit of the folder; past it the least recently used entries are deleted.
        Default: env ``LABKIT_RENDER_CACHE_MAX_GB`` (GB = 1e9 bytes), else 12 GB.

    Attributes
    ----------
    hits, misses : int
        Frames read back and frames rendered (and stored) by this instance.
    """

    def __init__(
        self,
        folder: str | os.PathLike,
        renderer: Callable[..., Any] = render_frame,
        max_bytes: int | None = None,
    ) -> None:
        if not callable(renderer):
            raise ConfigError(f"RenderCache renderer={renderer!r}: expected a callable")
        self.folder = Path(folder).expanduser()
        self.renderer = renderer
        self.max_bytes = _max_bytes_from_env() if max_bytes is None else int(max_bytes)
        if self.max_bytes < 0:
            raise ConfigError(f"RenderCache max_bytes={max_bytes}: must be >= 0")
        self.hits = 0
        self.misses = 0

    def __repr__(self) -> str:
        return (
            f"RenderCache({str(self.folder)!r}, renderer={_qualname(self.renderer)}, "
            f"max_bytes={self.max_bytes}, hits={self.hits}, misses={self.misses})"
        )

    # ---- keys ----------------------------------------------------------------------------

    def _code_hash(self) -> str:
        mods = set(_HASHED_MODULES)
        own = getattr(self.renderer, "__module__", None)
        if own in sys.modules:
            mods.add(own)
        return _source_hash(tuple(sorted(mods)))

    def key(self, scene: Any, T_world_cam: Any, rng: Any, *args: Any, **kwargs: Any) -> str | None:
        """The entry key of a render, or None when it cannot be cached (``rng`` is neither a
        Generator nor an int, the arguments do not fit the renderer's signature, the scene
        is no :class:`~labkit.sim.scene.Scene`, an argument cannot be hashed exactly)."""
        if isinstance(rng, np.random.Generator):
            rng_key = "state:" + _rng_state_json(rng)
        elif isinstance(rng, (int, np.integer)) and not isinstance(rng, bool):
            rng_key = f"seed:{int(rng)}"
        else:
            return None
        try:
            bound = inspect.signature(self.renderer).bind(scene, T_world_cam, rng, *args,
                                                           **kwargs)
        except (TypeError, ValueError):
            return None
        bound.apply_defaults()
        params = list(bound.arguments)
        rest = {k: bound.arguments[k] for k in sorted(params[3:])}
        h = hashlib.sha256(f"labkit render cache {CACHE_FORMAT};".encode())
        h.update(f"renderer:{_qualname(self.renderer)};code:{self._code_hash()};".encode())
        h.update(f"libs:{_library_versions()};".encode())
        try:
            h.update(f"scene:{scene_fingerprint(scene)};".encode())
            _feed(h, np.asarray(T_world_cam, dtype=np.float64))
            h.update(f"rng:{rng_key};".encode())
            _feed(h, rest)
        except (_Uncacheable, AttributeError, TypeError, ValueError):
            return None  # not a Scene, a pose that is no array...: the renderer decides
        return h.hexdigest()

    def path(self, key: str) -> Path:
        """File of the entry ``key``."""
        return self.folder / f"{key}.npz"

    # ---- rendering -----------------------------------------------------------------------

    def __call__(self, scene: Any, T_world_cam: Any, rng: Any, *args: Any, **kwargs: Any) -> Any:
        """Render (or read back) one frame; the renderer's signature and result."""
        key = self.key(scene, T_world_cam, rng, *args, **kwargs)
        if key is None:
            return self.renderer(scene, T_world_cam, rng, *args, **kwargs)
        path = self.path(key)
        found = self._load(path, rng)
        if found is not None:
            self.hits += 1
            return found
        result = self.renderer(scene, T_world_cam, rng, *args, **kwargs)
        self.misses += 1
        if isinstance(result, RenderResult):
            rng_after = _rng_state_json(rng) if isinstance(rng, np.random.Generator) else None
            self._store(path, result, rng_after)
        return result

    def _load(self, path: Path, rng: Any) -> RenderResult | None:
        """The entry at ``path`` (generator moved to its post-render state), or None."""
        try:
            with np.load(path, allow_pickle=False) as data:
                result, rng_after = _result_from_entry(data)
            if isinstance(rng, np.random.Generator):
                if rng_after is None:
                    raise ValueError("entry has no generator state")
                state = json.loads(rng_after)
                if state.get("bit_generator") != rng.bit_generator.state.get("bit_generator"):
                    raise ValueError(f"entry's generator is a {state.get('bit_generator')}")
                rng.bit_generator.state = state
        except FileNotFoundError:
            return None
        except Exception as exc:  # a corrupt entry is a miss, never an error
            log.warning("render cache: deleting unreadable entry %s (%s: %s)", path,
                        type(exc).__name__, exc)
            _unlink(path)
            return None
        try:
            os.utime(path)  # least recently used = oldest mtime
        except OSError:
            pass
        return result

    def _store(self, path: Path, result: RenderResult, rng_after: str | None) -> None:
        """Write an entry atomically (temporary file + rename), then keep the folder small."""
        tmp = None
        try:
            arrays = _entry_arrays(result, rng_after)
            self.folder.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(prefix=_TMP_PREFIX, suffix=".npz", dir=self.folder)
            with os.fdopen(fd, "wb") as f:
                np.savez(f, **arrays)
            os.replace(tmp, path)
            tmp = None
        except Exception as exc:  # a full disk or a read-only folder must not stop a render
            log.warning("render cache: could not store %s (%s: %s)", path,
                        type(exc).__name__, exc)
            return
        finally:
            if tmp is not None:
                _unlink(Path(tmp))
        self.evict()

    # ---- size ----------------------------------------------------------------------------

    def entries(self) -> list[tuple[float, int, Path]]:
        """``(mtime, bytes, path)`` of every entry, oldest first (files may vanish meanwhile:
        other processes share the folder). Stale temporary files are deleted on the way."""
        out = []
        now = time.time()
        try:
            it = list(os.scandir(self.folder))
        except OSError:
            return []
        for e in it:
            try:
                st = e.stat()
            except OSError:
                continue
            if e.name.startswith(_TMP_PREFIX):
                if now - st.st_mtime > _STALE_TMP_S:
                    _unlink(Path(e.path))
            elif e.name.endswith(".npz"):
                out.append((st.st_mtime, st.st_size, Path(e.path)))
        out.sort()
        return out

    def size_bytes(self) -> int:
        """Bytes the entries take now."""
        return sum(b for _, b, _ in self.entries())

    def evict(self) -> int:
        """Delete the least recently used entries until the folder holds at most
        ``max_bytes``; returns how many were deleted."""
        entries = self.entries()
        total = sum(b for _, b, _ in entries)
        n = 0
        for _, nbytes, path in entries:
            if total <= self.max_bytes:
                break
            _unlink(path)
            total -= nbytes
            n += 1
        return n

    def clear(self) -> None:
        """Delete every entry."""
        for _, _, path in self.entries():
            _unlink(path)


def _unlink(path: Path) -> None:
    try:
        path.unlink()
    except OSError:  # gone already (another process evicted it) or not ours to delete
        pass


_SHARED: dict[tuple[str, int | None], RenderCache] = {}


def shared_cache(folder: str | os.PathLike, max_bytes: int | None = None) -> RenderCache:
    """One :class:`RenderCache` of :func:`render_frame` per folder in this process, so its
    ``hits``/``misses`` count every camera that uses it."""
    k = (str(Path(folder).expanduser().resolve()), max_bytes)
    cache = _SHARED.get(k)
    if cache is None:
        cache = _SHARED[k] = RenderCache(k[0], render_frame, max_bytes)
    return cache
