"""Benchmarks that write their own page: ``docs/benchmarks.md``, one section a benchmark.

Speed goals live in ``experiments/benchmarks/``: scripts that print ratios measured side by
side in one run. A benchmark's report is what it prints; :func:`report` captures it (the
script's output still reaches the terminal) and, when asked (``--record``), replaces that
benchmark's section of the page with it, under the date, the machine (:func:`machine`) and
the command line that gave it. Nothing on the page is typed in by hand, and a section is
only ever replaced by a later run of the same benchmark, so every figure there names the
run that measured it::

    with benchlog.report("bench_sim_frame", "One simulated frame", record=args.record):
        ...  # the benchmark, printing as before

A script's ``__main__`` block is ``raise SystemExit(benchlog.run_main(NAME, TITLE, main))``,
which takes ``--record`` off the command line before the script's own parser sees it.

A section lies between ``<!-- bench:NAME -->`` and ``<!-- /bench:NAME -->``; a benchmark
recorded for the first time is appended. The page is written atomically.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import io
import os
import platform
import re
import shlex
import sys
from collections.abc import Iterator
from pathlib import Path

from labkit.atomic import atomic_write_text
from labkit.errors import ConfigError

__all__ = ["PAGE", "clean_report", "machine", "record_section", "report", "run_main"]

#: the page the benchmarks write (``docs/benchmarks.md`` of the repository)
PAGE = Path(__file__).resolve().parents[2] / "docs" / "benchmarks.md"

_HEADER = """# Benchmarks

Written by the benchmarks in `experiments/benchmarks/` themselves: each section is the report
one script printed, under the date, the machine and the command that gave it. Rerun a script
with `--record` to replace its section. The 2-core machines these runs land on differ by about
2.4x in speed and move by 20 % between runs: compare the ratios a section measured side by
side, not absolute seconds across sections.
"""

_NAME = re.compile(r"^[A-Za-z0-9_.-]+$")
_ANSI = re.compile(r"\x1b\[[0-9;]*[A-Za-z]")
#: log lines of the libraries a benchmark calls (Open3D's buffer reallocations ...), not its report
_LIBRARY_LOG = re.compile(r"^\[(Open3D) (INFO|WARNING|DEBUG)\]")


def clean_report(text: str) -> str:
    """A benchmark's printed report as the page shows it: terminal colour codes removed and
    the libraries' own log lines (``[Open3D INFO] ...``) left out."""
    lines = (_ANSI.sub("", line) for line in text.splitlines())
    return "\n".join(line for line in lines if not _LIBRARY_LOG.match(line)) + "\n"


def machine() -> str:
    """This machine in one line: CPU model, cores, memory, GPU (when torch sees one), OS and
    Python, e.g. ``AMD EPYC 7B13, 2 cores, 23.5 GiB, no GPU, Linux 6.8, Python 3.11.7``."""
    cpu = platform.processor() or platform.machine()
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    parts = [cpu, f"{os.cpu_count()} cores"]
    with contextlib.suppress(OSError, ValueError, IndexError):
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal:"):
                parts.append(f"{int(line.split()[1]) / 2**20:.1f} GiB")
                break
    gpu = "no GPU"
    if "torch" in sys.modules:  # never imported here for the question alone
        torch = sys.modules["torch"]
        with contextlib.suppress(Exception):
            if torch.cuda.is_available():
                gpu = torch.cuda.get_device_name(0)
    parts += [gpu, f"{platform.system()} {platform.release().split('-')[0]}",
              f"Python {platform.python_version()}"]
    return ", ".join(parts)


def _section(name: str, title: str, text: str, command: str, when: str, where: str) -> str:
    body = text.rstrip("\n")
    return (
        f"<!-- bench:{name} -->\n## {title}\n\n"
        f"`{command}` on {when}, {where}:\n\n```text\n{body}\n```\n<!-- /bench:{name} -->\n"
    )


def record_section(
    name: str,
    title: str,
    text: str,
    *,
    command: str,
    page: Path | str | None = None,
    when: str | None = None,
    where: str | None = None,
) -> Path:
    """Replace (or append) benchmark ``name``'s section of ``page`` (default :data:`PAGE`)
    with ``text``, what the benchmark printed, under ``title``, the date ``when`` (default:
    now, UTC, to the minute), the machine ``where`` (default :func:`machine`) and
    ``command``. The other sections are kept byte for byte. Returns the page's path."""
    if not _NAME.match(name):
        raise ConfigError(f"benchmark name {name!r}: letters, digits, '_', '.', '-' only")
    if not text.strip():
        raise ConfigError(f"benchmark {name!r} printed nothing: there is no report to record")
    text = clean_report(text)
    page = Path(page) if page is not None else PAGE
    when = when or _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    new = _section(name, title, text, command, when, where or machine())
    old = page.read_text() if page.exists() else _HEADER
    pattern = re.compile(
        rf"<!-- bench:{re.escape(name)} -->\n.*?<!-- /bench:{re.escape(name)} -->\n?", re.S
    )
    if pattern.search(old):
        out = pattern.sub(lambda _m: new, old, count=1)
    else:
        out = old.rstrip("\n") + "\n\n" + new
    atomic_write_text(page, out)
    return page


class _Tee(io.TextIOBase):
    def __init__(self, stream):
        self.stream, self.buffer_ = stream, io.StringIO()

    def write(self, s: str) -> int:
        self.buffer_.write(s)
        return self.stream.write(s)

    def flush(self) -> None:
        self.stream.flush()


@contextlib.contextmanager
def report(
    name: str, title: str, *, record: bool = False, page: Path | str | None = None,
    argv: list[str] | None = None,
) -> Iterator[None]:
    """Capture what the block prints (it still reaches the terminal); with ``record`` True,
    and only when the block finished without an exception, write it as benchmark ``name``'s
    section of ``page`` (:func:`record_section`), the command being ``argv`` (default: this
    process's, ``--record`` left out)."""
    tee = _Tee(sys.stdout)
    with contextlib.redirect_stdout(tee):
        yield
    if record:
        args = [a for a in (argv if argv is not None else sys.argv) if a != "--record"]
        script = Path(args[0]) if args else Path(name)
        with contextlib.suppress(ValueError):
            script = script.resolve().relative_to(PAGE.parents[1])
        command = shlex.join(["python", str(script), *args[1:]])
        path = record_section(name, title, tee.buffer_.getvalue(), command=command, page=page)
        print(f"recorded in {path}")


def run_main(name, title: str, main, argv: list[str] | None = None):
    """A benchmark script's entry point: ``main()`` under :func:`report`, recorded when the
    command line (``argv``, default ``sys.argv``) holds ``--record``, which is taken off
    before ``main`` parses it. ``name`` may be a function of the remaining arguments (one
    section per input, e.g. per sequence). Returns what ``main`` returns."""
    args = list(sys.argv if argv is None else argv)
    record = "--record" in args[1:]
    if record:
        sys.argv[:] = [a for a in args if a != "--record"]
    rest = [a for a in args[1:] if a != "--record"]
    section = name(rest) if callable(name) else name
    with report(section, title, record=record, argv=args):
        return main()
