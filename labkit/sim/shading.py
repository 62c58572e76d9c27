"""Shading of the twin's colour camera: Lambert and specular terms, exposure, gamma."""

from __future__ import annotations

import functools

import numpy as np

from labkit.sim.scene import RayHits, Scene

# --------------------------------------------------------------------------------------------
# Shading
# --------------------------------------------------------------------------------------------


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise dot product of (N, 3) arrays (column arithmetic: no BLAS threads)."""
    return a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1] + a[:, 2] * b[:, 2]


def _normalize(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.sqrt(_dot(v, v)), np.float32(1e-9))[:, None]


def _surface_terms(scene: Scene, P, N, mid):
    """Per hit: albedo (textures looked up, one material at a time), specular weight and
    shininess of its material."""
    n_mat = max(scene.materials, default=0) + 1
    lut_alb = np.zeros((n_mat, 3), np.float32)
    lut_spec = np.zeros(n_mat, np.float32)
    lut_shin = np.ones(n_mat, np.float32)
    textured = []
    for m_id, mat in scene.materials.items():
        lut_alb[m_id] = mat.albedo
        lut_spec[m_id] = mat.specular
        lut_shin[m_id] = mat.shininess
        if mat.texture is not None:
            textured.append(m_id)
    albedo = lut_alb[mid]
    spec = lut_spec[mid]
    shin = lut_shin[mid]
    if textured:
        present = np.zeros(n_mat, bool)
        present[textured] = True
        tex_px = np.nonzero(present[mid])[0]
        mid_t = mid[tex_px]
        order = np.argsort(mid_t, kind="stable")
        tex_px, mid_t = tex_px[order], mid_t[order]
        bounds = np.flatnonzero(np.diff(mid_t)) + 1
        for chunk in np.split(tex_px, bounds):
            if chunk.size:
                mat = scene.materials[int(mid[chunk[0]])]
                albedo[chunk] = mat.albedo_at(P[chunk], N[chunk])
    return albedo, spec, shin


def _lit(scene: Scene, light, P, N, ndl, Lu):
    """Which hits ``light`` reaches: facing it (``ndl`` > 0) and, for a light that casts
    shadows, with nothing between (``Lu``: the unit direction to a directional light)."""
    m = P.shape[0]
    lit = ndl > 0
    if light.cast_shadows and np.any(lit):
        li = np.nonzero(lit)[0]
        dense = li.size > 0.8 * m  # cheaper to trace every point than to gather
        start = P + N * np.float32(1e-4) if dense else P[li] + N[li] * np.float32(1e-4)
        k = m if dense else li.size
        if light.kind == "point":
            target = np.broadcast_to(np.asarray(light.position, np.float32), (k, 3))
            blocked = scene.occluded(start, target, margin_m=1e-3)
        else:
            blocked = scene.occluded_dirs(start, np.broadcast_to(Lu * np.float32(1000.0),
                                                                 (k, 3)))
        if dense:
            lit &= ~blocked
        else:
            lit[li[blocked]] = False
    return lit


def shade(scene: Scene, hits: RayHits, view_origin: np.ndarray) -> np.ndarray:
    """Linear RGB radiance of ray hits: albedo x (ambient + shadowed Lambert) + highlights.

    Parameters
    ----------
    scene : Scene
    hits : RayHits
        From :meth:`Scene.cast`.
    view_origin : (3,) float, metres
        Camera centre (for the specular term).

    Returns
    -------
    (N, 3) float32, linear radiance (1 = white at unit irradiance); 0 where nothing is hit.
    """
    n = hits.t.shape[0]
    out = np.zeros((n, 3), dtype=np.float32)
    all_hit = bool(np.all(hits.hit))
    idx = None if all_hit else np.nonzero(hits.hit)[0]
    if idx is not None and idx.size == 0:
        return out
    P = hits.points if all_hit else hits.points[idx]
    N = hits.normals if all_hit else hits.normals[idx]
    mid = hits.material_id if all_hit else hits.material_id[idx]
    m = P.shape[0]
    albedo, spec, shin = _surface_terms(scene, P, N, mid)
    E = np.full((m, 3), scene.ambient, dtype=np.float32)
    S = None
    sp = np.nonzero(spec > 0)[0]
    V = None
    if sp.size:
        V = _normalize(np.asarray(view_origin, dtype=np.float32) - P[sp])
        S = np.zeros((sp.size, 3), dtype=np.float32)
    for light in scene.lights:
        col = np.asarray(light.color, dtype=np.float32) * np.float32(light.intensity)
        if light.kind == "point":
            L = np.asarray(light.position, dtype=np.float32) - P
            d2 = np.maximum(_dot(L, L), np.float32(1e-6))
            inv_d = 1.0 / np.sqrt(d2)
            ndl = _dot(N, L) * inv_d
            atten = inv_d * inv_d
        else:
            dvec = np.asarray(light.direction, dtype=np.float32)
            Lu = -dvec / np.linalg.norm(dvec)
            ndl = N[:, 0] * Lu[0] + N[:, 1] * Lu[1] + N[:, 2] * Lu[2]
            atten = None
        lit = _lit(scene, light, P, N, ndl, Lu if light.kind != "point" else None)
        w = np.where(lit, ndl, np.float32(0.0))
        if atten is not None:
            w *= atten
        E += w[:, None] * col
        if S is not None:
            if light.kind == "point":
                Ls = (np.asarray(light.position, dtype=np.float32) - P[sp]) * inv_d[sp, None]
            else:
                Ls = np.broadcast_to(Lu, (sp.size, 3))
            Hh = _normalize(Ls + V)
            ndh = np.clip(_dot(N[sp], Hh), 0.0, 1.0)
            ssp = spec[sp] * ndh ** shin[sp]
            if atten is not None:
                ssp = ssp * atten[sp]
            S += np.where(lit[sp], ssp, np.float32(0.0))[:, None] * col
    rad = albedo * E
    if S is not None:
        rad[sp] += S
    if all_hit:
        return rad.astype(np.float32, copy=False)
    out[idx] = rad
    return out


def _expose(
    radiance: np.ndarray, h: int, w: int, cfg,  # a labkit.sim.sensor.ColorCameraConfig
    rng: np.random.Generator,
    hit: np.ndarray | None = None, supersample: int = 1,
) -> np.ndarray:
    """Radiance (h*s*w*s, 3) -> uint8 image (h, w, 3) with the camera's photometry."""
    import cv2

    img = radiance.reshape(h * supersample, w * supersample, 3)
    if hit is not None:
        bg = np.asarray(cfg.background, dtype=np.float32)
        img = np.where(hit.reshape(h * supersample, w * supersample, 1), img, bg)
    if supersample > 1:
        img = cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)
    img = img * (np.float32(cfg.exposure) * np.asarray(cfg.white_balance, dtype=np.float32))
    if cfg.vignetting:
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        hx, hy = (w - 1) / 2, (h - 1) / 2
        r2 = ((xx - hx) ** 2 + (yy - hy) ** 2) / (hx**2 + hy**2)
        img = img * (1.0 - np.float32(cfg.vignetting) * r2)[..., None]
    # gamma through a 16k-entry table (exact to < 0.2 grey levels even in deep shadow)
    lut = _gamma_lut(float(cfg.gamma))
    idx = (np.clip(img, 0.0, 1.0) * np.float32(len(lut) - 1) + np.float32(0.5)).astype(np.uint16)
    img = lut[idx]
    if cfg.noise_std > 0:
        img += rng.standard_normal(img.shape, dtype=np.float32) * np.float32(cfg.noise_std * 255)
    return np.clip(img + np.float32(0.5), 0.0, 255.0).astype(np.uint8)


@functools.lru_cache(maxsize=8)
def _gamma_lut(gamma: float, size: int = 16384) -> np.ndarray:
    """``255 * x ** (1 / gamma)`` on ``size`` evenly spaced x in [0, 1], float32."""
    x = np.linspace(0.0, 1.0, size, dtype=np.float64)
    lut = (255.0 * x ** (1.0 / gamma)).astype(np.float32)
    lut.setflags(write=False)
    return lut
