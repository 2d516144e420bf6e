"""`sweep status STORE [--verify] [--entropy [--box N]] [--against STORE|DIM=VALUE [--sel
DIM=VALUE ...]]`: progress, fingerprint, model and law, metric summaries; with --verify every
done chunk of every variable read and checked (exit 1 on damage); with --entropy the basin
entropy of every slice; with --against the paired difference of success against another store
or another value of a swept setting (sweep.trust.against)."""

from __future__ import annotations

import argparse

from . import Command, register_command


def _box(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer; allowed N >= 2") from None
    if value < 2:
        raise argparse.ArgumentTypeError(f"{text!r}: a box needs N >= 2 cells per dimension")
    return value


def arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("store")
    p.add_argument(
        "--verify", action="store_true", help="read and check every done chunk; exit 1 on damage"
    )
    p.add_argument(
        "--entropy",
        action="store_true",
        help="basin entropy, boundary basin entropy and uncertainty exponent of `success` per "
        "slice over the last two dimensions (Daza et al. 2016)",
    )
    p.add_argument(
        "--box", type=_box, default=5, help="cells per box and dimension for --entropy (5)"
    )
    p.add_argument(
        "--against",
        metavar="STORE|DIM=VALUE",
        help="paired difference of success (or success_prob) against another store on the "
        "common grid, or against the value DIM=VALUE of a setting the store sweeps: shares, "
        "A - B with its paired 95 %% interval, points lost and gained (docs/ROBUSTNESS.md)",
    )
    p.add_argument(
        "--sel",
        action="append",
        default=[],
        metavar="DIM=VALUE",
        help="with --against: pick one value of a dimension (of either store; nearest)",
    )


def handle(args: argparse.Namespace) -> int:
    if args.against is not None:
        from ..trust.against import against_table, comparisons

        print(against_table(comparisons(args.store, args.against, args.sel)), end="")
        return 0
    if args.sel:
        from ..config import ConfigError

        raise ConfigError(f"--sel {args.sel[0]!r}: sweep status takes --sel only with --against")
    if args.verify:
        from ..engine.repair import cli_verify

        code = cli_verify(args)
    else:
        from ..engine.status import status_text

        print(status_text(args.store), end="")
        code = 0
    if args.entropy:
        from ..trust.entropy import entropy_table

        print()
        print(entropy_table(args.store, box=args.box), end="")
    return code


register_command(
    Command(
        "status", "done/total points and chunks of a store, metric summaries", arguments, handle
    )
)
