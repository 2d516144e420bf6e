"""The minimal fatal shock: the cost of one shock point against one plain sweep point.

    python benchmarks/bench_shock.py            # 36 successful points of configs/shock.toml
    python benchmarks/bench_shock.py --quick    # 8 points, 4 s horizon, kick at t_reach + 0.5

Both cases run in this process on the same points, drawn among those of configs/shock.toml's
grid whose own trajectory succeeds (the points a search kicks; configs/shock.toml: the default map's
model, law and 20 s horizon; 8 directions, 8 bisections): the plain case is
``evaluate_points`` (what `sweep run` integrates per point), the shock case
``sweep.studies.shock.search_points`` (the unkicked trajectory, then each direction at
shock.max and bisected, in dense batches of one program shape). Reported: trajectory-steps
(RK4 steps actually taken, early exit included) and wall time per point, each the best of
``--repeats`` after one warm-up call (compilation excluded), and their ratios; the plain case
also with the points tiled to a sweep chunk's width (about 4096 lanes), what a plain point
costs inside `sweep run`.
"""

from __future__ import annotations

import argparse
import time

import _harness as H
import numpy as np


def _points(cfg, n: int):
    """n points of the config's grid whose own trajectory succeeds (the points a search
    kicks), at random, with their grid indices."""
    from sweep.engine.batch import evaluate_points
    from sweep.engine.lanes import draw_index
    from sweep.store import Grid

    grid = Grid.from_config(cfg)
    ids = list(grid.chunk_ids())
    pts = {k: np.concatenate([grid.points(c)[k] for c in ids]) for k in grid.points(0)}
    index = np.concatenate([draw_index(grid, c) for c in ids])
    ok = np.flatnonzero(evaluate_points(cfg, pts, index=index)["success"])
    sel = np.sort(np.random.default_rng(1).choice(ok, min(n, len(ok)), replace=False))
    return {k: v[sel] for k, v in pts.items()}, index[sel]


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

    sets = ["integrator.t_end=4.0", 'shock.at="t_reach + 0.5"'] if args.quick else []
    cfg = load_config(H.ROOT / "configs" / "shock.toml", sets)
    points, index = _points(cfg, 8 if args.quick else args.points)
    n = len(index)

    def plain():
        out = evaluate_points(cfg, points, index=index)
        return int(np.rint(out["t_stop"] / cfg.model_dt).sum()), int(out["success"].sum())

    copies = max(1, 4096 // n)
    wide = {k: np.tile(v, copies) for k, v in points.items()}

    def plain_wide():  # the same points as lanes of a sweep chunk's width (about 4096)
        out = evaluate_points(cfg, wide, index=np.tile(index, copies))
        steps = int(np.rint(out["t_stop"] / cfg.model_dt).sum()) // copies
        return steps, int(out["success"].sum()) // copies

    def shock():
        found = search_points(cfg, points, index, pad_to=n)
        return found["steps"], found["success"]

    rows = {}
    cases = (  # (name, call, trajectories of the batch per point of the table)
        ("plain sweep point", plain, 1),
        (f"plain sweep point, {copies * n} lanes", plain_wide, copies),
        ("shock point", shock, 1),
    )
    for name, f, per in cases:
        f()  # compile
        best = np.inf
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            steps, ok = f()
            best = min(best, time.perf_counter() - t0)
        rows[name] = (steps / n, best / (n * per), ok)
    quick = " (--quick)" if args.quick else ""
    sh = cfg.shock
    print(
        f"{n} successful points of configs/shock.toml{quick}, {sh.directions} directions, "
        f"{sh.bisections} bisections, t_end {cfg.integrator.t_end} s"
    )
    print("| case | trajectory-steps per point | wall ms per point | steps/s |")
    print("| --- | --- | --- | --- |")
    for name, (steps, wall, _) in rows.items():
        print(f"| {name} | {steps:,.0f} | {1e3 * wall:.1f} | {steps / wall:.3g} |")
    (s0, w0, _), (_, w_wide, _), (s1, w1, _) = rows.values()
    print(
        f"ratio shock / plain: {s1 / s0:.1f} x the trajectory-steps, {w1 / w0:.1f} x the wall "
        f"of the same batch, {w1 / w_wide:.1f} x the wall of a point in a chunk-wide batch"
    )


if __name__ == "__main__":
    main()
