"""`sweep compare CONFIG [-o STORE] [--workers N] [--scheduler ADDRESS] [--overwrite] [-q]
[--yes]`."""

from __future__ import annotations

import argparse
from pathlib import Path

from . import Command, add_run_options, register_command, run_provenance, warn_implausible


def arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("config", help="TOML config (its grid; model.kind is ignored: both run)")
    add_run_options(
        p, "store path (default outputs/<stem>.compare.zarr)",
        "run a comparison beyond limits.confirm_* anyway",
    )  # fmt: skip


def handle(args: argparse.Namespace) -> int:
    from ..config import load_config
    from ..engine.execute import report_run
    from ..trust.compare import default_store, run_compare, summary

    cfg = load_config(args.config, args.overrides)
    warn_implausible(cfg)
    store = Path(args.store) if args.store else default_store(args.config)
    command, invocation = run_provenance(args, "compare")  # recorded in the store
    report = run_compare(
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
    )
    report_run(store, report)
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
