"""`sweep jobscript CONFIG`: print the batch job script of the config's [cluster] (SLURM or
PBS) that `sweep run` would submit (sweep.engine.cluster)."""

from __future__ import annotations

import argparse

from . import Command, register_command


def arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("config", help="TOML config with a [cluster] table (kind slurm or pbs)")


def handle(args: argparse.Namespace) -> int:
    from ..engine.cluster import cli_jobscript

    return cli_jobscript(args)


register_command(
    Command("jobscript", "print the batch job script of a config's [cluster]", arguments, handle)
)
