"""Averaged against full model on one grid: points per second and label agreement.

Runs `sweep run` end to end (2 local workers, store writes included) twice on the same grid,
once per model (`--set model.kind=...`), then compares the `success` maps. "Away from basin
boundaries" means points whose full-model label equals the labels of all their neighbours
along E0, P0 and Delta0 (Delta0 periodic). Also reports the float32 option on the averaged
model. Prints a table and appends it to benchmarks/RESULTS.md.

Usage: python benchmarks/bench_averaged.py [CONFIG]   (default configs/default.toml)
"""

from __future__ import annotations

import datetime as dt
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import xarray as xr
from _report import machine, publish

ROOT = Path(__file__).resolve().parents[1]


def sweep(config: Path, store: Path, *sets: str) -> float:
    cmd = [sys.executable, "-m", "sweep.cli", "run", str(config), "-o", str(store), "-q"]
    for s in sets:
        cmd += ["--set", s]
    # the workers' compilation cache in the store's (fresh) directory: every run is cold
    env = dict(os.environ, MAGPEND_SWEEP_JAX_CACHE=str(store.parent / "jax_cache"))
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, cwd=ROOT, env=env)
    return time.perf_counter() - t0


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


def kernel_rates(config: Path, n_full: int = 8192, repeats: int = 3) -> dict[str, float]:
    """Points per second of ``evaluate_points`` alone on one core, as a sweep worker runs it
    (a child process pinned to one core; compile excluded, best of repeats): the full model
    on a random subset of the grid, the averaged model on all of it."""
    out = subprocess.run(
        [sys.executable, __file__, "--kernel-child", str(config), str(n_full), str(repeats)],
        check=True,
        capture_output=True,
        text=True,
        cwd=ROOT,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def _kernel_child(config: Path, n_full: int, repeats: int) -> dict[str, float]:
    sys.path.insert(0, str(ROOT))
    from sweep.tasks import pin_process

    pin_process(min(os.sched_getaffinity(0)))  # before JAX starts: a one-thread XLA pool
    from sweep.batch import evaluate_points
    from sweep.config import load_config

    rates = {}
    sets = {
        "full": ["model.kind='full'"],
        "averaged": ["model.kind='averaged'"],
        "averaged float32": ["model.kind='averaged'", "integrator.precision='float32'"],
    }
    for name, over in sets.items():
        cfg = load_config(config, over)
        coords = cfg.grid_coords()
        mesh = np.meshgrid(*coords.values(), indexing="ij")
        pts = {k: m.ravel() for k, m in zip(coords, mesh, strict=True)}
        if name == "full":
            idx = np.random.default_rng(0).choice(len(pts["E0"]), n_full, replace=False)
            pts = {k: v[idx] for k, v in pts.items()}
        evaluate_points(cfg, {k: v[:4096] for k, v in pts.items()})  # compile
        best = np.inf
        for _ in range(repeats):
            t0 = time.perf_counter()
            for start in range(0, len(pts["E0"]), 4096):
                chunk = {k: v[start : start + 4096] for k, v in pts.items()}
                evaluate_points(cfg, chunk, pad_to=4096)
            best = min(best, time.perf_counter() - t0)
        rates[name] = len(pts["E0"]) / best
    return rates


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "--kernel-child":
        rates = _kernel_child(Path(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4]))
        print(json.dumps(rates))
        return
    config = Path(sys.argv[1]) if len(sys.argv) > 1 else ROOT / "configs" / "default.toml"
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        runs = {
            "full": ("model.kind='full'",),
            "averaged": ("model.kind='averaged'",),
            "averaged float32": ("model.kind='averaged'", "integrator.precision='float32'"),
        }
        wall, data = {}, {}
        for name, sets in runs.items():
            store = tmp / f"{name.replace(' ', '_')}.zarr"
            wall[name] = sweep(config, store, *sets)
            data[name] = xr.open_zarr(store).load()
    full = data["full"]
    n = int(full["done"].size)
    labels = full["success"].values.astype(bool)
    dims = list(full["success"].dims)
    axes = tuple(dims.index(d) for d in ("E0", "P0", "Delta0"))
    away = interior(labels, axes, periodic=(dims.index("Delta0"),))
    lines = [
        f"### Averaged vs full model ({dt.date.today().isoformat()})",
        "",
        f"Machine: {machine()}. Grid of `{config.name}` ({n:,} points),"
        " `sweep run` end to end with its default 2 local workers, store writes included. "
        "Command: `python benchmarks/bench_averaged.py`.",
        f"Away from basin boundaries: {away.mean():.1%} of the points (label equal to all "
        "neighbours along E0, P0, Delta0 in the full-model map).",
        "",
        "| model | `sweep run` wall (s) | points/s end to end | vs full | kernel points/s "
        "(1 core, warm) | vs full | agreement (all) | (away from boundaries) |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    kernel = kernel_rates(config)
    for name in runs:
        lab = data[name]["success"].values.astype(bool)
        rate = n / wall[name]
        lines.append(
            f"| {name} | {wall[name]:.1f} | {rate:,.0f} | {wall['full'] / wall[name]:.1f}x | "
            f"{kernel[name]:,.0f} | {kernel[name] / kernel['full']:.1f}x | "
            f"{np.mean(lab == labels):.2%} | {np.mean((lab == labels)[away]):.2%} |"
        )
    publish(lines)


if __name__ == "__main__":
    main()
