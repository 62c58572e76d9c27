"""The scenes' shared constants: the crop box, the random streams' salts, planes."""

from __future__ import annotations

import numpy as np

CROP_BOX_MIN = np.array([-0.13, -0.13, 0.0])
"""Study A's figure-scan crop box (0.26 x 0.26 x 0.2 m) around the object, min corner, m."""
CROP_BOX_MAX = np.array([0.13, 0.13, 0.2])
"""Max corner of the crop box, metres."""

# salts that separate the random streams of the builders (disjoint seeds)
_SALT_ENV = 0x5EED_E7
_SALT_TRAIN = 0x7A1_2
_SALT_TEST = 0x7E57_3
_SALT_VIGNETTE = 0x71_6E77


def _plane(n, point) -> tuple[np.ndarray, float]:
    n = np.asarray(n, dtype=np.float64)
    n = n / np.linalg.norm(n)
    return n, float(-n @ np.asarray(point, dtype=np.float64))
