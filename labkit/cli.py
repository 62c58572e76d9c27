"""Command line: ``python -m labkit <command>``.

Commands
--------
reproduce [--quick] [--only NAME] [--jobs N] [--seeds N]
                                        execute every notebook into reports/ (--seeds: the
                                        studies over N seeds, with 95 % intervals)
run EXPERIMENT [--quick] [--out DIR] [--overwrite | --resume] [--seed N]
    [--save-frames | --no-save-frames] [--no-figures] [--set key=value ...]
                                        run one experiment into a run folder (metrics.json,
                                        run.json); --set values in TOML syntax, type-checked;
                                        scans keep their frames in DIR/frames, and --resume
                                        continues a killed scan from its last frame;
                                        --no-figures: a scan's numbers only
sweep EXPERIMENT --grid KEY=V1,V2 [--grid ...] --seeds 0-9 [--quick] [--out DIR]
      [--workers N | --scheduler tcp://HOST:8786] [--set key=value ...]
                                        every (grid point, seed) cell as one run on Dask
                                        distributed (--workers 0: in this process); writes
                                        results.csv, summary.csv (mean, std, 95 % bootstrap
                                        interval) and sweep.json; a rerun skips complete cells
intervals DIR [DIR ...] [--out FILE]    a sweep's experiment's targets against its intervals
headline [ROOT] [--readme FILE]         the notebooks' headline numbers over seeds (after
                                        reproduce --seeds 10) as a Markdown table
datasets                                where each named dataset was found
devices                                 list RealSense cameras and serial ports
train-depth [--member NAME] [--quick] [--model-dir DIR] [--set key=value ...]
                                        train the built-in monocular depth members
train-depth --from SOURCE [--format F] [--member NAME] [--steps N] [--stride N] [--model-dir DIR]
                                        fine-tune a member on your own RGB-D recording (its
                                        depth as supervision, the last frames held out)
reconstruct SOURCE [--format F] [--depth-scale S] [--intrinsics FILE] [--out DIR]
            [--overwrite] [--set key=value ...] [--quick] [--live]
                                        reconstruct a real RGB-D sequence (TUM, Redwood,
                                        3DMatch/7-Scenes frames, ICL-NUIM, capture, bag/db3)
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from labkit.atomic import atomic_path, atomic_write_text
from labkit.config import parse_value
from labkit.errors import ConfigError, LabkitError
from labkit.runner.experiment import run_experiment
from labkit.runner.reproduce import reproduce


def _cmd_reproduce(args: argparse.Namespace) -> int:
    results = reproduce(
        quick=args.quick, only=args.only, seed=args.seed, seeds=args.seeds, jobs=args.jobs
    )
    failed = [r for r in results if r.status == "failed"]
    skipped = [r.name for r in results if r.status == "skipped"]
    ran = len(results) - len(failed) - len(skipped)
    print(
        f"{ran} of {len(results)} notebooks ran, {len(failed)} failed, {len(skipped)} skipped"
        + (f" (they need real data: {', '.join(skipped)}; python -m labkit datasets)"
           if skipped else "")
        + "; reports in reports/"
    )
    return 1 if failed else 0


#: the README's markers around the table ``labkit headline --readme`` writes
HEADLINE_MARKERS = ("<!-- headline over seeds: begin -->", "<!-- headline over seeds: end -->")


def _cmd_headline(args: argparse.Namespace) -> int:
    from labkit.errors import ConfigError
    from labkit.runner.seed_studies import headline_markdown

    table = headline_markdown(args.root)
    if args.readme:
        path = Path(args.readme)
        text = path.read_text(encoding="utf-8")
        begin, end = HEADLINE_MARKERS
        if begin not in text or end not in text:
            raise ConfigError(f"{path}: no {begin} ... {end} markers to put the table between")
        head, rest = text.split(begin, 1)
        _, tail = rest.split(end, 1)
        atomic_write_text(path, f"{head}{begin}\n{table}{end}{tail}")
        print(f"wrote the table into {path}")
    print(table, end="")
    return 0


def _cmd_intervals(args: argparse.Namespace) -> int:
    from labkit.results import markdown_table
    from labkit.runner.sweep import target_intervals

    table = target_intervals(args.sweeps)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(args.out) as tmp:
            table.to_csv(tmp, index=False)
    print(markdown_table(table.set_index(["experiment", "target"]).drop(columns="source"), 2))
    return 0


def _overrides(items: list[str]) -> dict:
    overrides = {}
    for item in items:
        if "=" not in item:
            raise LabkitError(f"--set {item!r}: expected key=value")
        key, value = item.split("=", 1)
        overrides[key.strip()] = parse_value(value.strip())
    return overrides


def _cmd_run(args: argparse.Namespace) -> int:
    overrides = _overrides(args.set)
    out = Path(args.out or f"reports/runs/{args.experiment}")
    metrics = run_experiment(
        args.experiment,
        out,
        quick=args.quick,
        seed=args.seed,
        overrides=overrides,
        overwrite=args.overwrite,
        resume=args.resume,
        save_frames=args.save_frames,
        figures=args.figures,
    )
    width = max(len(k) for k in metrics)
    for key in sorted(metrics):
        value = metrics[key]
        print(
            f"{key:<{width}}  {value:.4g}"
            if isinstance(value, float)
            else f"{key:<{width}}  {value}"
        )
    print(f"wrote {out / 'metrics.json'} and {out / 'run.json'}")
    return 0


def _cmd_sweep(args: argparse.Namespace) -> int:
    from labkit.runner.sweep import parse_grid, run_sweep  # lazy: pulls pandas (CLI start-up)

    out = Path(args.out or f"reports/sweeps/{args.experiment}")
    result = run_sweep(
        args.experiment,
        parse_grid(args.grid),
        args.seeds,
        quick=args.quick,
        scheduler=args.scheduler,
        workers=args.workers,
        out_dir=out,
        overrides=_overrides(args.set),
        wait_workers_s=args.wait_workers,
    )
    counts = ", ".join(f"{result.count(s)} {s}" for s in ("ok", "skipped", "failed"))
    print(f"{len(result.outcomes)} cells: {counts}")
    for o in result.failed:
        print(f"  failed {o.cell.name}: {o.error}")
    print(f"wrote {out / 'results.csv'}, {out / 'summary.csv'} and {out / 'sweep.json'}")
    return 1 if result.failed else 0


def _cmd_datasets(args: argparse.Namespace) -> int:
    from labkit import datasets  # lazy: pulls numpy (CLI start-up)

    print("data roots: " + ", ".join(str(r) for r in datasets.data_roots()))
    for name, spec in datasets.DATASETS.items():
        folder = datasets.find(name)
        where = str(folder) if folder else f"missing (download: {spec.source})"
        print(f"{name:<18} {where}")
    return 0


def _cmd_devices(args: argparse.Namespace) -> int:
    from labkit.devices.listing import print_devices  # lazy: pulls numpy (CLI start-up)

    return print_devices()


def _cmd_train_depth(args: argparse.Namespace) -> int:
    if args.source is not None:
        from labkit.depth.finetune import finetune  # lazy: pulls torch (CLI start-up)

        name = args.member or "unet_s_256x192"
        out = Path(args.model_dir or f"reports/finetune/{Path(args.source).resolve().name}")
        finetune(args.source, out, member=name, steps=args.steps, format=args.format,
                 stride=args.stride or 1, overrides=_overrides(args.set))
        return 0
    if args.steps is not None or args.format is not None or args.stride is not None:
        raise ConfigError("train-depth: --steps, --format and --stride go with --from SOURCE "
                          "(a fine-tune); a full training takes steps from --set steps=N")
    from labkit.depth.train import main as train_main  # lazy: pulls numpy (CLI start-up)

    return train_main(
        member=args.member,
        quick=args.quick,
        model_dir=args.model_dir,
        overrides=_overrides(args.set),
    )


def _cmd_reconstruct(args: argparse.Namespace) -> int:
    from labkit.runner.reconstruct import run  # lazy: pulls numpy (CLI start-up)

    out = Path(args.out or f"reports/reconstruct/{Path(args.source).resolve().name}")
    metrics = run(
        args.source,
        out,
        format=args.format,
        depth_scale=args.depth_scale,
        intrinsics=args.intrinsics,
        quick=args.quick,
        overrides=_overrides(args.set),
        overwrite=args.overwrite,
        live=args.live,
    )
    keys = [
        "sequence_format", "frames", "keyframes", "loop_edges", "lost_frames", "mesh_vertices",
        "time_per_frame_s", "frames_per_second", "ate_rmse_m", "ate_max_m", "rpe_trans_m",
        "rpe_rot_deg", "odometry_ate_rmse_m", "loop_closure_kept", "peak_rss_mb",
    ]
    for key in keys:
        if key in metrics:
            value = metrics[key]
            print(f"{key:<20}  {value:.4g}" if isinstance(value, float) else f"{key:<20}  {value}")
    files = "trajectory.txt, mesh.ply, cloud.ply, trajectory.png, run.json"
    if args.live:
        files += ", live.png"
    print(f"wrote {out / 'metrics.json'}, {files}")
    return 0


def _add_sweep_parser(sub) -> None:
    """The ``sweep`` subcommand's arguments."""
    w = sub.add_parser("sweep", help="run an experiment over a grid of values and seeds")
    w.add_argument("experiment")
    w.add_argument(
        "--grid",
        action="append",
        default=[],
        metavar="KEY=V1,V2",
        help="a config key and its values (TOML syntax, comma-separated), repeatable; the "
        "cells are the product of the grids times the seeds",
    )
    w.add_argument("--seeds", default="0", help="seeds: a range 0-9 (inclusive) or 0,3,5")
    w.add_argument("--quick", action="store_true")
    w.add_argument("--out", help="output folder (default reports/sweeps/EXPERIMENT)")
    where = w.add_mutually_exclusive_group()
    where.add_argument(
        "--workers",
        type=int,
        help="worker processes of the local Dask cluster (default: one per core; 0: run the "
        "cells one after the other in this process)",
    )
    where.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="a running Dask scheduler, e.g. tcp://host:8786 (its workers must see --out at "
        "the same path)",
    )
    w.add_argument(
        "--wait-workers",
        type=float,
        default=30.0,
        metavar="S",
        help="with --scheduler: seconds to wait for its first worker before failing (30)",
    )
    w.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a fixed config value of every cell (TOML syntax), repeatable",
    )
    w.set_defaults(func=_cmd_sweep)


