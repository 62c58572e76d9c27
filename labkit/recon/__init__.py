"""Reconstruction of real RGB-D sequences: odometry, keyframes, loop closure, TSDF.

Each stage is a plain function a notebook cell can call:

- :func:`prepare_frame`: a frame's camera-frame cloud, down-sampled once to the ICP voxel,
  normals estimated once (oriented to the camera) and colours kept when registered;
- :func:`run_odometry`: frame-to-model tracking, each frame registered by gated point-to-plane
  ICP (:func:`labkit.recon.registration.refine_schedule`) against a local map made of the last few
  keyframes, from a constant-velocity prediction; new keyframes on motion; optional
  streaming into a TSDF volume (``on_frame``). ``odometry="hybrid"`` uses Open3D's
  frame-to-frame hybrid RGB-D odometry instead (registered colour needed);
- :func:`detect_loop_closures`: keyframe pairs that are close in space but far apart in the
  sequence, verified by gated ICP; rejected edges are logged with their reason;
- :func:`optimize_trajectory`: the pose graph (:func:`labkit.recon.registration.pose_graph`)
  over the keyframes, its correction carried to every frame through its keyframe;
- :func:`integrate`: a :class:`labkit.recon.fusion.TsdfVolume` from frames and poses;
- :func:`reconstruct`: all of it on a sequence (:func:`labkit.sequences.open_sequence`).

Scale-dependent settings (ICP voxel, keyframe spacing, loop radius, TSDF voxel) follow from
the scene itself unless given: the ICP voxel is chosen on the first frame so that a frame
holds about ``icp_points`` points, the others are multiples of the scene's median depth or of
that voxel. Nothing is tuned to one recording.

The package, stage by stage: :mod:`~labkit.recon.params` (the settings),
:mod:`~labkit.recon.frames` (a frame prepared for tracking), :mod:`~labkit.recon.odometry`,
:mod:`~labkit.recon.dense` (dense frame-to-model tracking against the TSDF raycast),
:mod:`~labkit.recon.loops` (loop closure, the pose graph), :mod:`~labkit.recon.loopcheck`
(a closure kept only where it lowers the keyframes' own residual),
:mod:`~labkit.recon.pipeline` (:func:`reconstruct`), :mod:`~labkit.recon.live` (the live
view) and :mod:`~labkit.runner.reconstruct` (``labkit reconstruct``: settings, run folder,
outputs).
"""

from labkit.recon.frames import (
    PreparedFrame,
    choose_voxel,
    depth_consistency,
    prepare_frame,
    scene_depth,
)
from labkit.recon.loops import LoopEdge, detect_loop_closures, optimize_trajectory
from labkit.recon.odometry import Keyframe, LocalMap, OdometryResult, run_odometry, tsdf_voxel
from labkit.recon.params import MOTION_MODELS, ODOMETRY_METHODS, ReconstructionParams
from labkit.recon.pipeline import Reconstruction, integrate, reconstruct

__all__ = [
    "ReconstructionParams",
    "ODOMETRY_METHODS",
    "MOTION_MODELS",
    "PreparedFrame",
    "Keyframe",
    "OdometryResult",
    "LoopEdge",
    "Reconstruction",
    "scene_depth",
    "choose_voxel",
    "prepare_frame",
    "depth_consistency",
    "LocalMap",
    "run_odometry",
    "tsdf_voxel",
    "detect_loop_closures",
    "optimize_trajectory",
    "integrate",
    "reconstruct",
]
