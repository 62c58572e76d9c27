"""Experiments 1-3 on the simulated rig: set-up from a config, metrics against ground truth,
figures, and the studies of what Study A only guessed.

``python -m labkit run figure-scan | room-scan | mobile-scan`` finds the scan's record in
:mod:`labkit.runner.registry` and calls its :meth:`ScanKind.run` with the values of
``experiments/<name>.toml``; the notebooks call the same building blocks stage by stage.

The package: :mod:`~labkit.scans.experiments.setup` (rigs, scenes),
:mod:`~labkit.scans.experiments.measure` (ground truth and metrics),
:mod:`~labkit.scans.experiments.figures`, :mod:`~labkit.scans.experiments.records` (one
:class:`ScanKind` per scan, the devices, the runs) and
:mod:`~labkit.scans.experiments.studies` (the notebooks' studies).
"""

from labkit.scans.experiments.figures import (  # noqa: F401
    plot_views,
    render_clouds,
    render_mesh,
)
from labkit.scans.experiments.measure import (  # noqa: F401
    MISSING_VOXEL_M,
    coverage_metrics,
    figure_metrics,
    mobile_metrics,
    room_mesh_metrics,
    room_metrics,
)
from labkit.scans.experiments.records import (  # noqa: F401
    FIGURE_SCAN,
    FRAMES_DIR,
    MOBILE_SCAN,
    ROOM_SCAN,
    SCAN_PARAMS,
    SCANS,
    HardwareRig,
    ScanKind,
    figure_scan_sim,
    finish_run,
    mobile_scan_sim,
    open_devices,
    room_scan_sim,
    run_scan,
    scan_frames,
    scan_kind,
    scan_kwargs,
    scan_sim,
)
from labkit.scans.experiments.setup import (  # noqa: F401
    depth_config,
    figure_geometry,
    make_figure_rig,
    make_mobile_rig,
    make_room_rig,
    metrics_table,
    mobile_geometry,
    room_geometry,
    scan_setup,
)
from labkit.scans.experiments.studies import (  # noqa: F401
    DRIFT_KEYS,
    DRIFT_VARIANTS,
    FIGURE_VARIANT_KEYS,
    PATH_LABELS,
    PATH_ROWS,
    ROOM_STEP_KEYS,
    STATIC_MOBILE_KEYS,
    both_paths,
    figure_variants,
    path_table,
    room_step_study,
    static_vs_mobile_metrics,
    static_vs_mobile_values,
    variant_metrics,
    wide,
)
from labkit.sim.truth import figure_truth  # noqa: F401  (the figure scan's truth)

__all__ = [
    "depth_config",
    "HardwareRig",
    "open_devices",
    "run_scan",
    "ScanKind",
    "SCANS",
    "FIGURE_SCAN",
    "ROOM_SCAN",
    "MOBILE_SCAN",
    "scan_kind",
    "scan_sim",
    "figure_scan_sim",
    "room_scan_sim",
    "mobile_scan_sim",
    "figure_geometry",
    "room_geometry",
    "mobile_geometry",
    "scan_setup",
    "scan_kwargs",
    "make_figure_rig",
    "make_room_rig",
    "make_mobile_rig",
    "figure_truth",
    "figure_metrics",
    "room_metrics",
    "mobile_metrics",
    "room_mesh_metrics",
    "both_paths",
    "path_table",
    "plot_views",
    "render_clouds",
    "FRAMES_DIR",
    "scan_frames",
    "finish_run",
    "metrics_table",
    "wide",
    "figure_variants",
    "room_step_study",
    "static_vs_mobile_metrics",
    "static_vs_mobile_values",
    "coverage_metrics",
    "variant_metrics",
]