def _help_text(doc: str) -> str:
    """The module's docstring as plain text for ``--help``: without reST's double backquotes
    and section underlines."""
    lines = [ln for ln in doc.replace("``", "").splitlines() if set(ln.strip()) != {"-"}]
    return "\n".join(lines).replace("Commands\n", "Commands:\n", 1)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m labkit",
        description=_help_text(__doc__),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = p.add_subparsers(dest="command", required=True)
    _add_reproduce_parser(sub)
    _add_run_parser(sub)
    _add_sweep_parser(sub)
    _add_tool_parsers(sub)
    _add_reconstruct_parser(sub)
    return p


def _add_reproduce_parser(sub) -> None:
    r = sub.add_parser("reproduce", help="execute every notebook into reports/")
    r.add_argument("--quick", action="store_true", help="QUICK mode (small frames, few stops)")
    r.add_argument("--only", nargs="*", help="only notebooks whose name contains one of these")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument(
        "--seeds",
        type=int,
        default=None,
        help="the notebooks' studies over this many seeds from --seed, with 95 %% intervals "
        "(default: 2 in QUICK mode, 1 in full mode; make sweeps: 10)",
    )
    r.add_argument(
        "--jobs",
        type=int,
        default=None,
        help="notebooks executed at once (default: one per core, at most 2; "
        "1: each notebook alone, for the times they measure)",
    )
    r.set_defaults(func=_cmd_reproduce)


