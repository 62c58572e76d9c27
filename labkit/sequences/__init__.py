"""RGB-D sequences on disk: one random-access reader for the common dataset layouts.

:func:`open_sequence` reads a folder (or a recording) as a :class:`Sequence`: sized, indexable
and iterable, each item a :class:`labkit.camera.Frame` in labkit's conventions (depth float32
metres with 0 = invalid, OpenCV axes, ``T_world_cam`` camera-to-world). Layouts (``FORMATS``):

``tum``
    TUM RGB-D: ``rgb.txt`` + ``depth.txt`` (``timestamp path`` lines), associated like TUM's
    ``associate.py`` (each depth frame with the nearest unused colour frame within 0.02 s;
    unmatched frames dropped and counted in ``Sequence.notes``), or an association file
    (``associations.txt`` / ``assoc.txt``: ``t_rgb rgb t_depth depth`` or depth first, told
    apart by the paths). ``groundtruth.txt`` is interpolated to each depth timestamp (linear
    translation, SLERP rotation); frames whose nearest ground-truth sample is more than 0.1 s
    away, or outside its time span, have none (``gt_valid``). 5000 units per metre.
    Intrinsics: ``calibration.npz`` in the folder (as :func:`write_sequence` writes), else
    the fr1/fr2/fr3 defaults from the folder name (``freiburg2`` or ``fr2``), else pass
    ``intrinsics=``.
``redwood``
    ``color/``, ``depth/``, ``rgbd.match`` (``depth/x.png color/y.jpg`` lines; without it
    files are paired by their number), ``trajectory.log`` (optional, camera-to-world),
    ``camera*.json`` (Open3D; without one the PrimeSense default 525/525/319.5/239.5 with a
    warning). 1000 units per metre.
``frames``
    3DMatch / 7-Scenes / tsdf-fusion: ``frame-XXXXXX.{color.png|color.jpg, depth.png,
    pose.txt}`` (numbers need not be contiguous), ``camera-intrinsics.txt`` or
    ``intrinsics.K.txt`` (3x3, in the folder or its parent). Millimetres; 65535 = invalid.
``icl-nuim``
    ``color/N.png``, ``depth/N.png``, ``pose.txt`` (``tx ty tz qx qy qz qw`` per frame, or
    with a leading timestamp), 5000 per metre, the left-handed ``fy = -480`` camera converted
    with :func:`labkit.camera.left_handed_to_opencv` (poses mirrored ``F T F``).
``capture``
    A labkit capture (``manifest.jsonl``, or an older ``manifest.json``;
    :class:`labkit.io.CaptureWriter`), read up to a torn last record. The manifest's
    ``T_world_cam`` is the pose the rig *believed* and becomes ``Frame.T_world_cam``; it is
    ground truth only where labkit wrote it as such: a frame whose meta holds
    ``T_world_cam_true`` (``writer.add(frame, T_world_cam_true=gt.T_world_cam)``) has that
    as its ground truth, and a manifest whose meta says ``"poses_are_ground_truth": true``
    makes every pose ground truth. Otherwise there is none.
``bag``
    A RealSense ``.bag`` / ``.db3`` played through
    :meth:`labkit.devices.realsense.RealSenseCamera.from_file` (depth aligned to colour).
    Opening plays the file once to count the frames (nothing is kept). Iterating plays it once
    more; ``seq[i]`` replays from the start up to frame ``i`` (cost grows with ``i``: iterate
    rather than index long recordings).

Frames without timestamps in their layout (redwood, frames, icl-nuim) get ``number / 30``
seconds (the nominal 30 Hz of those sensors). Frames carry the ground-truth pose as
``T_world_cam`` where the layout has one (identity elsewhere; ``capture``: see above), and
``meta`` with ``sequence_format``, ``index``, ``name``, ``depth_file``, ``color_file`` and
``gt_valid``. When colour is not registered to the depth grid, ``Frame.rgb`` is None and the
colour stays reachable through ``meta["color_file"]``.


The package, one file a layout: :mod:`~labkit.sequences.opening` (:func:`open_sequence`),
:mod:`~labkit.sequences.detection`, the readers (:mod:`~labkit.sequences.tum`,
:mod:`~labkit.sequences.redwood`, :mod:`~labkit.sequences.frames`,
:mod:`~labkit.sequences.icl`, :mod:`~labkit.sequences.capture`,
:mod:`~labkit.sequences.bag`), :mod:`~labkit.sequences.write`,
:mod:`~labkit.sequences.registration` (the measured colour check) and
:mod:`~labkit.sequences.named` (the frames of :mod:`labkit.datasets`' named datasets); the shared
:class:`Sequence`, constants and parsers in ``_base``.
"""

from labkit.sequences._base import (
    DEFAULT_DEPTH_SCALES,
    FORMAT_NEEDS,
    FORMATS,
    TUM_INTRINSICS,
    Sequence,
)
from labkit.sequences.detection import detect_format
from labkit.sequences.named import (
    icl_nuim_frames,
    pcl_kinect_frames,
    redwood_frames,
    shelf_bin_sequence,
    tum_frame,
)
from labkit.sequences.opening import open_sequence
from labkit.sequences.registration import RegistrationCheck, check_color_registration
from labkit.sequences.write import write_sequence

__all__ = [
    "FORMATS",
    "DEFAULT_DEPTH_SCALES",
    "FORMAT_NEEDS",
    "TUM_INTRINSICS",
    "Sequence",
    "open_sequence",
    "detect_format",
    "write_sequence",
    "check_color_registration",
    "RegistrationCheck",
    "tum_frame",
    "redwood_frames",
    "icl_nuim_frames",
    "pcl_kinect_frames",
    "shelf_bin_sequence",
]
