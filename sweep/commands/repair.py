"""`sweep repair STORE [--config CONFIG] [--workers N] [--scheduler ADDRESS] [-q]
[--allow-mixed]`: restore a store's damaged documents and coordinates, then recompute exactly
its damaged and missing chunks with its own config (sweep.engine.repair)."""

from __future__ import annotations

import argparse

from . import Command, add_allow_mixed, add_worker_options, register_command


def arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("store")
    p.add_argument(
        "--config",
        help="the config the store was made with: rebuilds its documents and coordinates "
        "when neither its manifest nor its root can",
    )
    add_worker_options(p)
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar (batch logs)")
    add_allow_mixed(p)


def handle(args: argparse.Namespace) -> int:
    from ..engine.repair import cli_repair

    return cli_repair(args)


register_command(
    Command("repair", "recompute a store's damaged or missing chunks", arguments, handle)
)
