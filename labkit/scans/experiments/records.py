"""The scan experiments, one record each (:class:`ScanKind`), the devices, and their runs on
the simulated rig."""

from __future__ import annotations

import contextlib
import dataclasses
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

from labkit import io, results, scans
from labkit.atomic import atomic_write_text
from labkit.devices import open_camera, open_rover, open_servo
from labkit.errors import ConfigError
from labkit.scans.experiments.figures import _write_outputs
from labkit.scans.experiments.measure import (
    _figure_truth,
    figure_metrics,
    mobile_metrics,
    room_metrics,
)
from labkit.scans.experiments.setup import (
    _scene_name,
    figure_geometry,
    make_figure_rig,
    make_mobile_rig,
    make_room_rig,
    metrics_table,
    mobile_geometry,
    room_geometry,
)
from labkit.scans.params import FigureScanParams, MobileScanParams, RoomScanParams

# --------------------------------------------------------------------------------------------
# The scan experiments: one record each
# --------------------------------------------------------------------------------------------


def _measure_figure(result: scans.ScanResult, sim, config: dict[str, Any]) -> dict[str, Any]:
    truth = _figure_truth(sim, config)
    return {"object": config["object"], **figure_metrics(result, truth, config)}


def _measure_room(result: scans.ScanResult, sim, config: dict[str, Any]) -> dict[str, Any]:
    return {"step_deg": config["step_deg"], **room_metrics(result, sim.scene, config)}


def _measure_mobile(result: scans.ScanResult, sim, config: dict[str, Any]) -> dict[str, Any]:
    return mobile_metrics(result, sim.scene, config)


@dataclasses.dataclass(frozen=True)
class ScanKind:
    """One scan experiment, all that the runner, the notebooks and the studies look up.

    Attributes
    ----------
    key : the procedure's short name ("figure", "room", "mobile"): ``scans.<key>_scan``, the
        output files' stem
    params : the parameters dataclass (:mod:`labkit.scans.params`); its ``EXPERIMENT`` is the
        experiment's name (``labkit run NAME``, ``experiments/<name>.toml``)
    geometry : config -> the rig geometry the code assumes (simulated and real alike)
    make_sim : (config, scene=None) -> the simulated rig
    procedure : the scan itself, ``procedure(camera, servo, [rover,] rig, params=...)``
    measure : (result, sim, config) -> the metrics of a scan on the simulated rig
    room_metrics : for scans of a room, ``(result, scene, config, truth)`` -> metrics (the
        studies measure variants with it); None for the figure scan
    view : the viewpoint of its figures ("iso", "top")
    rover : whether the procedure drives a rover
    """

    key: str
    params: type
    geometry: Callable[[dict[str, Any]], Any]
    make_sim: Callable[..., Any]
    procedure: Callable[..., scans.ScanResult]
    measure: Callable[..., dict[str, Any]]
    room_metrics: Callable[..., dict[str, Any]] | None
    view: str
    rover: bool = False

    @property
    def experiment(self) -> str:
        """The experiment's name: ``labkit run NAME`` and ``experiments/<name>.toml``."""
        return self.params.EXPERIMENT

    def label(self, config: dict[str, Any]) -> str:
        """The scene of a run, as its tables name it (``room:0``, ``figurine:0``)."""
        if self.room_metrics is None:
            return _scene_name(config)
        return _scene_name(config, config.get("scene", "room"))

    def scan(self, rig: Any, config: dict[str, Any], **overrides: Any) -> scans.ScanResult:
        """The procedure on ``rig``'s devices with ``config``'s parameters (``overrides``
        change single ones, type-checked)."""
        kw = {"params": self.params.from_config(config), **overrides}
        devices = (rig.camera, rig.servo, rig.rover) if self.rover else (rig.camera, rig.servo)
        return self.procedure(*devices, rig.rig, **kw)

    def run(
        self,
        config: dict[str, Any],
        out_dir: Path,
        *,
        save_frames: bool = False,
        resume: bool = False,
        figures: bool = True,
    ) -> dict[str, Any]:
        """The experiment on the simulated rig, measured against ground truth:
        ``save_frames`` keeps the raw frames in ``out_dir/frames``, ``resume`` continues a
        killed run from them (:func:`scan_frames`), ``figures=False`` writes the numbers only
        (no figures, clouds or meshes)."""
        with scan_frames(
            out_dir, self.experiment, config, save_frames=save_frames, resume=resume
        ) as capture:
            result, sim, _ = scan_sim(self, config, **capture)
        return finish_run(self, result, sim, config, out_dir, figures=figures)


