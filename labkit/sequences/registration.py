"""Whether colour is registered to depth, measured."""

from __future__ import annotations

import dataclasses

import numpy as np

from labkit.sequences._base import Sequence

# --------------------------------------------------------------------------------------------
# colour registration, measured
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class RegistrationCheck:
    """Result of :func:`check_color_registration`.

    Attributes
    ----------
    registered : bool or None
        True: the depth edges line up with colour edges within 2 px; False: they line up
        clearly better at another shift; None: no clear answer (too little structure, or a
        broad peak).
    shift_px : (int, int)
        ``(dx, dy)``, pixels, of the best alignment: colour content at ``(u + dx, v + dy)``
        matches depth edges at ``(u, v)``.
    best_score, zero_score, median_score : float
        Normalised cross-correlation at the best shift, at no shift, and the median over all
        shifts tried.
    frames_used : list of int
    reason : str
    """

    registered: bool | None
    shift_px: tuple[int, int]
    best_score: float
    zero_score: float
    median_score: float
    frames_used: list[int]
    reason: str


def _depth_edges(depth: np.ndarray) -> np.ndarray:
    """(H, W) float32 relative depth-gradient magnitude, 0 away from measured depth.

    Holes are filled from their farther neighbours first, so an edge sits on the near
    object's outline rather than inside its occlusion shadow.
    """
    import cv2

    d = depth.astype(np.float32).copy()
    age = np.where(d > 0, 0, 99).astype(np.float32)
    kernel = np.ones((3, 3), np.uint8)
    for it in range(1, 31):
        holes = d <= 0
        if not holes.any():
            break
        grown = cv2.dilate(d, kernel)
        new = holes & (grown > 0)
        d[new] = grown[new]
        age[new] = it
    gx = cv2.Sobel(d, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(d, cv2.CV_32F, 0, 1, ksize=3)
    g = np.hypot(gx, gy) / np.maximum(d, 1e-3) / 8.0
    ok = (d > 0) & (cv2.dilate(age, kernel) <= 8)
    return np.where(ok, np.clip(g, 0.0, 0.1), 0.0).astype(np.float32)


def _color_gradient(rgb: np.ndarray) -> np.ndarray:
    import cv2

    g = cv2.GaussianBlur(cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float32), (0, 0), 1.5)
    return np.hypot(cv2.Sobel(g, cv2.CV_32F, 1, 0), cv2.Sobel(g, cv2.CV_32F, 0, 1))


def _shift_scores(depth: np.ndarray, rgb: np.ndarray, r: int) -> np.ndarray | None:
    """(2r+1, 2r+1) NCC of depth edges with colour gradients; ``[r + dy, r + dx]``."""
    import cv2

    E = _depth_edges(depth)
    h, w = E.shape
    T = E[r : h - r, r : w - r]
    if float(T.std()) == 0.0:
        return None
    return cv2.matchTemplate(_color_gradient(rgb).astype(np.float32), T, cv2.TM_CCOEFF_NORMED)


def check_color_registration(
    seq: Sequence, *, frames: int = 3, max_shift_px: int = 12, tolerance_px: int = 2
) -> RegistrationCheck:
    """Measure whether colour is on the depth pixel grid, from edge alignment.

    For ``frames`` frames spread over the sequence, the depth-discontinuity map is correlated
    (normalised cross-correlation) with the colour gradient magnitude at every integer shift
    within ``max_shift_px``; the scores are averaged over the frames. Registered when the
    best shift is within ``tolerance_px`` of zero and clearly better than every shift 6 px or
    more away; not registered when a shift beyond ``tolerance_px`` is clearly better than
    those near zero; otherwise undecided.

    Reliability, measured on the shared data: right on rendered frames (Redwood synthetic,
    ICL-NUIM: shift 0 or 1 px, and 4-8 px shifts applied to their colour found to within
    1 px). Not reliable on real frames, where depth silhouettes lose pixels on one side and
    occlusion shadows pull the peak: on shelf_bin, registered to about 2 px by inspection, it
    reports 3-7 px or no clear peak (undecided on 3 frames); on the rs.align'ed D435 sample
    bag it says not registered (12 px); single TUM frames give 1-10 px. So
    :func:`open_sequence` does not use it; treat a ``False`` on real data as a reason to
    look, not as proof.

    Parameters
    ----------
    seq : Sequence
    frames : int
    max_shift_px, tolerance_px : int, pixels
    """
    r = int(max_shift_px)
    n = len(seq)
    picks = sorted({int(round(k)) for k in np.linspace(0, n - 1, min(frames, n))})
    acc, used = None, []
    for i in picks:
        depth, rgb = seq._depth_and_color(i)
        if rgb is None:
            continue
        if rgb.shape[:2] != depth.shape:
            return RegistrationCheck(
                False,
                (0, 0),
                0.0,
                0.0,
                0.0,
                [i],
                f"colour {rgb.shape[1]}x{rgb.shape[0]} and depth {depth.shape[1]}x"
                f"{depth.shape[0]} differ",
            )
        s = _shift_scores(depth, rgb, r)
        if s is not None:
            acc = s if acc is None else acc + s
            used.append(i)
    if acc is None:
        return RegistrationCheck(None, (0, 0), 0.0, 0.0, 0.0, used, "no colour or no depth edges")
    S = acc / len(used)
    return _verdict(S, r, tolerance_px, used)


def _verdict(S: np.ndarray, r: int, tol: int, used: list[int]) -> RegistrationCheck:
    med, best = float(np.median(S)), float(S.max())
    iy, ix = np.unravel_index(int(np.argmax(S)), S.shape)
    shift = (int(ix) - r, int(iy) - r)
    dy, dx = np.mgrid[-r : r + 1, -r : r + 1]
    cheb = np.maximum(np.abs(dx), np.abs(dy))
    near = float(S[cheb <= tol].max()) - med
    far = float(S[cheb >= 6].max()) - med if r >= 6 else -np.inf
    contrast = best - med
    off = max(abs(shift[0]), abs(shift[1]))
    if contrast < 0.02:
        registered, why = None, f"no clear correlation peak (contrast {contrast:.3f})"
    elif off <= tol and near >= 1.25 * far:
        registered, why = True, f"edges align at shift {shift} px"
    elif off > tol and far >= 1.25 * near:
        registered, why = False, f"edges align best at shift {shift} px, not near 0"
    else:
        registered, why = None, f"broad peak: best at {shift} px, shift 0 nearly as good"
    return RegistrationCheck(registered, shift, best, float(S[r, r]), med, used, why)
