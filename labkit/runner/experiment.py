"""Experiment plumbing: run folders and the runner.

Every experiment is a record of :mod:`labkit.runner.registry` whose function
``run(config: dict, out_dir: Path) -> dict`` writes its figures and artefacts under
``out_dir`` and returns a flat dict of named numbers and strings, which
:func:`run_experiment` writes to ``out_dir/metrics.json``. ``config`` holds the TOML values
with ``--set`` overrides applied (:func:`labkit.config.load_config`), plus ``quick`` (bool)
and ``seed`` (int).

Run folders
-----------
:func:`run_experiment` owns its folder through :class:`RunFolder`: ``--out`` is checked
(a folder, creatable, writable) before any work; a folder that already holds ``run.json``
or ``metrics.json`` is refused unless ``overwrite=True``, which first deletes the outputs
listed in the previous ``run.json`` (only those). ``run.json`` records the experiment, the
effective config, the overrides, the seed, labkit's version and git commit, package
versions, start/end times (UTC), the status (``running``, ``ok`` or ``failed`` with the
error) and every file the run wrote, with its size and SHA-256. Summaries (``run.json``,
``metrics.json``) are written atomically (:func:`atomic_write_text`).

Resuming a scan
---------------
The scans (:data:`SCAN_EXPERIMENTS`) keep their raw frames in a capture session
``DIR/frames`` (``save_frames``, on by default for every ``labkit run`` of a scan, on the twin
as on real devices: each frame is durable before the next move; the notebooks' studies keep
none). ``resume=True`` (``--resume``) continues a killed or failed run in ``DIR``: its
``run.json`` must record the same experiment, effective config and seed; the saved frames are
read back instead of captured, the devices are moved as the scan moved them and the twin's
camera takes up its noise stream from each frame's ``sim_state``, so the remaining captures,
and the metrics, are those of an uninterrupted run. On real hardware, put the pan head (and
the rover) back at their start before resuming: the procedure replays the moves.
"""

from __future__ import annotations

import datetime as _dt
import functools
import hashlib
import json
import logging
import math
import os
import socket
import subprocess
import time
from pathlib import Path
from typing import Any

from labkit import config as _config
from labkit.atomic import (
    atomic_path,
    atomic_write_text,
    check_not_link,
    is_temporary,
    set_journal,
)
from labkit.config import load_config
from labkit.datasets import REPO_ROOT
from labkit.errors import ConfigError
from labkit.results import check_targets, load_targets, metrics_rows, write_table
from labkit.runner import registry

#: every experiment by name (:mod:`labkit.runner.registry`)
EXPERIMENTS = registry.EXPERIMENTS

#: experiments that keep their raw frames in ``DIR/frames`` and can be resumed from them:
#: their functions take ``save_frames=`` and ``resume=`` keywords
SCAN_EXPERIMENTS = registry.scan_names()


log = logging.getLogger(__name__)


def notebook_parameters(quick: Any, out_dir: Any, seed: Any, **others: Any) -> tuple:
    """Validate a notebook's papermill parameters; returns ``(QUICK, OUT_DIR, SEED, *others)``.

    Parameters
    ----------
    quick
        A bool, or exactly the string ``"true"`` / ``"false"`` in any case (papermill's
        ``-p QUICK false`` arrives as a string; ``-p QUICK False`` as a bool). Anything else
        (``"yes"``, ``1``, ``"0"``) is refused.
    out_dir
        A non-empty string or path; returned as a string.
    seed
        An integer (not a bool); a string of digits is refused with the spelling to use.
    **others
        Further parameters (device names, ports, paths, formats): a string or ``None``; an
        integer (papermill turns ``-p CAMERA_SERIAL 123`` into one) is returned as a string.

    Raises
    ------
    ConfigError
        Naming the parameter, the value received and the spelling to use.
    """
    if isinstance(quick, str) and quick.lower() in ("true", "false"):
        quick = quick.lower() == "true"
    if not isinstance(quick, bool):
        raise ConfigError(
            f"notebook parameter QUICK={quick!r}: give a bool (papermill: -p QUICK true or "
            "-p QUICK false)"
        )
    if not isinstance(out_dir, (str, os.PathLike)) or not str(out_dir):
        raise ConfigError(
            f"notebook parameter OUT_DIR={out_dir!r}: give a folder path, e.g. -p OUT_DIR out"
        )
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ConfigError(
            f"notebook parameter SEED={seed!r}: give a non-negative integer, e.g. -p SEED 3 "
            "(no quotes)"
        )
    rest = []
    for key, value in others.items():
        if isinstance(value, int) and not isinstance(value, bool):
            value = str(value)
        if value is not None and not isinstance(value, str):
            raise ConfigError(
                f"notebook parameter {key}={value!r}: give a string (or None), e.g. -p {key} text"
            )
        rest.append(value)
    from labkit.parallel import apply_thread_limit

    apply_thread_limit()  # LABKIT_THREADS: set by `labkit reproduce` for side-by-side kernels
    return (quick, str(out_dir), seed, *rest)


