"""`sweep plot STORE [--x DIM --y DIM] [--sel DIM=VALUE ...] [--var NAME] [--facet DIM]
[--no-compare] [--cost] [--against STORE|DIM=VALUE] [--title TEXT] [--dpi N] [-o FIG]`: basin
maps, the control-cost view and the difference map of two stores (or two values of a swept
setting); what a map averages over and the values --sel took are in its title and printed."""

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
    p.add_argument(
        "--against",
        metavar="STORE|DIM=VALUE",
        help="the difference map A - B of success (or success_prob) against another store on "
        "the common grid, or against the value DIM=VALUE of a setting the store sweeps (pick "
        "A's value with --sel DIM=...); the title names both sides and gives the paired 95 %% "
        "interval, points lost and gained",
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
    explicit_var = args.var
    if args.var is None:  # an uncertain sweep's store maps its success probability
        args.var = "success_prob" if "success_prob" in ds.data_vars else "success"
    store = Path(args.store)
    stem = store.name.removesuffix(".zarr")
    auto = None  # a robustness figure's default: one panel per value of its swept gain
    if not args.cost and not args.facet and args.against is None:
        auto = args.facet = robust_facet(ds, args)
    if args.against is not None:
        from ..trust.against import comparisons
        from ..views.against import difference_figure

        for flag, given in (("cost", args.cost), ("facet", args.facet), ("var", explicit_var)):
            if given:
                raise ConfigError(
                    f"--{flag}: --against draws the difference of success (or success_prob); "
                    "drop one"
                )
        (comp,) = comparisons(args.store, args.against, args.sel, one=True)
        tag = Path(args.against).name.removesuffix(".zarr").replace("=", "")
        out = check_figure_path(args.out or store.with_name(f"{stem}.against-{tag}.png"), "-o")
        fig = difference_figure(comp, x=args.x, y=args.y, title=args.title)
        kind, notes = "difference map", []
    elif args.cost:
        for flag in ("x", "y", "facet"):
            if getattr(args, flag):
                raise ConfigError(
                    f"--{flag} {getattr(args, flag)!r}: --cost draws no map; drop one"
                )
        out = check_figure_path(args.out or store.with_name(f"{stem}.cost.png"), "-o")
        fig = cost_figure(ds, cost_table(ds, args.sel), heading=args.title)
        kind, notes = "cost", []
    else:
        fig, kind, notes, m = store_figure(
            ds, x=args.x, y=args.y, sel=args.sel, var=args.var, facet=args.facet,
            compare=args.compare, title=args.title,
        )  # fmt: skip
        axes = m.x if m.y is None else f"{m.x}-{m.y}"
        by = f".by-{args.facet}" if args.facet else ""
        out = check_figure_path(args.out or store.with_name(f"{stem}.{m.var}.{axes}{by}.png"), "-o")
        if auto:
            notes.insert(
                0,
                f"note: one panel per {auto} value: a robustness figure does not average "
                f"over controllers (pick one with --sel {auto}=VALUE)",
            )
    for line in [*partial_notes(ds, args.store), *notes]:
        print(f"sweep plot: {line}", file=sys.stderr)
    atomic_write(out, lambda tmp: fig.savefig(tmp, dpi=args.dpi))
    print(f"wrote {out} ({kind})")
    return 0


#: most panels a robustness figure gets by default (one per value of its swept gain)
MAX_AUTO_PANELS = 6


def robust_facet(ds, args) -> str | None:
    """The gain to facet a robustness figure by, when its default map would average over
    a gain the store sweeps (one panel per value: it never mixes controllers); None when
    it averages over none, or for a nominal store. ConfigError naming the --sel to add when
    more than one gain, or one of more than MAX_AUTO_PANELS values, would be averaged."""
    from ..config import ConfigError
    from ..views.maps import basin_map, mixed_gains

    if "success_prob" not in ds.data_vars:
        return None
    m = basin_map(ds, x=args.x, y=args.y, sel=args.sel, var=args.var)
    mixed = mixed_gains(ds, m)
    if not mixed:
        return None
    if len(mixed) == 1 and ds.sizes[mixed[0]] <= MAX_AUTO_PANELS:
        return mixed[0]
    units = {d: ds[d].attrs.get("units", "") for d in mixed}
    add = " ".join(f"--sel {d}={float(ds[d].values[-1]):g}" for d in mixed)
    sizes = ", ".join(f"{d} ({ds.sizes[d]} values{', ' + units[d] if units[d] else ''})"
                      for d in mixed)  # fmt: skip
    raise ConfigError(
        f"--var {m.var}: the map would average over the control gains {sizes}, mixing "
        f"different controllers in one robustness figure; pick one setting, e.g. {add}, or "
        f"--facet {mixed[0]} with --sel for the others"
    )


def partial_notes(ds, store: str) -> list[str]:
    """A line when the store is partial: the figure shows its done points only (not a
    "warning:", the word for what a map averages over)."""
    import numpy as np

    from ..engine.status import resume_command

    if "done" not in ds.variables:
        return []
    done = np.asarray(ds["done"].values) == 1
    if done.all():
        return []
    return [
        f"partial store: {int(done.sum()):,} of {done.size:,} points done "
        f"({100 * done.mean():.1f} %); the figure shows the done points only; complete it "
        f"with {resume_command(dict(ds.attrs), store)}"
    ]


register_command(Command("plot", "basin maps and control cost from a store", arguments, handle))
