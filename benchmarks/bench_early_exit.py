"""Early exit that pays: cost of a sweep whose verdicts are mostly decided by t = 5 s of 20 s.

Full model, small magnets, feedback_decay, RK4 dt = 1 ms, t_end = 20 s, float64. Low initial
energies (E0 in [0.5, 3] rad^2/s^2) reach the energy floor within a few seconds. Three runs of
the same points in one process: no early exit (every trajectory to t_end), early exit without
compaction (the loop ends when the whole batch is decided), and early exit with compaction
(still-active trajectories gathered between segments). Prints a table and appends it to
benchmarks/RESULTS.md. Usage: python benchmarks/bench_early_exit.py [--points N] [--repeats R]
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import statistics
import time

import jax.numpy as jnp
import numpy as np
from _report import machine, publish

import kernels as K


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=4096)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    n = args.points
    p = K.model_params(K.PRESETS["small"], 1e-3)
    E0 = rng.uniform(0.5, 3.0, n)
    y0 = K.state_from_epd(E0, rng.uniform(-0.9, 0.9, n), rng.uniform(0, 2 * np.pi, n), 0.0, p.Omega)
    g = K.Gains(i0=jnp.asarray(rng.uniform(0.02, 0.35, n)), eta=0.2)
    ctrl = K.Controller("feedback_decay")
    kw = dict(dt=1e-3, t_end=20.0)
    variants = {
        "no early exit": dict(early_exit=False),
        "early exit, no compaction": dict(early_exit=True, min_bucket=10**9),
        "early exit + compaction": dict(early_exit=True),
    }
    times: dict[str, list[float]] = {k: [] for k in variants}
    results = {}
    for name, opts in variants.items():  # warm-up (compilation) outside the timings
        results[name] = K.integrate_metrics(K.FULL, ctrl, y0, p, g, **kw, **opts)
    for _ in range(args.repeats):
        for name, opts in variants.items():
            t0 = time.perf_counter()
            K.integrate_metrics(K.FULL, ctrl, y0, p, g, **kw, **opts)
            times[name].append(time.perf_counter() - t0)
    ref = results["no early exit"]
    for name, r in results.items():
        for k in K.METRIC_NAMES:
            np.testing.assert_array_equal(r[k], ref[k], err_msg=f"{name}: {k}")
    t_stop = ref["t_stop"]
    decided5 = float(np.mean(t_stop <= 5.0))
    ideal = float(t_stop.mean() / 20.0)  # share of the work that decided trajectories need
    base = statistics.median(times["no early exit"])
    lines = [
        f"### Early exit ({dt.date.today().isoformat()})",
        "",
        f"Machine: {machine()}, "
        f"XLA_FLAGS={os.environ.get('XLA_FLAGS', '(default)')}; {n} points, full model, "
        "feedback_decay, dt = 1 ms, t_end = 20 s; median of "
        f"{args.repeats} repeats. Command: `python benchmarks/bench_early_exit.py`.",
        f"Verdicts decided by t = 5 s: {decided5:.1%}; mean t_stop = {t_stop.mean():.2f} s, "
        f"so the ideal cost is {ideal:.1%} of the full horizon. Metrics identical in all runs.",
        "",
        "| variant | wall (s) | speed-up |",
        "| --- | --- | --- |",
    ]
    for name in variants:
        m = statistics.median(times[name])
        lines.append(f"| {name} | {m:.2f} | {base / m:.2f}x |")
    publish(lines)


if __name__ == "__main__":
    main()
