"""`sweep plot STORE [--x DIM --y DIM] [--sel DIM=VALUE ...] [--var NAME] [--facet DIM]
[--no-compare] [--cost] [--title TEXT] [--dpi N] [-o FIG]`: basin maps and the control-cost
view of a store; what a map averages over and the values --sel took are in its title and
printed."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from . import Command, register_command


def arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("store")
    p.add_argument("--x", help="dimension on the x axis (default E0)")
    p.add_argument(
        "--y",
        help="dimension on the y axis (default the next one of several values; 'none': a 1-D "
        "profile along --x, with a 95 %% band for success_prob)",
    )
    p.add_argument(
        "--sel",
        action="append",
        default=[],
        metavar="DIM=VALUE",
        help="pick one value of another dimension (nearest; the value taken is printed and "
        "in the title); repeatable",
    )
    p.add_argument(
        "--var",
        help="variable to map (default success_prob in an uncertain sweep's store, else "
        "success; t_reach and E_reach are shaded inside the success region: the mean over "
        "successful points)",
    )
    p.add_argument("--facet", metavar="DIM", help="one panel per value of DIM, on one colour scale")
    p.add_argument(
        "--no-compare",
        dest="compare",
        action="store_false",
        help="no free-vs-controlled panels (drawn by default when the store holds i0 = 0 "
        "and i0 > 0 and i0 is neither an axis, a facet nor selected)",
    )
    p.add_argument(
        "--cost",
        action="store_true",
        help="success rate against mean coil Joule energy of the successful points, per "
        "gain setting (i0, eta, ...); --sel narrows the other dimensions",
    )
    p.add_argument("--title", help="a heading above the figure's own title")
    p.add_argument(
        "--dpi", type=float, default=120.0, help="resolution of a raster figure (default 120)"
    )
    p.add_argument("-o", "--output", dest="out", help="figure path (default next to the store)")


def handle(args: argparse.Namespace) -> int:
    import tomllib

    from ..config import ConfigError, apply_overrides, config_from_dict
    from ..store import atomic_write
    from ..store.dataset import open_store
    from ..views.cost import cost_figure, cost_table
    from ..views.figpath import check_figure_path
    from ..views.storefig import store_figure

    if not 10 <= args.dpi <= 1200:
        raise ConfigError(f"--dpi {args.dpi:g}: allowed: 10 <= dpi <= 1200 (dots per inch)")
    ds = open_store(args.store)
    if args.overrides:  # validated against the store's config; a computed store cannot change
        text = ds.attrs.get("config", "")
        config_from_dict(apply_overrides(tomllib.loads(text) if text else {}, args.overrides))
        print("note: --set has no effect on a computed store; the figure reads the store as is")
    if args.var is None:  # an uncertain sweep's store maps its success probability
        args.var = "success_prob" if "success_prob" in ds.data_vars else "success"
    store = Path(args.store)
    stem = store.name.removesuffix(".zarr")
    if args.cost:
        for flag in ("x", "y", "facet"):
            if getattr(args, flag):
                raise ConfigError(
                    f"--{flag} {getattr(args, flag)!r}: --cost draws no map; drop one"
                )
        out = check_figure_path(args.out or store.with_name(f"{stem}.cost.png"), "-o")
        fig = cost_figure(ds, cost_table(ds, args.sel))
        if args.title:
            fig.suptitle(args.title)
        kind, notes = "cost", []
    else:
        fig, kind, notes, m = store_figure(
            ds, x=args.x, y=args.y, sel=args.sel, var=args.var, facet=args.facet,
            compare=args.compare, title=args.title,
        )  # fmt: skip
        axes = m.x if m.y is None else f"{m.x}-{m.y}"
        by = f".by-{args.facet}" if args.facet else ""
        out = check_figure_path(args.out or store.with_name(f"{stem}.{m.var}.{axes}{by}.png"), "-o")
    for line in notes:
        print(f"sweep plot: {line}", file=sys.stderr)
    atomic_write(out, lambda tmp: fig.savefig(tmp, dpi=args.dpi))
    print(f"wrote {out} ({kind})")
    return 0


register_command(Command("plot", "basin maps and control cost from a store", arguments, handle))
