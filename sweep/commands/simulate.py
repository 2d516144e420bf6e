"""`sweep simulate CONFIG [--point DIM=V,...] [-o OUT] [--png FIG] [--compare] [--overwrite]`
and `sweep simulate --from-store STORE --index I`: one trajectory, its metrics and a
time-history figure; --compare overlays the other model (averaged on full, or full on
averaged) of the same case."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from . import Command, register_command, warn_implausible

#: the formats of the trajectory dataset
OUT_SUFFIXES = (".nc", ".zarr")


def arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("config", nargs="?", help="TOML config (omit with --from-store)")
    p.add_argument(
        "--point",
        metavar="DIM=V,...",
        help="simulate this point of the config's grid with its gains, e.g. "
        "E0=30,P0=0.02,Delta0=1.57,i0=0.2,eta=0.5 (a dimension with one grid value may be "
        "left out)",
    )
    p.add_argument(
        "--from-store", metavar="STORE", help="simulate a point of a sweep store (its config)"
    )
    p.add_argument(
        "--index",
        metavar="I|DIM=K,...",
        help="with --from-store: the point number (C order over the store's dimensions) or "
        "0-based positions, e.g. E0=3,P0=5,Delta0=0,i0=5,eta=1",
    )
    p.add_argument(
        "-o",
        "--output",
        dest="out",
        help="dataset path, .nc or .zarr (default outputs/<stem>.traj.nc)",
    )
    p.add_argument("--png", help="time-history figure (default outputs/<stem>.traj.png)")
    p.add_argument(
        "--compare",
        action="store_true",
        help="also run the other model (the averaged one for a full-model config, and the "
        "other way round) and overlay it dashed on the figure; the dataset is the config's",
    )
    p.add_argument("--overwrite", action="store_true", help="replace existing outputs")


def _check_format(out: Path) -> None:
    from ..config import ConfigError

    if out.suffix.lower() not in OUT_SUFFIXES:
        raise ConfigError(
            f"-o {str(out)!r}: unknown dataset format {out.suffix or '(none)'!r}; allowed: "
            f"{', '.join(OUT_SUFFIXES)} (netCDF or zarr)"
        )


def _check_overwrite(out: Path, png: Path, overwrite: bool) -> None:
    """An existing output is replaced only with --overwrite (a folder at -o is for
    ``simulate.check_out``: only an earlier trajectory may be replaced there)."""
    from ..config import ConfigError

    if not overwrite:
        for option, path in (("-o", out), ("--png", png)):
            if (path.exists() or path.is_symlink()) and not (option == "-o" and path.is_dir()):
                raise ConfigError(
                    f"{option} {str(path)!r} exists; add --overwrite to replace it or give "
                    f"another path"
                )


def _resolve(args: argparse.Namespace):
    """(cfg, name for titles and default paths, Point or None) of the arguments."""
    from ..config import ConfigError, config_from_dict, read_config_data

    if args.from_store:
        from ..views.point import point_config, store_config_data, store_point

        if args.config is not None or args.point:
            raise ConfigError(
                "--from-store takes the store's config: give no CONFIG and no --point "
                "(select the point with --index)"
            )
        if args.index is None:
            raise ConfigError("--from-store needs --index I (a point number) or DIM=K,...")
        text, point = store_point(args.from_store, args.index)
        cfg = point_config(store_config_data(text, args.overrides), point)
        stem = Path(args.from_store).name.removesuffix(".zarr")
        return cfg, f"{stem}.point{point.index}", point
    if args.index is not None:
        raise ConfigError("--index selects a point of --from-store STORE; give --from-store")
    if args.config is None:
        raise ConfigError("CONFIG is missing: give a TOML config, or --from-store STORE")
    data = read_config_data(args.config, args.overrides)
    stem = Path(args.config).stem
    if args.point:
        from ..views.point import parse_point, point_config

        point = parse_point(args.point, config_from_dict(data))
        return point_config(data, point), stem, point
    return config_from_dict(data), stem, None


def _swept_gains_note(cfg) -> str | None:
    """A note when the grid sweeps a gain the trajectory takes from [control] instead."""
    import kernels as K

    from ..config import grid_values

    law = K.LAWS[cfg.control.law]
    entries = cfg.grid.entries()  # only what [grid] gives: a case in the angle form has none
    values = {k: grid_values(k, entries[k]) for k in law.gain_names if k in entries}
    swept = {k: v for k, v in values.items() if v.size > 1}
    if not swept:
        return None
    parts = ", ".join(f"{k} ({v.size} values)" for k, v in swept.items())
    fixed = ", ".join(f"control.{k} = {cfg.control.value(k)}" for k in swept)
    return (
        f"note: the grid sweeps {parts}; this trajectory uses {fixed} "
        "(simulate a grid point with --point DIM=VALUE,...)"
    )


def handle(args: argparse.Namespace) -> int:
    from ..config import MULTIFIDELITY, ConfigError, apply_overrides, config_from_dict
    from ..store import atomic_write, command_line
    from ..views.figpath import check_figure_path

    cfg, stem, point = _resolve(args)
    if not args.from_store:  # a store's config warned when it ran
        warn_implausible(cfg)
    if cfg.model.kind == MULTIFIDELITY:  # one trajectory: the model the sweep trusts most
        import kernels as K

        decider = cfg.model.kinds[-1]
        label = K.MODELS[cfg.model.form_of(decider)].label
        print(f"note: model.kind = 'multifidelity': simulating the {decider} model {label}")
        cfg = cfg.with_model(decider)
    out = Path(args.out) if args.out else Path("outputs") / f"{stem}.traj.nc"
    png = check_figure_path(args.png if args.png else Path("outputs") / f"{stem}.traj.png", "--png")
    _check_format(out)
    _check_overwrite(out, png, args.overwrite)
    # JAX and matplotlib only once the input is known good
    from ..views.simulate import (
        check_out,
        check_simulate,
        metrics_table,
        other_model_overrides,
        simulate,
        write_dataset,
    )

    other = None
    if args.compare:  # the same case (the point's, the store's) in the other model
        data = cfg.model_dump(mode="json", exclude_none=True)
        other = config_from_dict(apply_overrides(data, other_model_overrides(cfg)))

    check_simulate(cfg)
    if other is not None:
        check_simulate(other)
    check_out(out)  # a folder that is no trajectory is never replaced, not even --overwrite
    if out.is_dir() and not args.overwrite:
        raise ConfigError(
            f"-o {str(out)!r} exists; add --overwrite to replace it or give another path"
        )
    from ..engine.workers import enable_compile_cache

    enable_compile_cache()  # the workers' persistent cache: a repeated case compiles once
    from ..views.history import time_history_figure

    argv = getattr(args, "argv", ["simulate", str(args.config)])
    paths = (args.config, args.out, args.png, args.from_store)
    extra = {}
    if point is not None:
        extra["point"] = ", ".join(f"{k} = {v!r}" for k, v in point.values.items())
    if point is not None and point.index is not None:
        from ..store import relative_path

        extra |= {"sweep_store": relative_path(args.from_store), "sweep_index": point.index}
    ds = simulate(cfg, name=stem, invocation=command_line(argv, paths), extra_attrs=extra)
    cmp = simulate(other, name=stem) if other is not None else None
    fig = time_history_figure(ds, compare=cmp)  # before writing: a figure error leaves no files
    write_dataset(ds, out)
    atomic_write(png, lambda tmp: fig.savefig(tmp, dpi=120))
    notes = list(point.notes) if point is not None else []
    if point is None:
        note = _swept_gains_note(cfg)
        notes += [note] if note else []
    for note in notes:
        print(note)
    print(ds.attrs["title"])
    print(metrics_table(ds))
    if point is not None and point.stored:
        print(_compare_with_store(ds, point))
    if cmp is not None:
        print(f"compared with {cmp.attrs['title']}")
        print(metrics_table(cmp))
    print(f"wrote {out}")
    print(f"wrote {png}")
    sys.stdout.flush()
    return 0


def _compare_with_store(ds, point) -> str:
    """One line: the store's values at the point against this trajectory's."""
    import math

    import numpy as np

    names = [k for k in point.stored if k in ds and k != "done"]
    if int(point.stored.get("done", 1)) != 1:
        return f"store: point {point.index} is not computed yet (done = 0)"
    if "success_prob" in point.stored:  # an uncertain sweep: statistics over sampled rigs
        samples = ds.attrs.get("uncertainty", "")
        return (
            f"store: point {point.index} holds success_prob = "
            f"{float(np.asarray(point.stored['success_prob'])):.4g} over its sampled rigs; "
            f"this trajectory is the nominal rig ({samples})"
        )

    def same(a, b) -> bool:
        a, b = float(np.asarray(a)), float(np.asarray(b))
        return (math.isnan(a) and math.isnan(b)) or a == b

    differ = [k for k in names if not same(point.stored[k], ds[k].values)]
    if not differ:
        return f"store: point {point.index} holds the same {len(names)} metric values"
    shown = ", ".join(
        f"{k} {float(np.asarray(point.stored[k])):.6g} (store) vs {float(ds[k]):.6g}"
        for k in differ[:3]
    )
    return f"store: point {point.index} differs in {len(differ)} metrics: {shown}"


register_command(
    Command(
        "simulate",
        "one trajectory (of a config or a sweep point): time series, metrics and a figure",
        arguments,
        handle,
    )
)
