"""The `sweep` command line (SPEC section 5).

Exit codes: 0 done; 2 bad input (config or arguments: one line naming the key or argument,
its value and what is allowed; nothing written); 1 anything else, with a message.
Each subcommand lives in its own module and exposes ``cli_<name>(args) -> int``.
"""

from __future__ import annotations

import argparse
import sys

from .config import ConfigError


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
    parser = _Parser(prog="sweep", description="Basin maps of magnetic energy localization.")
    parser.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    p = sub.add_parser("run", help="run a sweep into a zarr store (resumes if partial)")
    p.add_argument("config", help="TOML config")
    p.add_argument("-o", "--output", dest="store", help="store path (default outputs/<stem>.zarr)")
    p.add_argument("--workers", type=int, help="local dask worker processes (default run.workers)")
    p.add_argument("--scheduler", help="address of a running dask scheduler (tcp://host:port)")
    p.add_argument("--overwrite", action="store_true", help="replace a store of another config")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar (batch logs)")
    _add_set(p)

    p = sub.add_parser("status", help="done/total points and chunks of a store, success summary")
    p.add_argument("store")
    _add_set(p)

    p = sub.add_parser("simulate", help="one trajectory: time series, metrics and a figure")
    p.add_argument("config", help="TOML config")
    p.add_argument(
        "-o", "--output", dest="out", help="dataset path (default outputs/<stem>.traj.nc)"
    )
    p.add_argument("--png", help="time-history figure (default outputs/<stem>.traj.png)")
    _add_set(p)

    p = sub.add_parser("plot", help="basin-map figure from a store")
    p.add_argument("store")
    p.add_argument("--x", help="dimension on the x axis")
    p.add_argument("--y", help="dimension on the y axis")
    p.add_argument(
        "--sel",
        action="append",
        default=[],
        metavar="DIM=VALUE",
        help="pick one value of another dimension (nearest); repeatable",
    )
    p.add_argument("--var", default="success", help="variable to map (default success)")
    p.add_argument("-o", "--output", dest="out", help="PNG path (default next to the store)")
    _add_set(p)
    return parser


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("magpend-sweep")
    except PackageNotFoundError:
        return "unknown"


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.command == "run":
            from .engine import cli_run as handler
        elif args.command == "status":
            from .engine import cli_status as handler
        elif args.command == "simulate":
            from .simulate import cli_simulate as handler
        else:
            from .plots import cli_plot as handler
        return int(handler(args) or 0)
    except ConfigError as err:
        print(f"sweep {args.command}: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"sweep {args.command}: interrupted", file=sys.stderr)
        return 130
    except Exception as err:  # anything else: exit 1 with a message
        print(f"sweep {args.command}: failed: {type(err).__name__}: {err}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
