"""`sweep plot STORE [--x DIM --y DIM] [--sel DIM=VALUE ...] [--var NAME] [--title TEXT]
[--dpi N] [-o FIG]`: a basin map; what it averages over and the values --sel took are in
its title and printed."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from . import Command, register_command


def arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("store")
    p.add_argument("--x", help="dimension on the x axis")
    p.add_argument("--y", help="dimension on the y axis")
    p.add_argument(
        "--sel",
        action="append",
        default=[],
        metavar="DIM=VALUE",
        help="pick one value of another dimension (nearest; the value taken is printed and "
        "in the title); repeatable",
    )
    p.add_argument("--var", default="success", help="variable to map (default success)")
    p.add_argument("--title", help="a heading above the map's own title")
    p.add_argument(
        "--dpi", type=float, default=120.0, help="resolution of a raster figure (default 120)"
    )
    p.add_argument("-o", "--output", dest="out", help="PNG path (default next to the store)")


def handle(args: argparse.Namespace) -> int:
    import tomllib

    from .._shared import atomic_write, check_figure_path
    from ..config import ConfigError, apply_overrides, config_from_dict
    from ..plots import basin_map, basin_map_figure, map_notes, open_store

    if not 10 <= args.dpi <= 1200:
        raise ConfigError(f"--dpi {args.dpi:g}: allowed: 10 <= dpi <= 1200 (dots per inch)")
    ds = open_store(args.store)
    if args.overrides:  # validated against the store's config; a computed store cannot change
        text = ds.attrs.get("config", "")
        config_from_dict(apply_overrides(tomllib.loads(text) if text else {}, args.overrides))
        print("note: --set has no effect on a computed store; the figure reads the store as is")
    m = basin_map(ds, x=args.x, y=args.y, sel=args.sel, var=args.var)
    store = Path(args.store)
    if args.out:
        out = Path(args.out)
    else:
        axes = m.x if m.y is None else f"{m.x}-{m.y}"
        out = store.with_name(f"{store.name.removesuffix('.zarr')}.{m.var}.{axes}.png")
    check_figure_path(out, "-o")
    fig = basin_map_figure(ds, m, title=args.title)
    for line in map_notes(ds, m):
        print(f"sweep plot: {line}", file=sys.stderr)
    atomic_write(out, lambda tmp: fig.savefig(tmp, dpi=args.dpi))
    print(f"wrote {out}")
    return 0


register_command(Command("plot", "basin-map figure from a store", arguments, handle))
