"""The `sweep` command line (SPEC section 5), built from the command registry.

Every subcommand is a ``sweep.commands.Command`` record registered by its own module of
``sweep.commands``; this module only builds the parser from them and maps the outcome to an
exit code: 0 done; 2 bad input (config or arguments: one line naming the key or argument, its
value and what is allowed; nothing written); 1 anything else, with a message.
"""

from __future__ import annotations

import argparse
import sys

import kernels

from .commands import load_commands
from .config import ConfigError
from .store import software_version


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # argparse's own errors: one line, exit 2
        self.exit(2, f"sweep: error: {message}\n")


def _add_set(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY.PATH=VALUE",
        help="override a config key, e.g. --set control.i0=0.5 (repeatable)",
    )


def build_parser() -> argparse.ArgumentParser:
    """build_parser() -> the `sweep` parser: one subparser per registered command; the
    parsed namespace holds the command's ``handler``."""
    parser = _Parser(prog="sweep", description="Basin maps of magnetic energy localization.")
    parser.add_argument("--version", action="version", version=f"%(prog)s {software_version()}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for cmd in load_commands().values():
        p = sub.add_parser(cmd.name, help=cmd.help)
        cmd.arguments(p)
        if cmd.overrides:
            _add_set(p)
        p.set_defaults(handler=cmd.handler)
    return parser


def main(argv: list[str] | None = None) -> int:
    """main(argv=None) -> exit code of `sweep ARGV...` (argparse errors exit 2 directly).

    Ctrl-C, SIGTERM and SIGHUP (``sweep.engine.interrupts``) print one line and exit 128 + the
    signal's number (130, 143, 129)."""
    from .engine.interrupts import exit_code, signals_as_interrupts

    args = build_parser().parse_args(argv)
    args.argv = list(sys.argv[1:] if argv is None else argv)  # for the outputs' provenance
    kernels.configure_jax()  # the entry point's process setup; imports no JAX
    try:
        with signals_as_interrupts():  # SIGTERM, SIGHUP: as Ctrl-C
            return int(args.handler(args) or 0)
    except ConfigError as err:
        print(f"sweep {args.command}: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as err:  # Ctrl-C, SIGTERM, SIGHUP: one line, 128 + signal
        message = getattr(err, "message", "") or "interrupted"
        print(f"sweep {args.command}: {message}", file=sys.stderr)
        return exit_code(err)
    except Exception as err:  # anything else: exit 1 with a message
        known = type(err).__name__ in ("ChunksFailed", "StoreFenced", "WorkersLost")
        what = str(err) if known else f"{type(err).__name__}: {err}"
        print(f"sweep {args.command}: failed: {what}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
