"""Robustness sweeps: the cost per sampled rig against the cost per nominal point (SPEC
section 7: within 1.3 x).

    python benchmarks/bench_robustness.py            # 8192 trajectories per case
    python benchmarks/bench_robustness.py --quick    # 256 trajectories, short horizons, printed
    python benchmarks/bench_robustness.py --samples 32 --repeats 5

The nominal case integrates N points of the default map's region (configs/default.toml: full
model, feedback_decay, dt = 1 ms); the sampled case N / S points with S rigs each, J, ke and a
with 10 % normal spreads and the nominal controller (configs/robustness.toml's uncertainty),
so both integrate N trajectories in batches of the same width (4096 lanes: 4096 points, or 64
points x 64 samples). Each measurement alternates the two cases ``--repeats`` times, so that
the drift of a shared machine touches both alike, and reports the median of the per-pair
ratios and the best of each case:

1. kernel, fixed horizon (``--t-end``, early exit off): ``evaluate_points`` in a child pinned
   to one core, every trajectory the same number of steps: the cost per trajectory itself.
   The realism stages' costs per trajectory are measured the same way (not SPEC targets).
2. kernel, the sweep's 20 s horizon with early exit: per trajectory and per trajectory-step
   actually taken (early exit makes the two regions' stop times differ).
3. `sweep run` end to end (2 local workers, store writes and per-point statistics included,
   warm compilation cache), per trajectory and per trajectory-step: the same region, the
   sampled grid coarser by the samples, both in 4 chunks of one width (``_sweep_configs``).
"""

from __future__ import annotations

import argparse
import os
import re
import statistics
import sys
import tempfile
import time
from pathlib import Path

import _harness as H
import numpy as np

#: the sampled case's uncertainty (configs/robustness.toml: 10 % on J, ke and a)
UNCERTAINTY = {
    "params": {
        "J": {"dist": "normal", "rel": 0.1},
        "ke": {"dist": "normal", "rel": 0.1},
        "a": {"dist": "normal", "rel": 0.1},
    }
}
#: realism stages timed beside (informative: no SPEC target)
STAGES = {
    "encoder 0.36 degree": {"encoder_step": 0.36},
    "update period 50 ms": {"update_period": 0.05},
    "coil dynamics": {"coil_dynamics": True},
}
SIZES = dict(points=(8192, 256), t_end=(2.0, 0.5), repeats=(3, 1))
QUICK = "256 trajectories, 0.5 s fixed horizon, 2 s sweep horizon, one repeat"


def _cfg(t_end: float, early_exit: bool, uncertainty=None, realism=None):
    import tomllib

    from sweep.config import config_from_dict

    data = tomllib.loads((H.ROOT / "configs" / "default.toml").read_text())
    data["integrator"].update(t_end=t_end, early_exit=early_exit)
    data.pop("grid")
    if uncertainty is not None:
        data["uncertainty"] = uncertainty
    if realism is not None:
        data["realism"] = realism
    return config_from_dict(data)


def _points(n: int, seed: int) -> dict[str, np.ndarray]:
    """n initial states and gains of the default map's region, at random."""
    rng = np.random.default_rng(seed)
    return {
        "E0": rng.uniform(5.0, 40.0, n),
        "P0": rng.uniform(-0.9, 0.9, n),
        "Delta0": rng.uniform(0.0, 2 * np.pi, n),
        "i0": rng.choice([0.05, 0.1, 0.2, 0.35], n),
        "eta": rng.choice([0.05, 0.2, 1.0], n),
    }


