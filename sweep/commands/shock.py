"""`sweep shock CONFIG [-o STORE] [--workers N] [--scheduler ADDRESS] [--overwrite] [-q]
[--yes] [--map FIG [--x DIM --y DIM]] [--point DIM=VALUE,... --polar FIG --history FIG]`."""

from __future__ import annotations

import argparse
from pathlib import Path

from . import Command, add_run_options, register_command, run_provenance


def arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("config", help="TOML config: its grid, law, model and [shock] settings")
    add_run_options(
        p, "store path (default outputs/<stem>.shock.zarr)",
        "run a search beyond limits.confirm_* anyway",
    )  # fmt: skip
    p.add_argument("--map", metavar="FIG", help="after the run: the store's map to this PNG")
    p.add_argument("--x", default="i0", help="the map's x dimension (default i0)")
    p.add_argument("--y", default="eta", help="the map's y dimension (default eta)")
    p.add_argument(
        "--point", metavar="DIM=VALUE,...",
        help="one point (no store): the search in the (v1, v2) plane for --polar, --history",
    )  # fmt: skip
    p.add_argument("--polar", metavar="FIG", help="with --point: fatal magnitude by direction")
    p.add_argument("--history", metavar="FIG", help="with --point: the fragile kick's history")


def _save(fig, path: str, option: str) -> None:
    from ..store import atomic_write
    from ..views.figpath import check_figure_path

    out = check_figure_path(path, option)
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(out, lambda tmp: fig.savefig(tmp, dpi=110, format=out.suffix.lstrip(".").lower()))
    print(f"wrote {out}")


def _one_point(args, cfg) -> int:
    import matplotlib
    import numpy as np

    matplotlib.use("Agg")
    import kernels as K

    from ..config import ConfigError
    from ..studies.shock_search import kicked_series, polar_search, settings
    from ..views.point import parse_point
    from ..views.shock import history_figure, polar_figure

    if not (args.polar or args.history):
        raise ConfigError("--point: give --polar FIG or --history FIG (what to draw)")
    K.configure_jax()
    point = parse_point(args.point, cfg)
    for note in point.notes:
        print(note)
    try:
        theta, br, step = polar_search(cfg, point.values)
    except ValueError as err:
        raise ConfigError(f"--point {args.point}: {err}") from None
    hi = br.hi[0]
    if br.broken.any():
        j = int(np.nanargmin(hi))
        print(
            f"fragile direction {np.rad2deg(theta[j]):.0f} deg in (v1, v2): "
            f"fails at {hi[j]:.4g}, survives {br.lo[0][j]:.4g} rad2 s-2"
        )
    else:
        print("no velocity kick up to shock.max breaks this point")
    if args.polar:
        title = f"{args.point}; kick at t = {step * cfg.model_dt:g} s"
        _save(polar_figure(theta, br, settings(cfg).max, title), args.polar, "--polar")
    if args.history:
        if not br.broken.any():
            raise ConfigError(f"--history: no velocity kick up to shock.max breaks {args.point}")
        j = int(np.nanargmin(hi))
        u = np.sqrt(2.0) * np.array([0.0, np.cos(theta[j]), 0.0, np.sin(theta[j])])
        cases = []
        for label, mag, color in (
            ("no kick", 0.0, "0.5"),
            (f"kick {br.lo[0][j]:.4g} rad$^2$ s$^{{-2}}$ (survives)", br.lo[0][j], "tab:blue"),
            (f"kick {hi[j]:.4g} rad$^2$ s$^{{-2}}$ (fails)", hi[j], "tab:red"),
        ):
            series = kicked_series(cfg, point.values, step, np.sqrt(mag) * u)
            series["t"] = np.arange(len(series["P"])) * cfg.simulate.save_dt
            cases.append((label, color, series))
        t_k = step * cfg.model_dt
        title = (
            f"fragile direction {np.rad2deg(theta[j]):.0f} deg in (v1, v2), kick at "
            f"t = {t_k:g} s; {args.point}"
        )
        sign = 1.0 if cfg.control.target == 1 else -1.0
        fig = history_figure(cases, t_k, cfg.success.s_hold, sign, title)
        _save(fig, args.history, "--history")
    return 0


def handle(args: argparse.Namespace) -> int:
    from ..config import load_config

    cfg = load_config(args.config, args.overrides)
    if args.point:
        return _one_point(args, cfg)
    from ..engine.execute import report_run
    from ..studies.shock import default_store, run_shock, summary

    store = Path(args.store) if args.store else default_store(args.config)
    command, invocation = run_provenance(args, "shock")
    report = run_shock(
        cfg, store, workers=args.workers, scheduler=args.scheduler, overwrite=args.overwrite,
        quiet=args.quiet, name=Path(args.config).name, yes=args.yes, command=command,
        invocation=invocation,
    )  # fmt: skip
    report_run(store, report)
    print(summary(store), end="")
    if args.map:
        import matplotlib

        matplotlib.use("Agg")
        import xarray as xr

        from ..views.shock import shock_map_figure

        _save(shock_map_figure(xr.open_zarr(store), args.x, args.y), args.map, "--map")
    return 0


register_command(
    Command(
        "shock",
        "the minimal fatal shock: how hard a kick each localized point survives",
        arguments,
        handle,
    )
)
