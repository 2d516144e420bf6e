"""RESULTS.md and the command line every benchmark script shares: ``append_section`` (a
section: title, command, CPU line, body, appended to the log), ``parse_args`` (--quick, --isa,
--results, --no-append and the size options), ``publish`` (print a section, append it)."""

from __future__ import annotations

import argparse
import datetime as _dt
import os
import re
import sys
from collections.abc import Sequence
from pathlib import Path

from harness_machine import Machine
from harness_procs import HERE, ISA_LIMITS, reexec_under

RESULTS = HERE / "RESULTS.md"

# -- RESULTS.md -------------------------------------------------------------------------------

NEW_RESULTS = """# Benchmark results

## Current summary

| target | CPU | measured | met | section |
| --- | --- | --- | --- | --- |

## Log

Sections appended by the benchmark scripts (`_harness.append_section`), never rewritten.
"""


def next_log_number(text: str) -> int:
    """The number of the next log section: one more than the highest ``### L<n>.`` heading."""
    nums = [int(n) for n in re.findall(r"^### L(\d+)\.", text, flags=re.M)]
    return max(nums, default=0) + 1


def command_line(script: str, argv: Sequence[str]) -> str:
    """The command as run, for a section: machine paths reduced to ``<scratch>/NAME``."""
    words = []
    for w in argv:
        if os.path.isabs(w):
            w = f"<scratch>/{Path(w).name}"
        words.append(f"'{w}'" if " " in w else w)
    return " ".join([f"python benchmarks/{script}", *words])


def append_section(
    title: str,
    body: str | Sequence[str],
    *,
    command: str,
    machine: Machine,
    path: Path | str = RESULTS,
) -> str:
    """Append ``### L<n>. TITLE, <UTC time>`` with the command, the CPU line and the body to the
    log of RESULTS.md (created with an empty summary if missing); returns the heading."""
    path = Path(path)
    if not path.exists():
        path.write_text(NEW_RESULTS)
    text = path.read_text()
    stamp = _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    heading = f"### L{next_log_number(text)}. {title}, {stamp}"
    body = body if isinstance(body, str) else "\n".join(body)
    section = f"{heading}\n\nCommand: `{command}`\n\nCPU: {machine.line()}.\n\n{body.strip()}\n"
    with path.open("a") as f:
        f.write(("\n" if text.endswith("\n") else "\n\n") + section)
    return heading


def add_common_args(ap: argparse.ArgumentParser, quick: str) -> argparse.ArgumentParser:
    """--quick (help text ``quick``: a smoke run, printed, never appended), --isa, --results,
    --no-append."""
    ap.add_argument("--quick", action="store_true", help=f"smoke run ({quick}); never appended")
    ap.add_argument(
        "--isa",
        type=str.upper,
        choices=sorted(ISA_LIMITS),
        help="run under this ISA limit (XLA --xla_cpu_max_isa, numba NUMBA_CPU_NAME/FEATURES)",
    )
    ap.add_argument("--results", default=str(RESULTS), help="the RESULTS.md to append to")
    ap.add_argument("--no-append", action="store_true", help="print only")
    return ap


#: size options: name -> (type, help)
SIZES = {
    "points": (int, "trajectories"),
    "t_end": (float, "horizon, s"),
    "repeats": (int, "timed repeats"),
}


def parse_args(
    ap: argparse.ArgumentParser, argv: Sequence[str] | None, *, quick: str, **sizes: tuple
) -> argparse.Namespace:
    """The common options (``add_common_args``) and the size options named in ``sizes``
    (points=(full, quick), t_end=..., repeats=...: --points, --t-end, --repeats, their
    defaults without and with --quick) added to ``ap``; argv (None: sys.argv[1:]) parsed and
    kept as ``args.argv``, the sizes resolved, the script restarted under --isa if given
    (``reexec_under``)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    add_common_args(ap, quick)
    for name, (full, small) in sizes.items():
        kind, what = SIZES[name]
        flag = "--" + name.replace("_", "-")
        ap.add_argument(flag, type=kind, help=f"{what} ({full:g}; {small:g} with --quick)")
    args = ap.parse_args(argv)
    args.argv = argv
    for name, (full, small) in sizes.items():
        if getattr(args, name) is None:
            setattr(args, name, small if args.quick else full)
    reexec_under(args.isa)
    return args


def publish(
    args: argparse.Namespace,
    title: str,
    body: str | Sequence[str],
    *,
    script: str,
    machine: Machine | None = None,
) -> None:
    """Print a section; append it to RESULTS.md unless --quick or --no-append (``args`` from
    ``parse_args``; the command line of the section is ``script`` with ``args.argv``)."""
    machine = machine or Machine.current()
    text = body if isinstance(body, str) else "\n".join(body)
    print(f"\n{title}\nCPU: {machine.line()}\n\n{text}")
    if args.quick or args.no_append:
        return
    heading = append_section(
        title, text, command=command_line(script, args.argv), machine=machine, path=args.results
    )
    print(f"\nappended to {args.results}: {heading}")
