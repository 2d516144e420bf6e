"""`sweep certify STORE [--fraction F] [--seed S] [--checkpoint-s S] [--workers N]
[--scheduler ADDRESS]`."""

from __future__ import annotations

import argparse

from . import Command, add_worker_options, check_workers, register_command


def _fraction(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number; allowed 0 < F <= 1") from None
    if not 0 < value <= 1:
        raise argparse.ArgumentTypeError(f"{text!r}: allowed 0 < F <= 1")
    return value


def arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("store", help="a `sweep run` store")
    p.add_argument(
        "--fraction", type=_fraction, help="check a seeded random fraction of the done points"
    )
    p.add_argument("--seed", type=int, default=0, help="seed of --fraction's choice (default 0)")
    p.add_argument(
        "--checkpoint-s", type=float, default=60.0, metavar="S",
        help="seconds between two saves of the points certified so far (default 60): the "
        "same command after a kill keeps them",
    )  # fmt: skip
    add_worker_options(p)


def handle(args: argparse.Namespace) -> int:
    import numpy as np

    from ..config import ConfigError
    from ..store import open_group
    from ..trust.certify import run_certify, summary

    if args.overrides:
        raise ConfigError("--set: certify recomputes a store with its own config; no --set")
    check_workers(args)
    report = run_certify(
        args.store,
        fraction=args.fraction,
        seed=args.seed,
        workers=args.workers,
        scheduler=args.scheduler,
        checkpoint_s=args.checkpoint_s,
    )
    g = open_group(args.store)
    dims = tuple(g["done"].metadata.dimension_names)
    coords = {d: np.asarray(g[d][...]) for d in dims}
    print(summary(report, dims, coords), end="")
    print(f"wrote `certified` and `t_reach_shift` into {args.store} ({report.wall_s:.1f} s)")
    return 0


register_command(
    Command(
        "certify",
        "recompute a store with dt/2 and friction_eps/2: which cells to trust",
        arguments,
        handle,
    )
)