FIGURE_SCAN = ScanKind(
    "figure", FigureScanParams, figure_geometry, make_figure_rig, scans.figure_scan,
    _measure_figure, None, "iso",
)
ROOM_SCAN = ScanKind(
    "room", RoomScanParams, room_geometry, make_room_rig, scans.room_scan, _measure_room,
    room_metrics, "top",
)
MOBILE_SCAN = ScanKind(
    "mobile", MobileScanParams, mobile_geometry, make_mobile_rig, scans.mobile_scan,
    _measure_mobile, mobile_metrics, "top", rover=True,
)

#: the scan experiments by key (Experiments 1-3)
SCANS: dict[str, ScanKind] = {k.key: k for k in (FIGURE_SCAN, ROOM_SCAN, MOBILE_SCAN)}

#: the parameters dataclass of each scan procedure
SCAN_PARAMS = {key: kind.params for key, kind in SCANS.items()}


def scan_kind(name: str | ScanKind) -> ScanKind:
    """The :class:`ScanKind` of ``name``: its key ("room"), its experiment's name (its
    parameters class's ``EXPERIMENT``) or the record itself."""
    if isinstance(name, ScanKind):
        return name
    for kind in SCANS.values():
        if name in (kind.key, kind.experiment):
            return kind
    keys = ", ".join(repr(k) for k in SCANS)
    raise ConfigError(f"scan {name!r}: use one of {keys} (or the experiment's name)")


@dataclasses.dataclass
class HardwareRig:
    """Real (or played-back) devices plus the rig geometry; the same attributes as SimRig.

    ``scene`` is None: there is no ground truth, so the notebooks and experiments omit the
    metrics that need it.
    """

    camera: Any
    servo: Any
    rig: Any
    rover: Any = None
    scene: Any = None

    def close(self) -> None:
        for dev in (self.camera, self.servo, self.rover):
            if dev is not None:
                dev.close()

    def __enter__(self) -> HardwareRig:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def open_devices(
    device: str,
    experiment: str,
    config: dict[str, Any],
    *,
    camera_serial: str | None = None,
    bag: str | None = None,
    servo_port: str | None = None,
    rover_port: str | None = None,
):
    """The devices of a scan notebook, by one parameter.

    Parameters
    ----------
    device : {"sim", "realsense", "bag"}
        ``sim``: the digital twin (with ground truth); ``realsense``: a live camera (by
        ``camera_serial`` or the only one) with the serial servo/rover on ``servo_port`` /
        ``rover_port``; ``bag``: a recording (``bag``) played through the same camera class,
        with the serial devices on their ports (or emulators' pseudo-terminals).
    experiment : a scan of :data:`SCANS` ("figure", "room", "mobile"), by key, by experiment
        name or as its :class:`ScanKind`
    """
    kind = scan_kind(experiment)
    if device == "sim":
        return kind.make_sim(config)
    if device not in ("realsense", "bag"):
        raise ConfigError(f"device={device!r}: use 'sim', 'realsense' or 'bag'")
    if servo_port is None:
        raise ConfigError("device='realsense'/'bag' needs servo_port= (python -m labkit devices)")
    if kind.rover and rover_port is None:
        raise ConfigError(f"the {kind.experiment} needs rover_port= (python -m labkit devices)")
    if device == "bag":
        if bag is None:
            raise ConfigError("device='bag' needs bag=<path of a .bag/.db3 recording>")
        camera = open_camera("bag", path=bag)
    else:
        camera = open_camera(
            "realsense", serial=camera_serial, width=config["width"], height=config["height"]
        )
    servo = open_servo("serial", port=servo_port)
    rover = open_rover("serial", port=rover_port) if kind.rover else None
    return HardwareRig(camera=camera, servo=servo, rig=kind.geometry(config), rover=rover)


def scan_kwargs(config: dict[str, Any], experiment: str | ScanKind) -> dict[str, Any]:
    """``{"params": ...}``: the keyword of ``scans.<experiment>_scan`` for a loaded config,
    its parameters dataclass (:mod:`labkit.scans.params`), which refuses a config key that
    nothing reads. Extra keywords after it override single parameters."""
    return {"params": scan_kind(experiment).params.from_config(config)}


#: where a scan run keeps its raw frames, inside the run folder
FRAMES_DIR = "frames"


