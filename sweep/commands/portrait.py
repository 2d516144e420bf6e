"""`sweep portrait CONFIG [--E VALUE] [--i1 VALUE] [--i2 VALUE] [--conservative] [-o FIG]`:
streamlines of the averaged model (17) in the (Delta, P) plane at frozen E and constant
currents, its stationary points found and classified (the paper's Fig. 6)."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from . import Command, register_command

#: Fig. 6's frozen excitation, rad^2/s^2
DEFAULT_E = 20.0


def arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("config", help="TOML config (its magnets and [model.params] are used)")
    p.add_argument(
        "--E",
        type=float,
        default=DEFAULT_E,
        help=f"frozen excitation, rad^2/s^2 (default {DEFAULT_E:g}, Fig. 6)",
    )
    p.add_argument(
        "--i1", type=float, default=0.0, help="constant current of coil 1, A (default 0)"
    )
    p.add_argument(
        "--i2", type=float, default=0.0, help="constant current of coil 2, A (default 0)"
    )
    p.add_argument(
        "--conservative",
        action="store_true",
        help="drop the dissipation (zeta1 = zeta2 = alpha = 0): centres instead of foci",
    )
    p.add_argument(
        "-o", "--output", dest="out", help="figure path (default outputs/<stem>.portrait.png)"
    )
    p.add_argument(
        "--dpi", type=int, default=120, help="resolution of a raster figure (default 120)"
    )


def check_values(args: argparse.Namespace) -> None:
    """ConfigError naming --E, --i1 or --i2 for a value that is not allowed."""
    from ..config import ConfigError

    if not (math.isfinite(args.E) and args.E > 0):
        raise ConfigError(
            f"--E {args.E!r}: the frozen excitation must be a finite number > 0 (rad^2/s^2)"
        )
    for name in ("i1", "i2"):
        v = getattr(args, name)
        if not math.isfinite(v):
            raise ConfigError(f"--{name} {v!r}: a current must be a finite number (A)")


def handle(args: argparse.Namespace) -> int:
    from ..config import ConfigError, load_config
    from ..store import atomic_write
    from ..views.figpath import check_figure_path

    cfg = load_config(args.config, args.overrides)
    if not 10 <= args.dpi <= 1200:
        raise ConfigError(f"--dpi {args.dpi}: allowed 10 to 1200")
    check_values(args)
    stem = Path(args.config).stem
    out = check_figure_path(args.out or Path("outputs") / f"{stem}.portrait.png", "-o")
    import kernels as K

    from ..engine.batch import rig_params
    from ..views.figures import Portrait, portrait_figure

    params = K.model_params(rig_params(cfg), cfg.model.friction_eps)
    pt = Portrait.compute(args.E, params, args.i1, args.i2, conservative=args.conservative)
    fig = portrait_figure(pt, magnets=cfg.model.magnets)
    atomic_write(out, lambda tmp: fig.savefig(tmp, dpi=args.dpi))
    print(
        f"(17) at E = {args.E:g} rad^2/s^2, i1 = {args.i1:g} A, i2 = {args.i2:g} A, "
        f"{cfg.model.magnets} magnets: {len(pt.points)} stationary points"
    )
    for q in pt.points:
        print(f"  Delta = {q.Delta:+.5f} rad  P = {q.P:+.5f}  {q.label}")
    print(f"wrote {out}")
    return 0


register_command(
    Command(
        "portrait", "phase portrait of (17) in the (Delta, P) plane (Fig. 6)", arguments, handle
    )
)
