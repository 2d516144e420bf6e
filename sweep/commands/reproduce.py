"""`sweep reproduce [FIG ...] [-o DIR] [--t-end S] [--configs DIR]`: rerun the paper's
simulated figures (4, 5, 6, 7, 8, 10, 12, 13) and write DIR/report.md with the PNGs beside it."""

from __future__ import annotations

import argparse
import shlex
from pathlib import Path

from . import Command, register_command


def arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "figs",
        nargs="*",
        type=int,
        metavar="FIG",
        help="paper figure numbers (4 5 6 7 8 10 12 13; none: all)",
    )
    p.add_argument(
        "-o",
        "--output",
        dest="out",
        default="outputs/reproduce",
        help="report folder (default outputs/reproduce)",
    )
    p.add_argument(
        "--t-end",
        type=float,
        default=None,
        help="cap every case's horizon at this many seconds (quicker, for checks)",
    )
    p.add_argument(
        "--configs",
        default=None,
        help="folder of the paper-case configs (default the source tree's configs/)",
    )


def command_text(args: argparse.Namespace) -> str:
    """The command line that made the report, from the parsed arguments (for report.md)."""
    words = ["sweep", "reproduce", *map(str, args.figs), "-o", args.out]
    if args.t_end is not None:
        words += ["--t-end", f"{args.t_end:g}"]
    if args.configs:
        words += ["--configs", args.configs]
    return " ".join(shlex.quote(w) for w in words)


def handle(args: argparse.Namespace) -> int:
    from ..config import ConfigError

    if args.overrides:
        raise ConfigError(
            f"--set {args.overrides[0]!r}: reproduce runs the paper's own configs; use "
            "`sweep simulate CONFIG --set ...` to vary a case"
        )
    from ..views.reproduce import reproduce, write_report

    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"-o {str(out)!r} is a file; give a folder for the report")
    reports = reproduce(args.figs, out, t_end=args.t_end, configs=args.configs)
    path = write_report(reports, out, command=command_text(args), t_end=args.t_end)
    for rep in reports:
        flags = ["-" if r.agrees is None else ("yes" if r.agrees else "NO") for r in rep.rows]
        print(f"Fig. {rep.number:>2}: {len(rep.rows)} rows, agrees: {' '.join(flags)}")
    print(f"wrote {path}")
    return 0


register_command(
    Command(
        "reproduce",
        "rerun the paper's simulated figures and write a report (report.md + PNGs)",
        arguments,
        handle,
        overrides=True,
    )
)
