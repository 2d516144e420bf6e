"""The float32 option against float64: speed and agreement of the success labels.

    python benchmarks/bench_float32.py                 # 2048 points, t_end = 20 s
    python benchmarks/bench_float32.py --quick         # 64 points, t_end = 2 s

Both models, feedback_decay, small magnets, the same random points (E0 in [5, 40], P0 in
[-0.9, 0.9], Delta0 in [0, 2 pi), i0 in [0.02, 0.5], eta in {0.05, 0.2, 1}), one process,
compile excluded, best of the repeats.
"""

from __future__ import annotations

import argparse
import sys
import time

import _harness as H
import numpy as np

#: size option -> (default, with --quick)
SIZES = dict(points=(2048, 64), t_end=(20.0, 2.0), repeats=(3, 1))
QUICK = "64 points, t_end = 2 s, one repeat"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    args = H.parse_args(ap, argv, quick=QUICK, **SIZES)
    n, t_end, repeats = args.points, args.t_end, args.repeats
    H.jax_process()
    from sweep.config import config_from_dict
    from sweep.engine.batch import evaluate_points

    rng = np.random.default_rng(3)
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
            cfg = config_from_dict(
                {
                    "model": {"kind": kind},
                    "control": {"law": "feedback_decay"},
                    "integrator": {"precision": prec, "t_end": t_end},
                }
            )
            evaluate_points(cfg, {k: v[:8] for k, v in pts.items()}, pad_to=n)  # compile
            best[prec] = np.inf
            for _ in range(repeats):
                t0 = time.perf_counter()
                out[prec] = evaluate_points(cfg, pts)
                best[prec] = min(best[prec], time.perf_counter() - t0)
        agree = float(np.mean(out["float64"]["success"] == out["float32"]["success"]))
        rows.append(
            f"| {kind} | {best['float64']:.2f} | {best['float32']:.2f} | "
            f"{best['float64'] / best['float32']:.2f}x | {agree:.2%} |"
        )
    lines = [
        f"{n} random points, t_end = {t_end:g} s, one process, best of {repeats}.",
        "",
        "| model | float64 (s) | float32 (s) | speed-up | success agreement |",
        "| --- | --- | --- | --- | --- |",
        *rows,
    ]
    H.publish(args, "float32 against float64", lines, script="bench_float32.py")
    return 0


if __name__ == "__main__":
    sys.exit(main())
