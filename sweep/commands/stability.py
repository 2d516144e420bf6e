"""`sweep stability CONFIG [--i-max A] [-o FIG]`: the type of the equilibrium over the
(i1, i2) plane from the eigenfrequencies (5) (the paper's Fig. 4)."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from . import Command, register_command


def arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("config", help="TOML config (its magnets and [model.params] are used)")
    p.add_argument(
        "--i-max",
        type=float,
        default=None,
        help="half width of both current axes, A (default 2.5 x the critical current)",
    )
    p.add_argument(
        "-o", "--output", dest="out", help="figure path (default outputs/<stem>.stability.png)"
    )
    p.add_argument(
        "--dpi", type=int, default=120, help="resolution of a raster figure (default 120)"
    )


def handle(args: argparse.Namespace) -> int:
    from ..config import ConfigError, load_config
    from ..store import atomic_write
    from ..views.figpath import check_figure_path

    cfg = load_config(args.config, args.overrides)
    if not 10 <= args.dpi <= 1200:
        raise ConfigError(f"--dpi {args.dpi}: allowed 10 to 1200")
    if args.i_max is not None and not (math.isfinite(args.i_max) and args.i_max > 0):
        raise ConfigError(f"--i-max {args.i_max!r}: must be a finite number > 0 (A)")
    stem = Path(args.config).stem
    out = check_figure_path(args.out or Path("outputs") / f"{stem}.stability.png", "-o")
    import kernels as K

    from ..engine.batch import rig_params
    from ..views.figures import stability_figure

    params = K.model_params(rig_params(cfg), cfg.model.friction_eps)
    fig = stability_figure(params, i_max=args.i_max, magnets=cfg.model.magnets)
    atomic_write(out, lambda tmp: fig.savefig(tmp, dpi=args.dpi))
    crit = {k: float(v) for k, v in K.critical_currents(params).items()}
    print(f"critical currents from (5), {cfg.model.magnets} magnets (A):")
    for k, v in crit.items():
        print(f"  {k:<17} {v:.5f}")
    print(f"wrote {out}")
    return 0


register_command(
    Command(
        "stability", "equilibrium type over the (i1, i2) plane from (5) (Fig. 4)", arguments, handle
    )
)
