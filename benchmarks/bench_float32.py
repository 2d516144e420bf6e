"""The float32 option against float64: speed and agreement of the success labels.

Both models, feedback_decay, small magnets, t_end = 20 s, the same random points (E0 in
[5, 40], P0 in [-0.9, 0.9], Delta0 in [0, 2 pi), i0 in [0.02, 0.5], eta in {0.05, 0.2, 1}),
one process, compile excluded, best of the repeats. Appends a table to benchmarks/RESULTS.md.
Usage: python benchmarks/bench_float32.py [--points N] [--repeats R]
"""

from __future__ import annotations

import argparse
import datetime as dt
import time

import numpy as np
from _report import machine, publish

from sweep.batch import evaluate_points
from sweep.config import Config


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=2048)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    rng = np.random.default_rng(3)
    n = args.points
    pts = {
        "E0": rng.uniform(5, 40, n),
        "P0": rng.uniform(-0.9, 0.9, n),
        "Delta0": rng.uniform(0, 2 * np.pi, n),
        "i0": rng.uniform(0.02, 0.5, n),
        "eta": rng.choice([0.05, 0.2, 1.0], n),
    }
    rows = []
    for kind in ("full", "averaged"):
        out, best = {}, {}
        for prec in ("float64", "float32"):
            cfg = Config.model_validate(
                {
                    "model": {"kind": kind},
                    "control": {"law": "feedback_decay"},
                    "integrator": {"precision": prec},
                }
            )
            evaluate_points(cfg, {k: v[:8] for k, v in pts.items()}, pad_to=n)  # compile
            best[prec] = np.inf
            for _ in range(args.repeats):
                t0 = time.perf_counter()
                out[prec] = evaluate_points(cfg, pts)
                best[prec] = min(best[prec], time.perf_counter() - t0)
        agree = float(np.mean(out["float64"]["success"] == out["float32"]["success"]))
        rows.append(
            f"| {kind} | {best['float64']:.2f} | {best['float32']:.2f} | "
            f"{best['float64'] / best['float32']:.2f}x | {agree:.2%} |"
        )
    lines = [
        f"### float32 against float64 ({dt.date.today().isoformat()})",
        "",
        f"Machine: {machine()}; {n} random points, one process, best of "
        f"{args.repeats}. Command: `python benchmarks/bench_float32.py`.",
        "",
        "| model | float64 (s) | float32 (s) | speed-up | success agreement |",
        "| --- | --- | --- | --- | --- |",
        *rows,
    ]
    publish(lines)


if __name__ == "__main__":
    main()