def _add_run_parser(sub) -> None:
    e = sub.add_parser("run", help="run one experiment and write metrics.json")
    e.add_argument("experiment")
    e.add_argument("--quick", action="store_true")
    e.add_argument("--out", help="output folder (default reports/runs/EXPERIMENT)")
    e.add_argument("--seed", type=int, default=0)
    e.add_argument(
        "--overwrite",
        action="store_true",
        help="reuse a folder holding a previous run (its listed outputs are deleted first)",
    )
    e.add_argument(
        "--resume",
        action="store_true",
        help="continue the killed or failed run in --out from its last completed view (the "
        "scans: saved frames are read back, not captured again); same experiment, --quick, "
        "--seed and --set as that run",
    )
    e.add_argument(
        "--save-frames",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="keep a scan's raw frames in DIR/frames, one durable frame at a time (default: on "
        "for the scans, which is what --resume reads back)",
    )
    e.add_argument(
        "--no-figures",
        dest="figures",
        action="store_false",
        help="a scan writes its metrics and tables but no figures, clouds or meshes (what a "
        "sweep's cell keeps; the numbers are the same)",
    )
    e.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a config value (TOML syntax), repeatable",
    )
    e.set_defaults(func=_cmd_run)


def _add_tool_parsers(sub) -> None:
    """datasets, devices, train-depth, intervals, headline."""
    d = sub.add_parser("datasets", help="where each named dataset was found")
    d.set_defaults(func=_cmd_datasets)
    v = sub.add_parser("devices", help="list RealSense cameras and serial ports")
    v.set_defaults(func=_cmd_devices)
    t = sub.add_parser("train-depth", help="train the built-in monocular depth members")
    t.add_argument("--member", help="one member (default: all three)")
    t.add_argument("--quick", action="store_true", help="tiny run, written to reports/cache")
    t.add_argument("--model-dir", help="output folder (default data/models; with --from: "
                   "reports/finetune/<recording>)")
    t.add_argument("--from", dest="source", metavar="SOURCE",
                   help="fine-tune on this RGB-D recording (any layout open_sequence reads)")
    t.add_argument("--format", help="with --from: the recording's layout (default: detected)")
    t.add_argument("--steps", type=int, help="with --from: fine-tuning steps (default 1000)")
    t.add_argument("--stride", type=int,
                   help="with --from: every N-th frame of the recording (default 1)")
    t.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a value of experiments/train_depth.toml (e.g. device=cuda), repeatable",
    )
    t.set_defaults(func=_cmd_train_depth)
    iv = sub.add_parser(
        "intervals", help="the experiments' targets against the 95 %% intervals of sweeps"
    )
    iv.add_argument("sweeps", nargs="+", help="sweep folders (labkit sweep --out)")
    iv.add_argument("--out", help="write the table as CSV here")
    iv.set_defaults(func=_cmd_intervals)
    hl = sub.add_parser(
        "headline", help="the notebooks' headline numbers over seeds as a Markdown table"
    )
    hl.add_argument(
        "root", nargs="?", default="reports/figures",
        help="the notebooks' figure folders (default reports/figures, after "
        "labkit reproduce --seeds 10)",
    )
    hl.add_argument("--readme", help="also put the table between the markers of this file")
    hl.set_defaults(func=_cmd_headline)


def _add_reconstruct_parser(sub) -> None:
    c = sub.add_parser("reconstruct", help="reconstruct a real RGB-D sequence")
    c.add_argument("source", help="a sequence folder (or a .bag/.db3 recording)")
    c.add_argument(
        "--format",
        default="auto",
        help="tum, redwood, frames, icl-nuim, capture, bag (default: recognised from the files)",
    )
    c.add_argument("--depth-scale", type=float, help="depth units per metre (format default)")
    c.add_argument("--intrinsics", help="calibration.npz, Open3D camera JSON or a 3x3 K file")
    c.add_argument("--out", help="output folder (default reports/reconstruct/<name>)")
    c.add_argument("--quick", action="store_true", help="the first few frames only")
    c.add_argument(
        "--overwrite",
        action="store_true",
        help="reuse a folder holding a previous run (its listed outputs are deleted first)",
    )
    c.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a reconstruction setting (TOML syntax), e.g. loop_closure=false; repeatable",
    )
    c.add_argument(
        "--live",
        action="store_true",
        help="show the model while it fuses: OUT/live.png rewritten up to 5 times a second",
    )
    c.set_defaults(func=_cmd_reconstruct)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except LabkitError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
