"""`sweep simulate CONFIG [-o OUT] [--png FIG] [--compare]`: one trajectory, its metrics and a
time-history figure; --compare overlays the other model (averaged on full, or full on
averaged) of the same case."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from . import Command, register_command


def arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("config", help="TOML config")
    p.add_argument(
        "-o", "--output", dest="out", help="dataset path (default outputs/<stem>.traj.nc)"
    )
    p.add_argument("--png", help="time-history figure (default outputs/<stem>.traj.png)")
    p.add_argument(
        "--compare",
        action="store_true",
        help="also run the other model (the averaged one for a full-model config, and the "
        "other way round) and overlay it dashed on the figure; the dataset is the config's",
    )


def handle(args: argparse.Namespace) -> int:
    from .._shared import atomic_write, check_figure_path
    from ..config import load_config

    cfg = load_config(args.config, args.overrides)
    if cfg.model.kind == "multifidelity":  # one trajectory: the model the sweep trusts most
        print("note: model.kind = 'multifidelity': simulating the full model (6)-(7)")
        cfg = cfg.with_model("full")
    stem = Path(args.config).stem
    out = Path(args.out) if args.out else Path("outputs") / f"{stem}.traj.nc"
    png = check_figure_path(args.png if args.png else Path("outputs") / f"{stem}.traj.png", "--png")
    # JAX and matplotlib only once the input is known good
    from ..simulate import (
        check_out,
        check_simulate,
        metrics_table,
        other_model_overrides,
        simulate,
        write_dataset,
    )

    other = None
    if args.compare:
        other = load_config(args.config, [*args.overrides, *other_model_overrides(cfg)])

    check_simulate(cfg)
    if other is not None:
        check_simulate(other)
    check_out(out)
    from ..plots import time_history_figure

    ds = simulate(cfg, name=stem)
    cmp = simulate(other, name=stem) if other is not None else None
    fig = time_history_figure(ds, compare=cmp)  # before writing: a figure error leaves no files
    write_dataset(ds, out)
    atomic_write(png, lambda tmp: fig.savefig(tmp, dpi=120))
    print(ds.attrs["title"])
    print(metrics_table(ds))
    if cmp is not None:
        print(f"compared with {cmp.attrs['title']}")
        print(metrics_table(cmp))
    print(f"wrote {out}")
    print(f"wrote {png}")
    sys.stdout.flush()
    return 0


register_command(
    Command("simulate", "one trajectory: time series, metrics and a figure", arguments, handle)
)
