"""`sweep run CONFIG [-o STORE] [--workers N] [--scheduler ADDRESS] [--overwrite] [-q]`."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from . import Command, register_command


def arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("config", help="TOML config")
    p.add_argument("-o", "--output", dest="store", help="store path (default outputs/<stem>.zarr)")
    p.add_argument("--workers", type=int, help="local dask worker processes (default run.workers)")
    p.add_argument("--scheduler", help="address of a running dask scheduler (tcp://host:port)")
    p.add_argument("--overwrite", action="store_true", help="replace a store of another config")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar (batch logs)")


def handle(args: argparse.Namespace) -> int:
    import numpy as np

    from ..config import load_config
    from ..engine import _log, default_store, run_sweep
    from ..store import read_done

    cfg = load_config(args.config, args.overrides)
    workers = args.workers if args.workers is not None else cfg.run.workers
    store = Path(args.store) if args.store else default_store(args.config)
    report = run_sweep(
        cfg,
        store,
        workers=workers,
        scheduler=args.scheduler,
        overwrite=args.overwrite,
        quiet=args.quiet,
        name=Path(args.config).name,
    )
    if not report.computed and report.full_pass is None:
        _log(
            f"sweep run: {store} is complete ({report.n_points:,} points, {report.n_chunks} "
            "chunks); nothing to do"
        )
    else:
        n_done = int(np.count_nonzero(read_done(store)))
        if report.computed:
            rate = report.steps / report.compute_wall_s if report.compute_wall_s else math.nan
            succ = sum(s["success"] for s in report.computed)
            _log(
                f"sweep run: computed {report.chunks_computed} chunks "
                f"({report.points_computed:,} points, {report.steps:.3e} trajectory-steps) in "
                f"{report.wall_s:.1f} s ({rate:.3e} steps/s); success "
                f"{100 * succ / report.points_computed:.1f} % of them"
            )
        if report.full_pass is not None:
            _log(f"sweep run: {report.full_pass.line()}")
        _log(f"sweep run: store {store}: {n_done:,} of {report.n_points:,} points done")
    _log(f'open it with: xarray.open_zarr("{store}")')
    return 0


register_command(
    Command("run", "run a sweep into a zarr store (resumes if partial)", arguments, handle)
)