def _check_flat(metrics: dict[str, Any]) -> None:
    for key, value in metrics.items():
        if not isinstance(key, str):
            raise ConfigError(f"metrics key {key!r} is not a string")
        if isinstance(value, bool) or isinstance(value, (int, str)) or value is None:
            continue
        if isinstance(value, float):
            if not math.isfinite(value):
                raise ConfigError(f"metrics[{key!r}] = {value}: not finite")
            continue
        raise ConfigError(f"metrics[{key!r}] is {type(value).__name__}: metrics.json is flat")


def write_metrics(out_dir: Path, metrics: dict[str, Any]) -> Path:
    """Write a flat ``metrics.json`` (numbers, strings, booleans) atomically; returns its path."""
    clean = {k: (v.item() if hasattr(v, "item") else v) for k, v in metrics.items()}
    _check_flat(clean)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    return atomic_write_text(
        out_dir / "metrics.json", json.dumps(clean, indent=2, sort_keys=True) + "\n"
    )


def resolve(name: str):
    """The function of experiment ``name`` (:func:`labkit.runner.registry.get`)."""
    return registry.get(name).load()


def _utc_now() -> str:
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="milliseconds")


def git_state(repo: Path = REPO_ROOT) -> dict[str, Any]:
    """``{"commit": HEAD or None, "dirty": bool or None}`` of ``repo`` (None without git)."""
    try:
        head = subprocess.run(
            ["git", "-C", str(repo), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout.strip()
        status = subprocess.run(
            ["git", "-C", str(repo), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=30,
            check=True,
        ).stdout
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "dirty": None}
    return {"commit": head or None, "dirty": bool(status.strip())}


@functools.cache
def code_hash() -> str:
    """SHA-256 of the labkit package's own source (every ``labkit/**/*.py``, by relative path
    and content; read once per process): two runs with equal hashes ran the same code, with
    or without git, committed or not. A sweep reuses a cell's earlier run only under it."""
    root = Path(__file__).resolve().parents[1]  # the labkit package
    h = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        h.update(path.relative_to(root).as_posix().encode() + b"\0")
        h.update(path.read_bytes() + b"\0")
    return h.hexdigest()


def package_versions() -> dict[str, str | None]:
    """Installed versions of labkit's main dependencies (read from package metadata: nothing
    is imported); ``None`` where a package is not installed."""
    from importlib import metadata

    names = {
        "labkit": ["labkit"],
        "numpy": ["numpy"],
        "open3d": ["open3d", "open3d-cpu"],
        "torch": ["torch"],
        "opencv": ["opencv-python-headless", "opencv-python", "opencv-contrib-python"],
    }
    found: dict[str, str | None] = {}
    for key, dists in names.items():
        found[key] = None
        for dist in dists:
            try:
                found[key] = metadata.version(dist)
                break
            except metadata.PackageNotFoundError:
                continue
    return found


def sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _snapshot(folder: Path) -> dict[str, tuple[int, int]]:
    return {
        p.relative_to(folder).as_posix(): (p.stat().st_size, p.stat().st_mtime_ns)
        for p in folder.rglob("*")
        if p.is_file()
    }


def check_out_dir(out_dir: Path | str, *, flag: str = "--out") -> Path:
    """Make sure ``out_dir`` is (or can become) a writable folder, before any work.

    Raises
    ------
    ConfigError
        When it is a file, cannot be created or is not writable (tested with a probe file),
        naming the path and the fix.
    """
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"{flag} {out}: is a file, not a folder; give a folder path")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(
            f"{flag} {out}: the folder cannot be created ({exc.strerror or exc}); give a folder "
            "in a place you can write to"
        ) from exc
    probe = out / f".labkit-probe-{os.getpid()}"
    try:
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise ConfigError(
            f"{flag} {out}: the folder is not writable ({exc.strerror or exc}); fix its "
            "permissions or give another folder"
        ) from exc
    return out


def _read_record(path: Path) -> dict[str, Any]:
    """A previous ``run.json`` as a dict ({} when missing or unreadable)."""
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def _journal_entries(path: Path) -> list[str]:
    try:
        return [line for line in path.read_text(encoding="utf-8").splitlines() if line]
    except OSError:
        return []


def _pid_alive(pid: Any) -> bool:
    if not isinstance(pid, int) or pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # alive, another user's
        return True
    return True


def _owner_note(previous: dict[str, Any], out: Path | None = None) -> str:
    """How the previous run ended, for a refusal: finished, failed, still going, or died
    (then after which file: the last entry of its journal, and when)."""
    status = previous.get("status")
    if status != "running":
        return f" (status {status})" if status else ""
    pid, host = previous.get("pid"), previous.get("host")
    if host == socket.gethostname() and _pid_alive(pid):
        return f", still running as pid {pid} on {host}"
    if host == socket.gethostname():
        stage = ""
        journal = None if out is None else out / RunFolder.JOURNAL
        entries = _journal_entries(journal) if journal is not None else []
        if entries:
            when = _dt.datetime.fromtimestamp(
                journal.stat().st_mtime, _dt.UTC
            ).isoformat(timespec="seconds")
            stage = f" after writing {entries[-1]} ({len(entries)} files) at {when}"
        return (
            f"; the run of {previous.get('started')} died{stage} (pid {pid} is gone): "
            "--overwrite replaces it, --resume continues it"
        )
    return f", started {previous.get('started')} by pid {pid} on {host or 'an unknown host'}"


def _refuse_live_owner(out: Path, previous: dict[str, Any]) -> None:
    """--overwrite of a folder whose run is still going on this machine is refused."""
    if previous.get("status") == "running" and previous.get("host") == socket.gethostname():
        pid = previous.get("pid")
        if _pid_alive(pid) and pid != os.getpid():
            raise ConfigError(
                f"--out {out}: the run there is still going (pid {pid} on "
                f"{previous.get('host')}); wait for it, stop it, or give another folder"
            )


def _failed_before_writing(out: Path, previous: dict[str, Any]) -> bool:
    """Whether the folder holds only a failed run's ``run.json`` (no output of it left)."""
    if previous.get("status") != "failed" or previous.get("outputs"):
        return False
    return not (out / "metrics.json").exists()


class RunFolder:
    """A run folder owned by one run, as a context manager that keeps ``run.json``.

    Entering checks the folder (:func:`check_out_dir`), refuses a used one unless
    ``overwrite`` (then deletes the previous run's listed outputs) and writes ``run.json``
    with status ``running`` and the files already there (``preexisting``); leaving writes
    ``ok`` or ``failed`` (with the error), the end time and every file the run wrote or
    changed (relative path, size, SHA-256). A run killed before it could list its outputs
    (status still ``running``) is overwritten by deleting every file that was not
    ``preexisting`` to it.

    Parameters
    ----------
    out_dir
        The folder.
    experiment
        The experiment's name (the reconstruct command's: ``labkit.recon.params.COMMAND``).
    config, overrides, seed
        The effective config, the ``--set`` overrides and the seed, recorded as given.
    overwrite
        Reuse a folder that holds a previous run.
    resume
        Continue the run a kill or a fault left in the folder (status ``running`` or
        ``failed``): its ``run.json`` must record the same experiment, config and seed (a
        difference is refused, naming it); the files the earlier attempt wrote stay and are
        listed as this run's outputs; ``attempts`` in ``run.json`` records each try.
    """

    RUN_JSON = "run.json"

    def __init__(
        self,
        out_dir: Path | str,
        experiment: str,
        config: dict[str, Any],
        overrides: dict[str, Any] | None = None,
        seed: int | None = None,
        *,
        overwrite: bool = False,
        resume: bool = False,
        outputs: tuple[str, ...] = (),
    ) -> None:
        if resume and overwrite:
            raise ConfigError(
                "--resume and --overwrite together: --resume continues the run in the folder, "
                "--overwrite deletes it first; give one of them"
            )
        self.out = Path(out_dir)
        self.outputs = tuple(outputs)
        self.overwrite = overwrite
        self.resume = resume
        self.record: dict[str, Any] = {
            "experiment": experiment,
            "status": "running",
            "error": None,
            "config": config,
            "overrides": dict(overrides or {}),
            "seed": seed,
            "labkit_version": package_versions()["labkit"],
            "git": git_state(),
            "code_sha256": code_hash(),
            "packages": package_versions(),
            "started": None,
            "finished": None,
            "preexisting": [],
            "outputs": [],
            "foreign": [],
            "attempts": [],
            "pid": os.getpid(),
            "host": socket.gethostname(),
        }
        self._before: dict[str, tuple[int, int]] = {}
        self._written: set[str] = set()
        self._previous_journal = None
        self._journaling = False

    def prepare(self) -> RunFolder:
        """Check and claim the folder (see the class); call before any work."""
        out = check_out_dir(self.out)
        if self.out.is_symlink():  # allowed: resolved once, and said so
            self.record["out_resolved"] = str(self.out.resolve())
            log.warning("--out %s is a link to %s: the run writes there", self.out,
                        self.out.resolve())
        for name in (self.RUN_JSON, "metrics.json", "results.csv", "targets.csv", *self.outputs):
            check_not_link(out / name)  # refused before any work, naming the link
        for sub in sorted(p for p in out.rglob("*") if p.is_symlink() and p.is_dir()):
            check_not_link(sub, what="a folder inside --out:")
        if self.resume:
            return self._prepare_resume()
        used = [n for n in (self.RUN_JSON, "metrics.json") if (out / n).is_file()]
        previous = _read_record(out / self.RUN_JSON)
        if used and not self.overwrite and _failed_before_writing(out, previous):
            log.info("%s: the previous run failed before writing anything; reused", out)
            self.record["replaced_failed_run"] = previous.get("started")
            self._remove_previous_outputs()
        elif used and not self.overwrite:
            raise ConfigError(
                f"--out {out}: already holds a run ({', '.join(used)})"
                f"{_owner_note(previous, out)}; "
                "give another folder or --overwrite to replace that run (its listed outputs "
                "are deleted first)"
            )
        elif used:
            _refuse_live_owner(out, previous)
            self._remove_previous_outputs()
        self._before = _snapshot(out)
        self.record["preexisting"] = sorted(self._before)
        self.record["started"] = _utc_now()
        self._open_journal()
        self._write()
        return self

    # -- the journal of outputs: each file the run writes, appended as it is written ------

    JOURNAL = ".labkit-journal"

    def _open_journal(self) -> None:
        (self.out / self.JOURNAL).unlink(missing_ok=True)
        self._written = set()
        self._start_journal()

    def _start_journal(self) -> None:
        self._previous_journal = set_journal(self._record_output)
        self._journaling = True

    def _record_output(self, path: Path) -> None:
        try:
            rel = Path(path).resolve().relative_to(self.out.resolve()).as_posix()
        except ValueError:  # written outside the folder: not the run folder's
            if self._previous_journal is not None:
                self._previous_journal(path)
            return
        if rel in self._written or rel == self.RUN_JSON:
            return
        self._written.add(rel)
        with open(self.out / self.JOURNAL, "a", encoding="utf-8") as fh:
            fh.write(rel + "\n")
            fh.flush()
            os.fsync(fh.fileno())

    def _previous_record(self) -> dict[str, Any]:
        """The ``run.json`` of the run to resume (refused when missing or unreadable)."""
        path = self.out / self.RUN_JSON
        if not path.is_file():
            raise ConfigError(
                f"--resume: {self.out} holds no run ({self.RUN_JSON} is missing), so there is "
                "nothing to continue; run without --resume (the same --out starts it)"
            )
        try:
            previous = json.loads(path.read_text())
            if not isinstance(previous, dict) or not isinstance(previous.get("config"), dict):
                raise ValueError("not a run record with a config")
        except (OSError, ValueError) as exc:
            raise ConfigError(
                f"--resume: {path} is unreadable ({exc}); cannot tell which run to continue. "
                "Fix: run again with --overwrite"
            ) from exc
        return previous

    def _prepare_resume(self) -> RunFolder:
        """Claim a folder whose run is to be continued (see the class)."""
        previous = self._previous_record()
        path = self.out / self.RUN_JSON
        mine = json.loads(json.dumps(self.record, default=str))
        for key in ("experiment", "seed"):
            if previous.get(key) != mine[key]:
                raise ConfigError(
                    f"--resume: {path} records {key} {previous.get(key)!r}, this run has "
                    f"{mine[key]!r}; resume with the run's own {key} (or --overwrite)"
                )
        old, new = previous["config"], mine["config"]
        diff = sorted(k for k in set(old) | set(new) if old.get(k, "<missing>") != new.get(k))
        if diff:
            shown = ", ".join(f"{k}: {old.get(k)!r} -> {new.get(k)!r}" for k in diff[:5])
            raise ConfigError(
                f"--resume: the config differs from the one {path} records ({shown}); resume "
                "with the same --quick / --set values (or --overwrite to start again)"
            )
        if previous.get("status") == "ok":
            raise ConfigError(
                f"--resume: the run in {self.out} finished (status ok); there is nothing to "
                "resume. Give another --out, or --overwrite to run it again"
            )
        kept = set(previous.get("preexisting") or [])
        self._before = {k: v for k, v in _snapshot(self.out).items() if k in kept}
        attempts = list(previous.get("attempts") or [])
        attempts.append({k: previous.get(k) for k in ("started", "finished", "status", "error")})
        self.record.update(
            preexisting=sorted(kept), attempts=attempts, started=_utc_now(), resumed=True
        )
        # the earlier attempt's files are this run's: its journal (killed) or its outputs
        earlier = _journal_entries(self.out / self.JOURNAL)
        earlier += [o["path"] for o in previous.get("outputs") or [] if "path" in o]
        self._written = set(earlier)
        self._start_journal()
        self._write()
        return self

    def _remove_previous_outputs(self) -> None:
        path = self.out / self.RUN_JSON
        if not path.is_file():
            return
        try:
            previous = json.loads(path.read_text())
            listed = [o["path"] for o in previous.get("outputs", [])]
            if previous.get("status") == "running":  # killed: its journal says what it wrote
                listed = _journal_entries(self.out / self.JOURNAL)
                listed += [  # and the temporary files it left under its own pid
                    rel for rel in _snapshot(self.out)
                    if is_temporary(Path(rel).name) and f".{previous.get('pid')}.tmp" in rel
                ]
        except (ValueError, TypeError, KeyError, AttributeError) as exc:
            raise ConfigError(
                f"{path}: unreadable ({exc}); cannot tell which files the previous run wrote: "
                "delete the folder's old outputs yourself, or give another --out"
            ) from exc
        root = self.out.resolve()
        for rel in listed:
            target = (self.out / rel).resolve()
            if root not in target.parents:  # never outside the folder
                continue
            target.unlink(missing_ok=True)

    def finish(self, error: BaseException | None = None) -> None:
        """Record the outcome, the end time and the files the run wrote."""
        self.record["status"] = "ok" if error is None else "failed"
        if error is not None:
            self.record["error"] = f"{type(error).__name__}: {error}"
        self.record["finished"] = _utc_now()
        if self._journaling:
            set_journal(self._previous_journal)
            self._journaling = False
        after = _snapshot(self.out)
        outputs, foreign = [], []
        for rel in sorted(after):
            if rel in (self.RUN_JSON, self.JOURNAL) or after[rel] == self._before.get(rel):
                continue
            path = self.out / rel
            entry = {"path": rel, "bytes": path.stat().st_size, "sha256": sha256(path)}
            # the run owns what it wrote (its journal), never a file someone else put there
            (outputs if rel in self._written else foreign).append(entry)
        self.record["outputs"] = outputs
        self.record["foreign"] = [e["path"] for e in foreign]
        self._write()
        (self.out / self.JOURNAL).unlink(missing_ok=True)

    def _write(self) -> None:
        text = json.dumps(self.record, indent=2, default=str) + "\n"
        atomic_write_text(self.out / self.RUN_JSON, text)

    def __enter__(self) -> RunFolder:
        return self.prepare()

    def __exit__(self, exc_type, exc, tb) -> None:
        self.finish(exc)


def run_experiment(
    name: str,
    out_dir: Path | str,
    *,
    quick: bool = False,
    seed: int = 0,
    overrides: dict[str, Any] | None = None,
    overwrite: bool = False,
    resume: bool = False,
    save_frames: bool | None = None,
    figures: bool = True,
) -> dict[str, Any]:
    """Run one experiment end to end into the run folder ``out_dir`` (:class:`RunFolder`):
    ``metrics.json`` and ``run.json``. The config and the folder are checked before any
    work; a folder holding a previous run is refused unless ``overwrite``.

    Parameters
    ----------
    resume
        Continue the killed or failed run in ``out_dir`` (:class:`RunFolder`); a scan
        (:data:`SCAN_EXPERIMENTS`) reads the frames it already took back from
        ``out_dir/frames`` instead of capturing them again, and on the simulated rig gives
        the metrics of an uninterrupted run.
    save_frames
        Keep a scan's raw frames in ``out_dir/frames`` (a capture session, one frame durable
        on disk before the next move); ``None``: on for the scans (so that any run can be
        resumed), which is the only place it means anything. Recorded in ``run.json``.
    figures
        False: a scan writes its metrics and tables but no figures, clouds or meshes (a
        sweep's cells, where only the numbers are kept; ``labkit run --no-figures``). The
        other experiments' figures are part of what they compute and are always written
        (False is refused for them). Recorded in ``run.json``.
    """
    out_dir = Path(out_dir)
    record = registry.get(name)
    func = record.load()
    options = _run_options(record, resume, save_frames, figures)
    config = load_config(name, overrides, quick=quick, seed=seed)
    folder = RunFolder(
        out_dir, name, config, overrides, int(seed), overwrite=overwrite, resume=resume
    )
    folder.record["save_frames"] = options.get("save_frames")
    folder.record["figures"] = options.get("figures", True)
    with folder:
        t0 = time.perf_counter()
        metrics = dict(func(config, out_dir, **options))
        metrics.setdefault("experiment", name)
        metrics.setdefault("quick", bool(quick))
        metrics.setdefault("seed", int(seed))
        metrics.setdefault("time_total_s", time.perf_counter() - t0)
        write_metrics(out_dir, metrics)
        write_targets(out_dir, name, metrics)
        if not (out_dir / "results.csv").is_file():  # an experiment without a study table
            write_table(metrics_rows(metrics), out_dir, "results")
    return metrics


def write_targets(out_dir: Path, name: str, metrics: dict[str, Any]) -> Path | None:
    """``out_dir/targets.csv``: the run's metrics against the ``[targets]`` of experiment
    ``name``'s TOML (:func:`labkit.results.check_targets`); None when it has none."""
    path = _config.config_path(name)
    targets = load_targets(name, _config.CONFIG_DIR) if path.is_file() else []
    if not targets:
        return None
    path = Path(out_dir) / "targets.csv"
    with atomic_path(path) as tmp:
        check_targets(metrics, targets).to_csv(tmp)
    return path


def _run_options(
    record: registry.Experiment, resume: bool, save_frames: bool | None, figures: bool = True
) -> dict[str, Any]:
    """The ``save_frames`` / ``resume`` / ``figures`` keywords of experiment ``record``'s
    function (scans only; another experiment given ``save_frames``, ``resume`` or
    ``figures=False`` is refused, naming it: it always writes its figures)."""
    name = record.name
    if not record.keeps_frames:
        if resume:
            raise ConfigError(
                f"--resume: experiment {name!r} keeps no frames to resume from; only the scans "
                f"({', '.join(SCAN_EXPERIMENTS)}) can be resumed. Run it again with --overwrite"
            )
        if save_frames:
            raise ConfigError(
                f"--save-frames: experiment {name!r} captures no frames; only the scans "
                f"({', '.join(SCAN_EXPERIMENTS)}) keep them. Drop --save-frames"
            )
        if not figures:
            raise ConfigError(
                f"--no-figures: experiment {name!r} writes its figures as part of what it "
                f"computes; only the scans ({', '.join(SCAN_EXPERIMENTS)}) leave theirs out. "
                "Drop --no-figures"
            )
        return {}
    if resume and save_frames is False:
        raise ConfigError(
            "--resume with --no-save-frames: a resumed scan appends its new frames to the "
            "run's capture session; drop --no-save-frames"
        )
    return {
        "save_frames": True if save_frames is None else bool(save_frames),
        "resume": resume,
        "figures": bool(figures),
    }
