"""Averaged against full model on one grid: points per second and label agreement.

    python benchmarks/bench_averaged.py                     # the grid of configs/default.toml
    python benchmarks/bench_averaged.py --quick             # a 160-point grid, t_end = 4 s
    python benchmarks/bench_averaged.py CONFIG --set grid.i0=0.35

Runs `sweep run` end to end (2 local workers, store writes included, each run cold: the
workers' compilation cache in a fresh directory) on the same grid once per model
(`--set model.kind=...`), then compares the `success` maps. "Away from basin boundaries" means
points whose full-model label equals the labels of all their neighbours along E0, P0 and
Delta0 (Delta0 periodic). Also reports the float32 option on the averaged model, and the
kernels' own rates (``evaluate_points`` in a child pinned to one core, as a sweep worker runs
it; compile excluded, best of the repeats).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import _harness as H
import numpy as np

#: name -> --set overrides of each run
RUNS = {
    "full": ["model.kind='full'"],
    "averaged": ["model.kind='averaged'"],
    "averaged float32": ["model.kind='averaged'", "integrator.precision='float32'"],
}
QUICK = [
    "grid.E0={start = 5.0, stop = 40.0, num = 4}",
    "grid.P0={start = -0.9, stop = 0.9, num = 5}",
    "grid.Delta0={start = 0.0, stop = 6.283185307179586, num = 8, endpoint = false}",
    "grid.i0=0.35",
    "grid.eta=0.2",
    "integrator.t_end=4.0",
]


def interior(labels: np.ndarray, axes: tuple[int, ...], periodic: tuple[int, ...]) -> np.ndarray:
    """True where a label equals all its neighbours along ``axes``."""
    keep = np.ones(labels.shape, bool)
    for ax in axes:
        for shift in (1, -1):
            rolled = np.roll(labels, shift, axis=ax)
            same = rolled == labels
            if ax not in periodic:  # the rolled-in edge has no neighbour: ignore it
                edge = [slice(None)] * labels.ndim
                edge[ax] = 0 if shift == 1 else -1
                same[tuple(edge)] = True
            keep &= same
    return keep


def kernel_child(payload: dict) -> dict[str, float]:
    """Child side: points per second of ``evaluate_points`` alone on one pinned core, per run:
    the full model on a random subset of ``n_full`` grid points, the averaged model on all."""
    from sweep.engine.workers import pin_process

    pin_process(min(os.sched_getaffinity(0)))  # before JAX starts: a one-thread XLA pool
    from sweep.config import load_config
    from sweep.engine.batch import evaluate_points

    chunk = payload["chunk"]
    rates = {}
    for name, over in RUNS.items():
        cfg = load_config(payload["config"], [*payload["sets"], *over])
        coords = cfg.grid_coords()
        mesh = np.meshgrid(*coords.values(), indexing="ij")
        pts = {k: m.ravel() for k, m in zip(coords, mesh, strict=True)}
        if name == "full" and payload["n_full"] < len(pts["E0"]):
            rng = np.random.default_rng(0)
            idx = rng.choice(len(pts["E0"]), payload["n_full"], replace=False)
            pts = {k: v[idx] for k, v in pts.items()}
        evaluate_points(cfg, {k: v[:chunk] for k, v in pts.items()}, pad_to=chunk)  # compile
        best = np.inf
        for _ in range(payload["repeats"]):
            t0 = time.perf_counter()
            for start in range(0, len(pts["E0"]), chunk):
                part = {k: v[start : start + chunk] for k, v in pts.items()}
                evaluate_points(cfg, part, pad_to=chunk)
            best = min(best, time.perf_counter() - t0)
        rates[name] = len(pts["E0"]) / best
    return rates


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config", nargs="?", default="configs/default.toml")
    ap.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--n-full", type=int, help="full-model points of the kernel rate (8192)")
    args = H.parse_args(ap, argv, quick="a 160-point grid, t_end = 4 s", repeats=(3, 1))
    sets = (QUICK if args.quick else []) + args.sets
    config = H.ROOT / args.config if not os.path.isabs(args.config) else Path(args.config)
    wall, data = {}, {}
    with tempfile.TemporaryDirectory(prefix="magpend-averaged-") as tmp:
        for name, over in RUNS.items():
            tag = name.replace(" ", "_")
            sw = H.sweep_run(config, Path(tmp), tag=tag, sets=[*sets, *over])
            wall[name] = sw.wall
            data[name] = sw.dataset().load()
            print(f"  {name}: {sw.wall:.1f} s", flush=True)
    payload = dict(
        config=str(config),
        sets=sets,
        n_full=args.n_full or (256 if args.quick else 8192),
        repeats=args.repeats,
        chunk=256 if args.quick else 4096,
    )
    kernel = H.call("bench_averaged:kernel_child", payload).result
    full = data["full"]
    n = int(full["done"].size)
    labels = full["success"].values.astype(bool)
    dims = list(full["success"].dims)
    axes = tuple(dims.index(d) for d in ("E0", "P0", "Delta0"))
    away = interior(labels, axes, periodic=(dims.index("Delta0"),))
    lines = [
        f"Grid of `{config.name}`" + (f" with `{' '.join(sets)}`" if sets else "")
        + f" ({n:,} points), `sweep run` end to end with its default 2 local workers, store "
        "writes included, each run cold (the workers' compilation cache in a fresh directory). "
        f"Kernel rates: `evaluate_points` on one pinned core, chunks of {payload['chunk']}, "
        f"best of {payload['repeats']}, the full model on {min(payload['n_full'], n):,} of the "
        "points.",
        f"Away from basin boundaries: {away.mean():.1%} of the points (label equal to all "
        "neighbours along E0, P0, Delta0 in the full-model map).",
        "",
        "| model | `sweep run` wall (s) | points/s end to end | vs full | kernel points/s "
        "(1 core, warm) | vs full | agreement (all) | (away from boundaries) |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]  # fmt: skip
    for name in RUNS:
        lab = data[name]["success"].values.astype(bool)
        lines.append(
            f"| {name} | {wall[name]:.1f} | {n / wall[name]:,.0f} | "
            f"{wall['full'] / wall[name]:.1f}x | {kernel[name]:,.0f} | "
            f"{kernel[name] / kernel['full']:.1f}x | {np.mean(lab == labels):.2%} | "
            f"{np.mean((lab == labels)[away]):.2%} |"
        )
    H.publish(args, "Averaged vs full model", lines, script="bench_averaged.py")
    return 0


if __name__ == "__main__":
    sys.exit(main())
