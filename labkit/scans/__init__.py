"""The three scan procedures of Study A, written once against the device protocols.

- :func:`figure_scan`: the camera orbits a small object on a servo (fixed-angle fusion,
  crop, statistical outlier removal, optional ICP between neighbouring views, Poisson mesh,
  STL in millimetres);
- :func:`room_scan`: a 360 deg pan on the spot, pure-yaw placement, outlier removal, normals
  once after merging, optional sector-to-sector ICP;
- :func:`mobile_scan`: the rover hops 0.4 m and pans 12 x 30 deg at each stop; odometry places
  each panorama, gated point-to-plane ICP refines it when the accumulated odometric
  uncertainty exceeds 20 mm, and a pose graph over the stops keeps later stops from inheriting
  every earlier error; the rover returns to the start and the pan head unwinds.

The three share one skeleton of stages, each a plain function a notebook cell can call:

1. :func:`acquire_panorama` (:func:`acquire_stop` on a rover): capture a pan
   (:func:`capture_pan`), per-view clouds, the pan head's own yaw refinement
   (:func:`refine_views`) -> a :class:`Panorama`;
2. :func:`register_panoramas` (mobile scan only, pure: no device): gated ICP of each panorama
   against those before it and the pose graph over the stops -> :class:`PanoramaRegistration`;
3. :func:`place_frames`: every frame and cloud at its final pose;
4. :func:`fuse` and :func:`scan_mesh`: the fused cloud and the mesh.

Parameters come from one frozen dataclass per procedure (:mod:`labkit.scans.params`), built
from the experiment's TOML, which is their one source of defaults; keywords override single
values with ``--set``'s type checks. The room and mobile scans mesh by the study's screened
Poisson of the fused cloud (``mesh_method="poisson"``) or by a TSDF volume of the frames at
their final poses (``"tsdf"``, :func:`tsdf_volume`); :func:`remesh` meshes a finished scan the
other way without scanning again. The same calls drive the simulator
(:class:`labkit.devices.sim.SimRig`), a playback camera with emulated serial devices, or the
real rig: the procedures only use the :mod:`labkit.devices.base` protocols.

The package, one file a stage: :mod:`~labkit.scans.results` (``ScanResult``, timing),
:mod:`~labkit.scans.capture`, :mod:`~labkit.scans.clouds` (per-view clouds),
:mod:`~labkit.scans.refine` (the pan head's yaw-only refinement),
:mod:`~labkit.scans.panorama`, :mod:`~labkit.scans.surface` (fusion and meshing) and the
three procedures, :mod:`~labkit.scans.figure`, :mod:`~labkit.scans.room` and
:mod:`~labkit.scans.mobile`.
"""

from labkit.scans.capture import (
    capture_pan,
)
from labkit.scans.clouds import (
    figure_frame_cloud,
    pan_clouds,
    view_clouds,
)
from labkit.scans.figure import (
    figure_scan,
)
from labkit.scans.mobile import (  # noqa: F401
    STUDY_ICP_SOURCE_POINTS,
    PanoramaRegistration,
    acquire_stop,
    icp_levels,
    mobile_scan,
    odometric_uncertainty_m,
    panorama_aligner,
    register_panoramas,
    stop_pose_graph,
)
from labkit.scans.panorama import (
    Panorama,
    acquire_panorama,
    place_frames,
)
from labkit.scans.params import (
    FigureScanParams,
    MobileScanParams,
    RoomScanParams,
)
from labkit.scans.refine import (
    refine_views,
    register_sequential,
)
from labkit.scans.results import (
    PoseTruth,  # noqa: F401
    ScanResult,
    Timer,
)
from labkit.scans.room import (
    room_scan,
)
from labkit.scans.surface import (
    MESH_METHODS,
    check_mesh_options,
    fuse,
    fuse_and_mesh,
    mesh_cloud,
    remesh,
    scan_mesh,
    tsdf_volume,
)
from labkit.sim.truth import (
    observable_samples,
    room_truth_samples,
)

__all__ = [
    "ScanResult",
    "Timer",
    "Panorama",
    "PanoramaRegistration",
    "capture_pan",
    "acquire_panorama",
    "acquire_stop",
    "figure_frame_cloud",
    "pan_clouds",
    "register_sequential",
    "refine_views",
    "register_panoramas",
    "place_frames",
    "fuse",
    "figure_scan",
    "mesh_cloud",
    "MESH_METHODS",
    "check_mesh_options",
    "tsdf_volume",
    "fuse_and_mesh",
    "view_clouds",
    "scan_mesh",
    "remesh",
    "room_scan",
    "odometric_uncertainty_m",
    "icp_levels",
    "stop_pose_graph",
    "mobile_scan",
    "observable_samples",
    "room_truth_samples",
    "FigureScanParams",
    "RoomScanParams",
    "MobileScanParams",
]
