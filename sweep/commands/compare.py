"""`sweep compare CONFIG [-o STORE] [--workers N] [--scheduler ADDRESS] [--overwrite] [-q]`."""

from __future__ import annotations

import argparse
from pathlib import Path

from . import Command, register_command


def arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("config", help="TOML config (its grid; model.kind is ignored: both run)")
    p.add_argument(
        "-o", "--output", dest="store", help="store path (default outputs/<stem>.compare.zarr)"
    )
    p.add_argument("--workers", type=int, help="local dask worker processes (default run.workers)")
    p.add_argument("--scheduler", help="address of a running dask scheduler (tcp://host:port)")
    p.add_argument("--overwrite", action="store_true", help="replace a store of another config")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar (batch logs)")


def handle(args: argparse.Namespace) -> int:
    from ..compare import default_store, run_compare, summary
    from ..config import load_config

    cfg = load_config(args.config, args.overrides)
    workers = args.workers if args.workers is not None else cfg.run.workers
    store = Path(args.store) if args.store else default_store(args.config)
    report = run_compare(
        cfg,
        store,
        workers=workers,
        scheduler=args.scheduler,
        overwrite=args.overwrite,
        quiet=args.quiet,
        name=Path(args.config).name,
    )
    if report.computed:
        print(
            f"sweep compare: computed {report.chunks_computed} chunks "
            f"({report.points_computed:,} points, both models) in {report.wall_s:.1f} s"
        )
    else:
        print(f"sweep compare: {store} is complete; nothing to compute")
    print(summary(store), end="")
    return 0


register_command(
    Command(
        "compare",
        "full and averaged model on the same grid: where averaging fails",
        arguments,
        handle,
    )
)
