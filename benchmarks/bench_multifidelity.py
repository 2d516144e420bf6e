"""Multi-fidelity sweeps (coarse and averaged screens) against the full model on one grid:
wall time and `success` agreement.

    python benchmarks/bench_multifidelity.py                  # the grid of configs/default.toml
    python benchmarks/bench_multifidelity.py --quick          # a 480-point grid, t_end = 6 s
    python benchmarks/bench_multifidelity.py CONFIG --set grid.i0=0.35

SPEC section 7: the multi-fidelity sweep with the coarse screen gives the dt = 1 ms full map's
`success` on at least 99.5 % of the points at no more than a third of its wall time warm (0.4
cold), and is no worse than that map against a dt = 0.5 ms map by more than 0.1 point. Every
row is `sweep run` end to end (2 local workers, store writes included) in child processes of
this one run, each cold (the workers' compilation cache in a fresh directory) and then warm
(the same command again on that cache), alternating rows so that drift of the machine hits
all alike.

With --rules, also measured (the averaged screen's rule, sweep/trust/multifidelity.py): for
other seed and flood settings, the share of points the full model would take and the
agreement they would reach (``Rule.closure`` on the two maps of this run: exact, no extra
runs), and the threshold-margin rule (a point is untrusted when the averaged verdict changes
with s_reach and s_hold moved by -delta or +delta: two more averaged sweeps per delta).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

import _harness as H
import numpy as np

QUICK = [
    "grid.E0=[8.0, 16.0, 24.0, 32.0]",
    "grid.P0=[-0.6, 0.0, 0.6]",
    "grid.Delta0={start = 0.0, stop = 6.283185307179586, num = 10, endpoint = false}",
    "grid.i0=[0.1, 0.35]",
    "grid.eta=[0.2, 1.0]",
    "integrator.t_end=6.0",
    "run.chunk_points=60",
]
#: (seed dims, flood dims) of the rule variants in the table (None: the config's own rule)
VARIANTS = [
    (("E0", "P0", "Delta0"), ("E0", "P0", "Delta0")),
    (("E0", "P0", "Delta0"), ()),
    (("E0", "P0", "Delta0"), ("E0", "P0", "Delta0", "i0", "eta")),
    (("P0", "Delta0"), ("E0", "P0", "Delta0")),
    (("P0",), ("E0", "P0", "Delta0")),
    (("Delta0",), ("E0", "P0", "Delta0")),
    (("E0", "P0", "Delta0", "i0", "eta"), ()),
]


def _rule_table(cfg_path: Path, sets, averaged, full, cost, tmp: Path, deltas) -> list[str]:
    """The rule variants' share of full-model points, their cost share (full-model steps)
    and their agreement with the full map; the threshold-margin rule's too."""
    sys.path.insert(0, str(H.ROOT))
    from sweep.config import load_config
    from sweep.store import Grid
    from sweep.trust.basins import axes_of, periodic_dims
    from sweep.trust.multifidelity import Rule

    cfg = load_config(cfg_path, [*sets, "model.kind='multifidelity'"])
    grid = Grid.from_config(cfg)
    periodic = axes_of(grid.dims, periodic_dims(grid.coords))
    dis = averaged != full
    total = cost.sum()
    out = [
        "| rule (seed dims / flood dims) | full-model points | full-model steps (share of the "
        "full run's) | `success` equal to the full map |",
        "| --- | --- | --- | --- |",
    ]
    for seed, flood in VARIANTS:
        if not all(d in grid.dims and len(grid.coords[d]) > 1 for d in (*seed, *flood)):
            continue
        rule = Rule(axes_of(grid.dims, seed), axes_of(grid.dims, flood), periodic)
        u = rule.closure(averaged, full)
        out.append(
            f"| {', '.join(seed)} / {', '.join(flood) or 'no flood'} | {u.mean():.1%} | "
            f"{cost[u].sum() / total:.1%} | {1 - (dis & ~u).mean():.2%} |"
        )
    acfg = load_config(cfg_path, [*sets, "model.kind='averaged'"])
    for d in deltas:
        labels = []
        for sign in (-1, 1):
            s_reach = min(1.0, acfg.success.s_reach + sign * d)
            s_hold = acfg.success.s_hold + sign * d
            sw = H.sweep_run(
                cfg_path, tmp, tag=f"margin_{d}_{sign}",
                sets=[*sets, "model.kind='averaged'", f"success.s_reach={s_reach}",
                      f"success.s_hold={s_hold}"],
            )  # fmt: skip
            labels.append(sw.dataset()["success"].values.astype(bool))
        u = (labels[0] != averaged) | (labels[1] != averaged)
        out.append(
            f"| threshold margin: s_reach, s_hold moved by -{d}, +{d} | {u.mean():.1%} | "
            f"{cost[u].sum() / total:.1%} | {1 - (dis & ~u).mean():.2%} |"
        )
    return out


