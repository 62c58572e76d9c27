"""Real photographs as surface textures of the twin (``Material(texture="photo:NAME")``).

The procedural textures (checker, tiles, wood, noise, stripes) are what the twin's surfaces
had; real rooms show brick, gravel, grass, printed pages, pictures and clutter. These are the
photographs scikit-image ships inside its package (``skimage/data``: nothing is downloaded):
grey textures (``brick``, ``gravel``, ``grass``, ``moon``, ``page``, ``text``, ``camera``,
``coins``) are tinted between the material's ``albedo2`` (dark) and ``albedo`` (light); colour
photographs (``coffee``, ``chelsea``, ``astronaut``, ``rocket``, ``motorcycle``, ``hubble``)
keep their colours. One image tile spans ``texture_scale_m`` metres of the surface, repeated.
"""

from __future__ import annotations

import functools
import importlib.util
from pathlib import Path

import numpy as np

from labkit.errors import ConfigError

__all__ = ["PHOTOS", "GREY_PHOTOS", "photo", "photo_albedo", "photo_dir"]

#: photo name -> file in scikit-image's bundled data folder
PHOTOS = {
    "brick": "brick.png",
    "gravel": "gravel.png",
    "grass": "grass.png",
    "moon": "moon.png",
    "page": "page.png",
    "text": "text.png",
    "camera": "camera.png",
    "coins": "coins.png",
    "coffee": "coffee.png",
    "chelsea": "chelsea.png",
    "astronaut": "astronaut.png",
    "rocket": "rocket.jpg",
    "motorcycle": "motorcycle_left.png",
    "hubble": "hubble_deep_field.jpg",
}
GREY_PHOTOS = ("brick", "gravel", "grass", "moon", "page", "text", "camera", "coins")
#: the longest side a texture is kept at (a tile of a few decimetres needs no more)
MAX_SIDE = 512


def photo_dir() -> Path:
    """scikit-image's bundled data folder."""
    spec = importlib.util.find_spec("skimage")
    if spec is None or not spec.submodule_search_locations:
        raise ConfigError(
            "photo textures read the photographs bundled with scikit-image: "
            "pip install scikit-image (environment.txt pins it)"
        )
    return Path(list(spec.submodule_search_locations)[0]) / "data"


@functools.cache
def photo(name: str) -> np.ndarray:
    """The photograph ``name`` as linear float32 ``(H, W)`` (grey) or ``(H, W, 3)`` (colour),
    at most :data:`MAX_SIDE` pixels on its longer side."""
    import cv2
    from PIL import Image, UnidentifiedImageError

    if name not in PHOTOS:
        raise ConfigError(f"photo {name!r}: choose one of {sorted(PHOTOS)}")
    path = photo_dir() / PHOTOS[name]
    try:  # Pillow, not OpenCV: libpng warns on the colour profile of some of these files
        with Image.open(path) as im:
            img = np.asarray(im.convert("L" if name in GREY_PHOTOS else "RGB"))
    except (OSError, UnidentifiedImageError) as exc:
        raise ConfigError(f"{path}: photo {name!r} could not be read ({exc}). Fix: reinstall "
                          "scikit-image") from exc
    scale = MAX_SIDE / max(img.shape[:2])
    if scale < 1:
        img = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    return np.ascontiguousarray((img.astype(np.float32) / 255.0) ** 2.2)  # sRGB-ish -> linear


def photo_albedo(name: str, a: np.ndarray, b: np.ndarray, scale_m: float,
                 light: np.ndarray, dark: np.ndarray) -> np.ndarray:
    """Albedo ``(N, 3)`` of photo ``name`` at in-plane coordinates ``(a, b)`` metres, one tile
    per ``scale_m`` (bilinear; grey photos tinted from ``dark`` to ``light``)."""
    img = photo(name)
    h, w = img.shape[:2]
    aspect = w / h
    u = (a / (scale_m * aspect)) % 1.0 * w - 0.5
    v = (b / scale_m) % 1.0 * h - 0.5
    u0, v0 = np.floor(u).astype(np.int64), np.floor(v).astype(np.int64)
    fu, fv = (u - u0).astype(np.float32), (v - v0).astype(np.float32)
    u0, v0 = u0 % w, v0 % h
    u1, v1 = (u0 + 1) % w, (v0 + 1) % h
    if img.ndim == 3:
        fu, fv = fu[:, None], fv[:, None]
    top = img[v0, u0] * (1 - fu) + img[v0, u1] * fu
    bottom = img[v1, u0] * (1 - fu) + img[v1, u1] * fu
    val = top * (1 - fv) + bottom * fv
    if img.ndim == 2:
        t = val[:, None]
        return (dark[None] * (1.0 - t) + light[None] * t).astype(np.float32)
    return np.clip(val, 0.0, 1.0).astype(np.float32)
