"""Multi-fidelity sweep against the full model on one grid: wall time and `success` agreement.

    python benchmarks/bench_multifidelity.py                  # the grid of configs/default.toml
    python benchmarks/bench_multifidelity.py --quick          # a 480-point grid, t_end = 6 s
    python benchmarks/bench_multifidelity.py CONFIG --set grid.i0=0.35

SPEC section 7: the multi-fidelity sweep gives the full model's `success` on at least 99.5 %
of the points at no more than a third of the full model's wall time. Both are `sweep run`
end to end (2 local workers, store writes included) in child processes of this one run, each
cold (the workers' compilation cache in a fresh directory) and then warm (the same command
again on that cache), alternating models so that drift of the machine hits both alike.

Also measured (the justification of the rule, sweep/multifidelity.py): for other seed and
flood settings, the share of points the full model would take and the agreement they would
reach (``Rule.closure`` on the two maps of this run: exact, no extra runs), and the
threshold-margin rule (a point is untrusted when the averaged verdict changes with s_reach
and s_hold moved by -delta or +delta: two more averaged sweeps per delta).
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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config", nargs="?", default="configs/default.toml")
    ap.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--no-rules", action="store_true", help="skip the table of rule variants")
    args = H.parse_args(ap, argv, quick="a 480-point grid, t_end = 6 s")
    sets = (QUICK if args.quick else []) + args.sets
    config = H.ROOT / args.config if not os.path.isabs(args.config) else Path(args.config)
    runs = {"full": ["model.kind='full'"], "multifidelity": ["model.kind='multifidelity'"]}
    wall: dict[str, dict[str, float]] = {k: {} for k in runs}
    other: dict[str, dict[str, float]] = {k: {} for k in runs}
    with tempfile.TemporaryDirectory(prefix="magpend-mf-") as tmp:
        tmp = Path(tmp)
        stores = {}
        for phase in ("cold", "warm"):
            for name, over in runs.items():
                cache = tmp / f"{name}.jax_cache"
                sw = H.sweep_run(
                    config, tmp, tag=f"{name}_{phase}", sets=[*sets, *over], cache=cache
                )
                wall[name][phase] = sw.wall
                other[name][phase] = sw.run.other_cores
                stores[name] = sw
                print(f"  {name} {phase}: {sw.wall:.1f} s", flush=True)
                if name == "multifidelity":
                    tail = [x for x in sw.run.stdout.splitlines() if "multi-fidelity:" in x]
                    print("   ", *tail, flush=True)
        full = stores["full"].dataset().load()
        mf = stores["multifidelity"].dataset().load()
        f_lab = full["success"].values.astype(bool)
        m_lab = mf["success"].values.astype(bool)
        by_full = mf["decided_by"].values == 1
        averaged = mf["success_averaged"].values.astype(bool)
        n = f_lab.size
        agree = float(np.mean(m_lab == f_lab))
        agree_full = float(np.mean((m_lab == f_lab)[by_full])) if by_full.any() else np.nan
        averaged_agree = float(np.mean(averaged == f_lab))
        out = stores["multifidelity"].run.stdout.splitlines()
        mf_line = [x for x in out if "full model (" in x]
        cost = np.asarray(full["t_stop"].values, np.float64)
        table = [] if args.no_rules else _rule_table(
            config, sets, averaged, f_lab, cost, tmp, () if args.quick else (0.05, 0.1)
        )  # fmt: skip
    ratio = {p: wall["multifidelity"][p] / wall["full"][p] for p in ("cold", "warm")}
    lines = [
        f"Grid of `{config.name}`" + (f" with `{' '.join(sets)}`" if sets else "")
        + f" ({n:,} points); `sweep run` end to end, 2 local workers, store writes included; "
        "each model cold (fresh compilation cache), then warm (same cache), alternating.",
        "",
        "| run | full model wall (s) | multi-fidelity wall (s) | ratio (target <= 0.333) | "
        "other load (cores) |",
        "| --- | --- | --- | --- | --- |",
    ]  # fmt: skip
    for p in ("cold", "warm"):
        lines.append(
            f"| {p} | {wall['full'][p]:.1f} | {wall['multifidelity'][p]:.1f} | {ratio[p]:.3f} | "
            f"{other['full'][p]:.2f} / {other['multifidelity'][p]:.2f} |"
        )
    lines += [
        "",
        f"`success` of the multi-fidelity map equal to the full model's on {agree:.2%} of the "
        f"points (target >= 99.5 %); on the {by_full.mean():.1%} of the points it sent to the "
        f"full model: {agree_full:.2%}; the averaged model alone: {averaged_agree:.2%}.",
    ]
    if mf_line:
        lines.append(f"`sweep run` said: {mf_line[-1].strip().removeprefix('sweep run: ')}")
    if table:
        lines += ["", "Rules measured on this run's two maps:", "", *table]
    H.publish(args, "Multi-fidelity vs full model", lines, script="bench_multifidelity.py")
    return 0


if __name__ == "__main__":
    sys.exit(main())
