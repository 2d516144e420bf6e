"""`sweep repair STORE [--workers N] [--scheduler ADDRESS] [-q]`: recompute exactly the
damaged and missing chunks of a store with its own config (sweep.repair)."""

from __future__ import annotations

import argparse

from . import Command, register_command


def arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("store")
    p.add_argument("--workers", type=int, help="local dask worker processes (default run.workers)")
    p.add_argument("--scheduler", help="address of a running dask scheduler (tcp://host:port)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar (batch logs)")


def handle(args: argparse.Namespace) -> int:
    from ..repair import cli_repair

    return cli_repair(args)


register_command(
    Command("repair", "recompute a store's damaged or missing chunks", arguments, handle)
)