def kernel_child(payload: dict) -> dict:
    """Child side: seconds and trajectory-steps of each case, ``repeats`` alternating rounds."""
    from sweep.engine.workers import pin_process

    pin_process(min(os.sched_getaffinity(0)))  # before JAX starts: a one-thread XLA pool
    from sweep.engine.batch import evaluate_points

    n, S, lanes = payload["points"], payload["samples"], payload["lanes"]
    out: dict = {}
    for horizon, t_end, early in (
        ("fixed", payload["t_end"], False),
        ("sweep", payload["t_sweep"], True),
    ):
        cases = {"nominal": (_cfg(t_end, early), _points(n, 1), lanes)}
        cases["sampled"] = (
            _cfg(t_end, early, {**UNCERTAINTY, "samples": S}),
            _points(max(n // S, 1), 2),
            max(lanes // S, 1),
        )
        if horizon == "fixed":
            for name, realism in STAGES.items():
                cases[name] = (_cfg(t_end, early, realism=realism), _points(n, 1), lanes)

        def run(cfg, pts, chunk):
            steps, t0 = 0, time.perf_counter()
            for start in range(0, len(pts["E0"]), chunk):
                part = {k: v[start : start + chunk] for k, v in pts.items()}
                index = np.arange(start, start + len(part["E0"]))
                m = evaluate_points(cfg, part, pad_to=chunk, index=index)
                steps += int(np.rint(np.asarray(m["t_stop"]) / cfg.model_dt).sum())
            return time.perf_counter() - t0, steps

        for cfg, pts, chunk in cases.values():  # compile every case outside the timings
            part = {k: v[:chunk] for k, v in pts.items()}
            evaluate_points(cfg, part, pad_to=chunk)
        rows = {name: [] for name in cases}
        for _ in range(payload["repeats"]):
            for name, (cfg, pts, chunk) in cases.items():
                rows[name].append(run(cfg, pts, chunk))
        out[horizon] = rows
    return out


SWEEP = """\
[model]
kind = "full"
magnets = "small"
[control]
law = "feedback_decay"
[integrator]
dt = 1e-3
t_end = {t_end}
[grid]
E0 = {{start = 5.0, stop = 40.0, num = {nE}}}
P0 = {{start = -0.9, stop = 0.9, num = {nP}}}
Delta0 = {{start = 0.0, stop = 6.283185307179586, num = {nD}, endpoint = false}}
i0 = [0.2, 0.35]
eta = [0.2, 1.0]
[run]
chunk_points = {chunk}
"""
SWEEP_UNC = """
[uncertainty]
samples = {samples}
seed = 1
[uncertainty.params]
J = {{dist = "normal", rel = 0.1}}
ke = {{dist = "normal", rel = 0.1}}
a = {{dist = "normal", rel = 0.1}}
"""


def _sweep_configs(n: int, S: int, t_end: float) -> dict[str, tuple[str, int]]:
    """The two `sweep run` configs of about n trajectories each, with their trajectory counts.

    Both cover the same region (E0 5-40, P0 -0.9..0.9, Delta0 over the circle, 4 gain pairs):
    the nominal grid nE x nP x nD per gain pair, the sampled one each axis about S^(1/3) times
    coarser (S rigs per point make up the rest); both run in 4 chunks of the same number of
    lanes (points x rigs), so that both workers stay busy and every batch has one width.
    """
    per_gain = max(n // 4, 1)  # 4 gain pairs
    base = max(round((per_gain / 4) ** (1 / 3)), 1)  # axes 2:1:2
    nE, nP, nD = 2 * base, base, 2 * base
    f = max(round(S ** (1 / 3)), 1)
    sE, sP, sD = max(nE // f, 1), max(nP // f, 1), max(nD // f, 1)
    n_nom = nE * nP * nD * 4
    chunk = max(n_nom // 4, 1)  # lanes per chunk, both cases
    nominal = SWEEP.format(t_end=t_end, nE=nE, nP=nP, nD=nD, chunk=chunk)
    sampled = SWEEP.format(t_end=t_end, nE=sE, nP=sP, nD=sD, chunk=max(chunk // S, 1))
    sampled += SWEEP_UNC.format(samples=S)
    return {"nominal": (nominal, n_nom), "sampled": (sampled, sE * sP * sD * 4 * S)}


def _logged_steps(stdout: str) -> int:
    """Trajectory-steps taken, from `sweep run`'s report line (an uncertain store keeps only
    per-point statistics, no t_stop per sample)."""
    m = re.search(r"([0-9.]+e[+-]?[0-9]+) trajectory-steps", stdout)
    if m is None:
        raise RuntimeError(f"no trajectory-steps in the `sweep run` log: {stdout[-500:]}")
    return int(float(m[1]))


def _ratio_lines(rows: dict, n_traj: dict, what: str) -> list[str]:
    """Table rows: best seconds, microseconds per trajectory, ns per step, ratios to nominal
    (median of the per-round ratios, and of the best)."""
    out = []
    nom = rows["nominal"]
    for name, runs in rows.items():
        per_traj = [s / n_traj[name] for s, _ in runs]
        per_step = [s / st for s, st in runs]
        base_t = [s / n_traj["nominal"] for s, _ in nom]
        base_s = [s / st for s, st in nom]
        r_traj = statistics.median(a / b for a, b in zip(per_traj, base_t, strict=True))
        r_step = statistics.median(a / b for a, b in zip(per_step, base_s, strict=True))
        best = min(s for s, _ in runs)
        out.append(
            f"| {what} | {name} | {n_traj[name]:,} | {best:.2f} | {1e6 * min(per_traj):.1f} "
            f"| {1e9 * min(per_step):.1f} | {r_traj:.3f} ({min(per_traj) / min(base_t):.3f}) "
            f"| {r_step:.3f} ({min(per_step) / min(base_s):.3f}) |"
        )
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=64, help="rigs per point (64)")
    ap.add_argument("--no-sweep", action="store_true", help="kernel measurements only")
    args = H.parse_args(ap, argv, quick=QUICK, **SIZES)
    n, S = args.points, args.samples
    t_sweep = 2.0 if args.quick else 20.0
    lanes = 256 if args.quick else 4096
    payload = dict(points=n, samples=S, lanes=lanes, t_end=args.t_end, t_sweep=t_sweep,
                   repeats=args.repeats)  # fmt: skip
    load = H.wait_quiet(0.5, 0 if args.quick else 120)
    kernel = H.call("bench_robustness:kernel_child", payload).result
    n_traj = {"nominal": n, "sampled": max(n // S, 1) * S, **{k: n for k in STAGES}}
    lines = [
        f"Full model, feedback_decay, dt = 1 ms, the default map's region; sampled: {S} rigs "
        "per point, J, ke and a with 10 % normal spreads, nominal controller. Kernel: "
        f"`evaluate_points` on one pinned core in batches of {lanes} lanes, {args.repeats} "
        "alternating rounds; ratios are the median of the per-round ratios to the nominal "
        f"case (the ratio of the bests in brackets). Other load before the run: {load:.2f} "
        "cores.",
        "",
        "| measurement | case | trajectories | best wall (s) | us per trajectory | ns per "
        "trajectory-step | per trajectory vs nominal | per step vs nominal |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    lines += _ratio_lines(kernel["fixed"], n_traj, f"kernel, {args.t_end:g} s, no early exit")
    sweep_n = {"nominal": n, "sampled": max(n // S, 1) * S}
    lines += _ratio_lines(kernel["sweep"], sweep_n, f"kernel, {t_sweep:g} s, early exit")
    if not args.no_sweep:
        configs = _sweep_configs(n, S, t_sweep)
        with tempfile.TemporaryDirectory(prefix="magpend-robust-") as tmp:
            cache = Path(tmp) / "jax_cache"
            for name, (text, _) in configs.items():  # warm the workers' compile cache
                if not args.quick:  # a smoke run times cold runs: it only has to finish
                    H.sweep_run(text, Path(tmp), tag=f"warm_{name}", cache=cache)
            rows: dict[str, list] = {name: [] for name in configs}
            for r in range(args.repeats):
                for name, (text, _) in configs.items():
                    sw = H.sweep_run(text, Path(tmp), tag=f"{name}{r}", cache=cache)
                    rows[name].append((sw.wall, _logged_steps(sw.run.stdout)))
        counts = {name: c for name, (_, c) in configs.items()}
        warm = "cold (--quick)" if args.quick else "warm"
        lines += _ratio_lines(rows, counts, f"`sweep run`, {t_sweep:g} s, 2 workers, {warm}")
    H.publish(args, "Robustness: cost per sampled rig", lines, script="bench_robustness.py")
    return 0


if __name__ == "__main__":
    sys.exit(main())