#: the rows of the table: (name, --set overrides); each runs cold, then warm
ROWS = {
    "full, dt = 1 ms": ["model.kind='full'"],
    "multifidelity, coarse screen": ["model.kind='multifidelity'"],
    "multifidelity, averaged screen": [
        "model.kind='multifidelity'", "multifidelity.screen='averaged'"
    ],
    "coarse step alone (full, 4 dt)": ["model.kind='full'", "integrator.dt=0.004"],
}  # fmt: skip
FULL_ROW, COARSE_ROW, AVERAGED_ROW = (
    "full, dt = 1 ms", "multifidelity, coarse screen", "multifidelity, averaged screen"
)  # fmt: skip


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config", nargs="?", default="configs/default.toml")
    ap.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--rules", action="store_true", help="also the averaged screen's rule table")
    args = H.parse_args(ap, argv, quick="a 480-point grid, t_end = 6 s")
    sets = (QUICK if args.quick else []) + args.sets
    config = H.ROOT / args.config if not os.path.isabs(args.config) else Path(args.config)
    wall: dict[str, dict[str, float]] = {k: {} for k in ROWS}
    other: dict[str, dict[str, float]] = {k: {} for k in ROWS}
    lines_said: dict[str, list[str]] = {}
    with tempfile.TemporaryDirectory(prefix="magpend-mf-") as tmp:
        tmp = Path(tmp)
        stores = {}
        for phase in ("cold", "warm"):
            for i, (name, over) in enumerate(ROWS.items()):
                cache = tmp / f"row{i}.jax_cache"
                sw = H.sweep_run(
                    config, tmp, tag=f"row{i}_{phase}", sets=[*sets, *over], cache=cache
                )
                wall[name][phase] = sw.wall
                other[name][phase] = sw.run.other_cores
                stores[name] = sw
                print(f"  {name} {phase}: {sw.wall:.1f} s", flush=True)
                said = [x for x in sw.run.stdout.splitlines() if "multi-fidelity:" in x]
                lines_said[name] = said
                print("   ", *said, flush=True)
        fine = H.sweep_run(
            config, tmp, tag="fine", sets=[*sets, "model.kind='full'", "integrator.dt=0.0005"],
            cache=tmp / "row0.jax_cache",
        )  # fmt: skip
        ref = stores[FULL_ROW].dataset()["success"].values.astype(bool)
        ref_fine = fine.dataset()["success"].values.astype(bool)
        labels = {k: sw.dataset()["success"].values.astype(bool) for k, sw in stores.items()}
        mf = stores[COARSE_ROW].dataset().load()
        by_full = float(np.mean(mf["decided_by"].values == 1))
        unsettled = int(np.count_nonzero(mf["step_certified"].values == 0))
        table = []
        if args.rules:
            av = stores[AVERAGED_ROW].dataset().load()
            averaged = av["success_averaged"].values.astype(bool)
            cost = np.asarray(stores[FULL_ROW].dataset()["t_stop"].values, np.float64)
            table = _rule_table(
                config, sets, averaged, ref, cost, tmp, () if args.quick else (0.05, 0.1)
            )
    n = ref.size
    base = wall[FULL_ROW]
    lines = [
        f"Grid of `{config.name}`" + (f" with `{' '.join(sets)}`" if sets else "")
        + f" ({n:,} points); `sweep run` end to end, 2 local workers, store writes included; "
        "each row cold (fresh compilation cache), then warm (same cache), the rows alternating. "
        "Agreement: `success` labels equal to the dt = 1 ms full map's and to a dt = 0.5 ms "
        "full map's.",
        "",
        "| run | wall cold (s) | wall warm (s) | ratio cold (target <= 0.4) | ratio warm "
        "(target <= 0.333) | = dt 1 ms map | = dt 0.5 ms map | other load (cores) |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]  # fmt: skip
    for name in ROWS:
        w = wall[name]
        lines.append(
            f"| {name} | {w['cold']:.1f} | {w['warm']:.1f} | {w['cold'] / base['cold']:.3f} | "
            f"{w['warm'] / base['warm']:.3f} | {np.mean(labels[name] == ref):.2%} | "
            f"{np.mean(labels[name] == ref_fine):.2%} | {other[name]['warm']:.2f} |"
        )
    lines += [
        "",
        f"Coarse screen: {by_full:.1%} of the points decided by the full model at dt, "
        f"{unsettled:,} unsettled (label changed between screen_dt and dt).",
    ]
    for name in (COARSE_ROW, AVERAGED_ROW):
        for x in lines_said.get(name, []):
            lines.append(f"`sweep run` said ({name}): {x.strip().removeprefix('sweep run: ')}")
    if table:
        lines += ["", "Averaged-screen rules measured on this run's two maps:", "", *table]
    H.publish(args, "Multi-fidelity: coarse and averaged screens", lines,
              script="bench_multifidelity.py")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
