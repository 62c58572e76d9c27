"""Every file format labkit reads or writes, in one place.

- depth images (16-bit PNG/TIFF) with an explicit scale: 1000 units per metre for RealSense
  and Redwood, 5000 for TUM RGB-D and ICL-NUIM. The scale is never guessed;
- colour images (uint8 RGB);
- ``calibration.npz`` with ``mtx`` (3x3) and ``dist`` as the scanning study writes it;
- meshes (PLY, OBJ, STL; STL in millimetres as the study exports) and point clouds;
- trajectories: TUM text (``timestamp tx ty tz qx qy qz qw``) and Redwood ``.log``;
- capture sessions: one file per frame plus an append-only JSON-lines manifest with each
  file's SHA-256, locked against a second writer and fsync'ed frame by frame, so that a fault
  or a kill during a capture loses no frame already taken (see :class:`CaptureWriter`).

Geometry code never touches the file system; it goes through these functions.

One module a format family: :mod:`~labkit.io.images`, :mod:`~labkit.io.calibration`,
:mod:`~labkit.io.meshes`, :mod:`~labkit.io.trajectories`, :mod:`~labkit.io.capture`.
"""

from labkit.io._common import (  # noqa: F401
    DEPTH_SCALES,
    PLAUSIBLE_MEDIAN_M,
    PathLike,
)
from labkit.io.calibration import (  # noqa: F401
    load_calibration,
    read_k_matrix,
    read_open3d_intrinsics,
    save_calibration,
    write_k_matrix,
    write_open3d_intrinsics,
)
from labkit.io.capture import (  # noqa: F401
    MANIFEST,
    MANIFEST_FILES,
    MANIFEST_LINES,
    CaptureManifest,
    CaptureWriter,
    capture_length,
    is_capture,
    read_capture,
    read_capture_manifest,
)
from labkit.io.images import (  # noqa: F401
    read_color,
    read_depth,
    write_color,
    write_depth_png,
)
from labkit.io.meshes import (  # noqa: F401
    read_mesh,
    read_point_cloud,
    write_mesh,
    write_point_cloud,
)
from labkit.io.trajectories import (  # noqa: F401
    read_redwood_log,
    read_tum_trajectory,
    write_redwood_log,
    write_tum_trajectory,
)

__all__ = [
    "DEPTH_SCALES",
    "read_depth",
    "write_depth_png",
    "read_color",
    "write_color",
    "save_calibration",
    "load_calibration",
    "read_mesh",
    "write_mesh",
    "read_point_cloud",
    "write_point_cloud",
    "read_tum_trajectory",
    "write_tum_trajectory",
    "read_redwood_log",
    "write_redwood_log",
    "read_open3d_intrinsics",
    "write_open3d_intrinsics",
    "read_k_matrix",
    "write_k_matrix",
    "CaptureWriter",
    "CaptureManifest",
    "read_capture",
    "read_capture_manifest",
    "capture_length",
    "is_capture",
]
