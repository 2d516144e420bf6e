"""Early exit that pays: cost of a sweep whose verdicts are mostly decided early.

    python benchmarks/bench_early_exit.py                 # 4096 points, t_end = 20 s
    python benchmarks/bench_early_exit.py --quick         # 128 points, t_end = 4 s
    python benchmarks/bench_early_exit.py --isa AVX2 --points 2048

Full model, small magnets, feedback_decay, RK4 dt = 1 ms, float64. Low initial energies (E0 in
[0.5, 3] rad^2/s^2) reach the energy floor within a few seconds. Three runs of the same points
in one process: no early exit (every trajectory to t_end), early exit without compaction (the
loop ends when the whole batch is decided), and early exit with compaction (still-active
trajectories gathered between segments); the metrics of all three must be identical.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

import _harness as H
import numpy as np

#: size option -> (default, with --quick)
SIZES = dict(points=(4096, 128), t_end=(20.0, 4.0), repeats=(3, 1))
QUICK = "128 points, t_end = 4 s, one repeat"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    args = H.parse_args(ap, argv, quick=QUICK, **SIZES)
    n, t_end, repeats = args.points, args.t_end, args.repeats
    early = t_end / 4  # "decided early": by a quarter of the horizon
    H.jax_process()
    import jax.numpy as jnp

    import kernels as K

    rng = np.random.default_rng(0)
    p = K.model_params(K.PRESETS["small"], 1e-3)
    E0 = rng.uniform(0.5, 3.0, n)
    y0 = K.state_from_epd(E0, rng.uniform(-0.9, 0.9, n), rng.uniform(0, 2 * np.pi, n), 0.0, p.Omega)
    g = K.Gains(i0=jnp.asarray(rng.uniform(0.02, 0.35, n)), eta=0.2)
    ctrl = K.Controller("feedback_decay")
    spec, inputs = K.Spec(K.FULL, ctrl, dt=1e-3, t_end=t_end), K.Inputs(p, g)
    variants = {
        "no early exit": dict(early_exit=False),
        "early exit, no compaction": dict(early_exit=True, min_bucket=10**9),
        "early exit + compaction": dict(early_exit=True),
    }
    times: dict[str, list[float]] = {k: [] for k in variants}
    results = {}
    for name, opts in variants.items():  # warm-up (compilation) outside the timings
        results[name] = K.integrate_metrics(spec, y0, inputs, schedule=K.Schedule(**opts))
    for _ in range(repeats):
        for name, opts in variants.items():
            t0 = time.perf_counter()
            K.integrate_metrics(spec, y0, inputs, schedule=K.Schedule(**opts))
            times[name].append(time.perf_counter() - t0)
    ref = results["no early exit"]
    for name, r in results.items():
        for k in ref:
            np.testing.assert_array_equal(r[k], ref[k], err_msg=f"{name}: {k}")
    t_stop = np.asarray(ref["t_stop"])
    decided = float(np.mean(t_stop <= early))
    ideal = float(t_stop.mean() / t_end)  # share of the work that decided trajectories need
    base = statistics.median(times["no early exit"])
    lines = [
        f"{n} points, full model, feedback_decay, dt = 1 ms, t_end = {t_end:g} s; median of "
        f"{repeats} repeats.",
        f"Verdicts decided by t = {early:g} s: {decided:.1%}; mean t_stop = {t_stop.mean():.2f} s, "
        f"so the ideal cost is {ideal:.1%} of the full horizon. Metrics identical in all runs.",
        "",
        "| variant | wall (s) | speed-up |",
        "| --- | --- | --- |",
    ]
    for name in variants:
        m = statistics.median(times[name])
        lines.append(f"| {name} | {m:.2f} | {base / m:.2f}x |")
    H.publish(args, "Early exit", lines, script="bench_early_exit.py")
    return 0


if __name__ == "__main__":
    sys.exit(main())
