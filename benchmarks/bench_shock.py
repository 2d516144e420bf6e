"""The minimal fatal shock: the cost of one shock point against one plain sweep point.

    python benchmarks/bench_shock.py            # 36 points of configs/shock.toml's region
    python benchmarks/bench_shock.py --quick    # 8 points, 2 s horizon, printed

Both cases run in this process on the same points (configs/shock.toml: the default map's
model, law and 20 s horizon; 8 directions, 8 bisections): the plain case is
``evaluate_points`` (what `sweep run` integrates per point), the shock case
``sweep.studies.shock.search_points`` (the unkicked trajectory, then each direction at
shock.max and bisected, in dense batches of one program shape). Reported: trajectory-steps
(RK4 steps actually taken, early exit included) and wall time per point, each the best of
``--repeats`` after one warm-up call (compilation excluded), and their ratios.
"""

from __future__ import annotations

import argparse
import time

import _harness as H
import numpy as np


def _points(cfg, n: int):
    from sweep.store import Grid

    grid = Grid.from_config(cfg)
    pts = grid.points(0)
    rng = np.random.default_rng(1)
    all_pts = {k: np.concatenate([grid.points(c)[k] for c in grid.chunk_ids()]) for k in pts}
    sel = np.sort(rng.choice(len(all_pts["E0"]), n, replace=False))
    return {k: v[sel] for k, v in all_pts.items()}, sel.astype(np.uint32)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--points", type=int, default=36)
    ap.add_argument("--repeats", type=int, default=2)
    args = ap.parse_args()
    import kernels as K

    K.configure_jax()
    from sweep.config import load_config
    from sweep.engine.batch import evaluate_points
    from sweep.studies.shock import search_points

    sets = ["integrator.t_end=2.0"] if args.quick else []
    cfg = load_config(H.ROOT / "configs" / "shock.toml", sets)
    n = 8 if args.quick else args.points
    points, index = _points(cfg, n)

    def plain():
        out = evaluate_points(cfg, points, index=index)
        return int(np.rint(out["t_stop"] / cfg.model_dt).sum()), int(out["success"].sum())

    def shock():
        found = search_points(cfg, points, index, pad_to=n)
        return found["steps"], found["success"]

    rows = {}
    for name, f in (("plain sweep point", plain), ("shock point", shock)):
        f()  # compile
        best = np.inf
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            steps, ok = f()
            best = min(best, time.perf_counter() - t0)
        rows[name] = (steps / n, best / n, ok)
    print(f"{n} points of configs/shock.toml{' (--quick)' if args.quick else ''}, "
          f"{cfg.shock.directions} directions, {cfg.shock.bisections} bisections, "
          f"t_end {cfg.integrator.t_end} s; successful points: {rows['plain sweep point'][2]}")  # fmt: skip
    print("| case | trajectory-steps per point | wall ms per point | steps/s |")
    print("| --- | --- | --- | --- |")
    for name, (steps, wall, _) in rows.items():
        print(f"| {name} | {steps:,.0f} | {1e3 * wall:.1f} | {steps / wall:.3g} |")
    (s0, w0, _), (s1, w1, _) = rows.values()
    print(f"ratio shock / plain: {s1 / s0:.1f} x the trajectory-steps, {w1 / w0:.1f} x the wall")


if __name__ == "__main__":
    main()
