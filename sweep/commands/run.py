"""`sweep run CONFIG [-o STORE] [--workers N] [--scheduler ADDRESS] [--overwrite] [-q] [--yes]
[--allow-mixed]`."""

from __future__ import annotations

import argparse
from pathlib import Path

from . import (
    Command,
    add_allow_mixed,
    add_run_options,
    register_command,
    run_provenance,
    warn_implausible,
)


def arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("config", help="TOML config")
    add_run_options(
        p, "store path (default outputs/<stem>.zarr)",
        "run a sweep beyond limits.confirm_* without asking",
    )  # fmt: skip
    add_allow_mixed(p)


def handle(args: argparse.Namespace) -> int:
    from ..config import load_config
    from ..engine.execute import report_run, run_sweep
    from ..engine.plan import default_store

    cfg = load_config(args.config, args.overrides)
    warn_implausible(cfg)
    store = Path(args.store) if args.store else default_store(args.config)
    command, invocation = run_provenance(args, "run")  # recorded in the store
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
        invocation=invocation,
        allow_mixed=args.allow_mixed,
    )
    return report_run(store, report)


register_command(
    Command("run", "run a sweep into a zarr store (resumes if partial)", arguments, handle)
)
