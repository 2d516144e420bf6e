"""`sweep refine STORE --x DIM --y DIM [--levels K] [--sel DIM=VALUE ...] [--workers N]`."""

from __future__ import annotations

import argparse

from . import Command, add_worker_options, check_workers, register_command


def arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("store", help="a `sweep run` store (full or averaged model)")
    p.add_argument("--x", required=True, help="first dimension of the 2-D slice")
    p.add_argument("--y", required=True, help="second dimension of the 2-D slice")
    p.add_argument(
        "--levels", type=int, default=3, help="K: resolution 2^K times finer per dimension (3)"
    )
    p.add_argument(
        "--sel",
        action="append",
        default=[],
        metavar="DIM=VALUE",
        help="the value of another dimension with several values (nearest); repeatable",
    )
    add_worker_options(p)


def handle(args: argparse.Namespace) -> int:
    from ..config import ConfigError
    from ..trust.refine import run_refine

    if args.overrides:
        raise ConfigError("--set: refine computes with the store's own config; no --set")
    check_workers(args)
    report = run_refine(
        args.store,
        args.x,
        args.y,
        levels=args.levels,
        sel=args.sel,
        workers=args.workers,
        scheduler=args.scheduler,
    )
    print(f"sweep refine: {report.line()}")
    print(f'open it with: xarray.open_zarr("{args.store}", group="{report.group}")')
    return 0


register_command(
    Command(
        "refine",
        "refine the success boundary of a 2-D slice (quadtree) into the store",
        arguments,
        handle,
    )
)
