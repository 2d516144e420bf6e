"""`sweep run CONFIG [-o STORE] [--workers N] [--scheduler ADDRESS] [--overwrite] [-q] [--yes]`."""

from __future__ import annotations

import argparse
from pathlib import Path

from . import Command, register_command


def arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("config", help="TOML config")
    p.add_argument("-o", "--output", dest="store", help="store path (default outputs/<stem>.zarr)")
    p.add_argument("--workers", type=int, help="local dask worker processes (default run.workers)")
    p.add_argument("--scheduler", help="address of a running dask scheduler (tcp://host:port)")
    p.add_argument("--overwrite", action="store_true", help="replace a store of another config")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar (batch logs)")
    p.add_argument(
        "--yes", action="store_true", help="run a sweep beyond limits.confirm_* without asking"
    )


def handle(args: argparse.Namespace) -> int:
    from ..config import load_config
    from ..engine import default_store, report_run, run_sweep
    from ..provenance import command_line

    cfg = load_config(args.config, args.overrides)
    store = Path(args.store) if args.store else default_store(args.config)
    # recorded in the store: `sweep status` of a partial store prints it (with -o); paths
    # relative to the working directory where they lie inside it
    sets = [x for o in args.overrides for x in ("--set", o)]
    command = command_line(["run", str(args.config), *sets], (args.config,))
    argv = getattr(args, "argv", ["run", str(args.config), *sets])
    report = run_sweep(
        cfg,
        store,
        workers=args.workers,
        scheduler=args.scheduler,
        overwrite=args.overwrite,
        quiet=args.quiet,
        name=Path(args.config).name,
        yes=args.yes,
        command=command,
        invocation=command_line(argv, (args.config, args.store)),
    )
    return report_run(store, report)


register_command(
    Command("run", "run a sweep into a zarr store (resumes if partial)", arguments, handle)
)
