"""The CLI's commands as records: one module per command registers its name, arguments and
handler (``register_command``); ``sweep.cli`` builds the parser from the registry.

A command module imports nothing heavy at import time (no JAX, no matplotlib): ``sweep run``
and ``sweep --help`` load every command module, and the client of a sweep stays JAX-free;
the handler imports what it needs when it runs. Adding a command is adding a module here
(``load_commands`` imports every module of this package). May import: every package of sweep
(views, trust, studies, engine, store, config) and kernels; ``sweep.cli`` alone imports this one.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
from collections.abc import Callable
from dataclasses import dataclass

from kernels import Registry


@dataclass(frozen=True)
class Command:
    """One `sweep` subcommand.

    Parameters
    ----------
    name : str
        The subcommand (`sweep NAME ...`).
    help : str
        One line for `sweep --help`.
    arguments : callable
        ``arguments(parser)`` adds the command's arguments to its argparse parser.
    handler : callable
        ``handler(args) -> int``: the exit code (0 done). A ``ConfigError`` it raises exits
        2 with its one-line message, any other exception 1.
    overrides : bool
        Whether it takes the common ``--set KEY.PATH=VALUE`` overrides (as ``args.overrides``).
    """

    name: str
    help: str
    arguments: Callable[[argparse.ArgumentParser], None]
    handler: Callable[[argparse.Namespace], int]
    overrides: bool = True


#: every command by name
COMMANDS: Registry[Command] = Registry("command")


def register_command(command: Command, *, replace: bool = False) -> Command:
    """register_command(command, *, replace=False) -> command (a name may be taken once)."""
    return COMMANDS.register(command, replace=replace)


def add_worker_options(p: argparse.ArgumentParser) -> None:
    """--workers N and --scheduler ADDRESS: where a command that computes runs."""
    p.add_argument("--workers", type=int, help="local dask worker processes (default run.workers)")
    p.add_argument("--scheduler", help="address of a running dask scheduler (tcp://host:port)")


def add_run_options(p: argparse.ArgumentParser, store_help: str, yes_help: str) -> None:
    """The options of a command that runs a config into a store (`sweep run`, `sweep
    compare`): -o STORE, the worker options, --overwrite, -q, --yes."""
    p.add_argument("-o", "--output", dest="store", help=store_help)
    add_worker_options(p)
    p.add_argument("--overwrite", action="store_true", help="replace a store of another config")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar (batch logs)")
    p.add_argument("--yes", action="store_true", help=yes_help)


def add_allow_mixed(p: argparse.ArgumentParser) -> None:
    """--allow-mixed: resume a store in another numerical environment (sweep.engine.environment)."""
    p.add_argument(
        "--allow-mixed",
        action="store_true",
        help="resume a store computed in another numerical environment (jax, jaxlib, "
        "XLA_FLAGS, ISA, precision), or with workers of several; the store is marked mixed",
    )


def check_workers(args: argparse.Namespace) -> None:
    """ConfigError unless --workers is absent or >= 1."""
    from ..config import ConfigError

    if args.workers is not None and args.workers < 1:
        raise ConfigError(f"--workers = {args.workers}: must be >= 1")


def run_provenance(args: argparse.Namespace, command: str) -> tuple[str, str]:
    """run_provenance(args, command) -> (the command that resumes the store, without -o; the
    full command line), as `sweep status` and the store's ``history`` record them; paths
    relative to the working directory where they lie inside it."""
    from ..store import command_line

    sets = [x for o in args.overrides for x in ("--set", o)]
    resume = command_line([command, str(args.config), *sets], (args.config,))
    argv = getattr(args, "argv", [command, str(args.config), *sets])
    return resume, command_line(argv, (args.config, args.store))


def warn_implausible(cfg) -> None:
    """One line on stderr per key of cfg outside its typical range
    (``sweep.config.plausibility_warnings``): the run goes on."""
    import sys

    from ..config import plausibility_warnings

    for line in plausibility_warnings(cfg):
        print(f"sweep: warning: {line}", file=sys.stderr)


def load_commands() -> Registry[Command]:
    """load_commands() -> COMMANDS, after importing every module of this package."""
    for info in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
        importlib.import_module(f"{__name__}.{info.name}")
    return COMMANDS
