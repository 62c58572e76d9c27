"""The digital twin: scenes with materials, the D4xx depth model, colour cameras, targets.

- :mod:`labkit.sim.scene`      :class:`Scene`, :class:`Material`, :class:`Light` (ray casting)
- :mod:`labkit.sim.scenes`     procedural scenes: figurine, bunny, room, depth environments
- :mod:`labkit.sim.sensor`     :func:`render_frame` (D4xx depth + colour), :func:`render_color`
- :mod:`labkit.sim.chessboard` the 9x6 calibration target and :func:`render_chessboard_views`
- :mod:`labkit.sim.actuators`  servo and rover error models (used by labkit.devices.sim) and
  :func:`make_rng`, the one seed-to-Generator coercer

Example::

    import numpy as np
    from labkit import sim

    scene = sim.room(seed=0)
    T = sim.look_at((0.0, 0.0, 1.35), (1.0, 0.0, 1.35))       # T_world_cam, OpenCV axes
    r = sim.render_frame(scene, T, np.random.default_rng(0))    # D435i 640x480
    r.depth, r.gt_depth, r.rgb, r.invalid                       # sensor output + ground truth
    frame = r.to_frame()                                        # labkit.camera.Frame
    pts, normals, ids = scene.sample_surface(200_000, 0, within=scene.meta["interior_box"])
"""

from labkit.sim.actuators import make_rng
from labkit.sim.chessboard import (
    ChessboardViews,
    add_chessboard,
    chessboard_object_points,
    render_chessboard_views,
)
from labkit.sim.scene import REGIONS, SURFACE_CLASSES, Light, Material, RayHits, Scene, SceneObject
from labkit.sim.scenes import (
    CROP_BOX_MAX,
    CROP_BOX_MIN,
    bunny,
    depth_environments,
    figurine,
    look_at,
    random_room,
    random_rooms,
    random_vignette,
    room,
)
from labkit.sim.sensor import (
    INVALID_CODES,
    ColorCameraConfig,
    DepthSensorConfig,
    RenderResult,
    camera_rays,
    d415_rgb,
    d435_rgb,
    fpv_poor,
    noise_rms_model,
    render_color,
    render_frame,
    shade,
    to_frame,
)

__all__ = [
    "REGIONS",
    "SURFACE_CLASSES",
    "Light",
    "Material",
    "RayHits",
    "Scene",
    "SceneObject",
    "CROP_BOX_MIN",
    "CROP_BOX_MAX",
    "bunny",
    "depth_environments",
    "figurine",
    "look_at",
    "random_room",
    "random_rooms",
    "random_vignette",
    "room",
    "INVALID_CODES",
    "ColorCameraConfig",
    "DepthSensorConfig",
    "RenderResult",
    "camera_rays",
    "d415_rgb",
    "d435_rgb",
    "fpv_poor",
    "noise_rms_model",
    "render_color",
    "render_frame",
    "shade",
    "to_frame",
    "ChessboardViews",
    "add_chessboard",
    "chessboard_object_points",
    "render_chessboard_views",
    "make_rng",
]