@contextlib.contextmanager
def scan_frames(
    out_dir: Path, experiment: str, config: dict[str, Any], *, save_frames: bool, resume: bool
):
    """The capture session of a scan run: ``out_dir/frames`` (:class:`labkit.io.CaptureWriter`).

    Parameters
    ----------
    out_dir : the run folder
    experiment, config : recorded in the session's meta (experiment, seed, quick)
    save_frames : keep every frame the scan captures in the session
    resume : continue the session a killed run left: its complete frames are read back
        (:func:`labkit.io.read_capture`, checksums verified) for the scan to replay, and the
        scan's new frames are appended after them

    Yields
    ------
    dict with ``writer`` (a CaptureWriter or None) and ``replay`` (the saved frames, a list)
    for the ``scans.*_scan`` procedures

    Raises
    ------
    ConfigError
        ``resume`` without a capture session in ``out_dir/frames``.
    """
    folder = Path(out_dir) / FRAMES_DIR
    if not (save_frames or resume):
        yield {"writer": None, "replay": []}
        return
    if resume and not io.is_capture(folder):
        raise ConfigError(
            f"--resume: {folder} holds no capture session, so there is nothing to resume from "
            "(the run kept no frames: it ran with --no-save-frames or died before its first "
            "frame). Fix: run again with --overwrite"
        )
    meta = (
        None
        if resume
        else {"experiment": experiment, "seed": config.get("seed"), "quick": config.get("quick")}
    )
    with io.CaptureWriter(folder, meta=meta, resume=resume) as writer:
        replay = list(io.read_capture(folder)) if resume else []
        yield {"writer": writer, "replay": replay}


def scan_sim(experiment: str | ScanKind, config: dict[str, Any], scene=None, **capture: Any):
    """Run the scan ``experiment`` (:func:`scan_kind`) of a config on its simulated rig
    (:func:`run_scan`); returns result, rig, scene. ``capture``: ``writer`` / ``replay``
    of the procedure."""
    kind = scan_kind(experiment)
    sim = kind.make_sim(config, scene)
    with sim:
        result = run_scan(sim, kind, config, **capture)
    return result, sim, sim.scene


def figure_scan_sim(config: dict[str, Any], scene=None, **capture: Any):
    """:func:`scan_sim` of the figure scan."""
    return scan_sim(FIGURE_SCAN, config, scene, **capture)


def room_scan_sim(config: dict[str, Any], scene=None, **capture: Any):
    """:func:`scan_sim` of the room scan."""
    return scan_sim(ROOM_SCAN, config, scene, **capture)


def mobile_scan_sim(config: dict[str, Any], scene=None, **capture: Any):
    """:func:`scan_sim` of the mobile scan."""
    return scan_sim(MOBILE_SCAN, config, scene, **capture)


def finish_run(
    experiment: str | ScanKind,
    result: scans.ScanResult,
    sim,
    config: dict[str, Any],
    out_dir: Path,
    *,
    figures: bool = True,
):
    """The measuring half of a scan experiment (:func:`scan_kind`) on a finished scan of the
    simulated rig ``sim``: metrics against the truth, figures, clouds and meshes,
    ``scan_log.json`` and ``results.csv`` in ``out_dir``.

    Returns
    -------
    the metrics (what ``metrics.json`` holds, before the runner's own keys)
    """
    kind = scan_kind(experiment)
    out_dir = Path(out_dir)
    m = kind.measure(result, sim, config)
    if figures:  # False: the numbers only (a sweep's cell)
        _write_outputs(result, out_dir, kind.key, kind.view)
    atomic_write_text(out_dir / "scan_log.json", json.dumps(result.log, indent=1))
    measured = {k: v for k, v in m.items() if k not in ("step_deg",)}
    results.write_table(metrics_table(measured, kind.label(config)), out_dir)
    return m


def _stamp(result: scans.ScanResult, rig: Any) -> scans.ScanResult:
    """Record on a scan the set-up of the simulated rig it ran on (``result.extra["setup"]``;
    nothing on real hardware, whose scans no study can stand in for)."""
    setup = getattr(rig, "setup", None)
    if setup is not None:
        result.extra["setup"] = setup
    return result


def run_scan(rig: Any, experiment: str | ScanKind, config: dict[str, Any], **overrides: Any):
    """The scan procedure of ``experiment`` (:func:`scan_kind`) on ``rig``'s devices
    (:func:`open_devices`) with ``config``'s parameters (``overrides`` change single ones,
    type-checked): :meth:`ScanKind.scan`. A scan of the simulated rig carries the rig's
    set-up, so that the notebooks' studies can measure it again instead of scanning again."""
    return _stamp(scan_kind(experiment).scan(rig, config, **overrides), rig)
