"""Throughput of the project's integrator and of `sweep run` against its peers (SPEC section 7).

    python benchmarks/run_all.py               # the full run (`make bench`), appended to RESULTS.md
    python benchmarks/run_all.py --quick       # a smoke run: 2 s horizon, small batches, printed
    python benchmarks/run_all.py --isa AVX2    # every row and `sweep run` limited to AVX2
    python benchmarks/run_all.py --only numba_prange --set model.magnets='large' --cost

Every row runs in its own child process (``_harness.call``), so that each has its own
environment (XLA_FLAGS, NUMBA_NUM_THREADS, an ISA limit), its own compile caches and its own
peak RSS. A child warms up on the batch it measures (two calls: compile + runs; "compile s" is
what they took beyond two timed calls), then times ``--repeats`` calls; all rows run in
``--rounds`` rounds, so that the slow drifts of a shared virtual machine touch every row alike,
and the table reports the median (and the best) of all timed calls, the target ratios with the
range of their per-round values. Before each measurement the parent waits for the rest of the
machine to go quiet (``--max-other-load``) and reruns one that other processes disturbed.

The problem is a sweep config (the full model, the ``feedback`` law (22), small magnets unless
``--set`` says otherwise): the peers take its rig, step, horizon and thresholds
(``peers.BenchProblem.from_config``) and `sweep run` runs the same config on a grid. The common
currency is trajectory-steps of the full horizon per second: B * (t_end / dt) / wall.
Early-exit peers also report the steps they actually computed. Cores: JAX programs (the
project's and its JAX peers') run on two spawned processes, each pinned to its core before JAX
starts and given half of the batch, as `sweep run`'s workers run (``--jax-parallel devices``:
two XLA CPU devices in one process instead, the method before RESULTS L41), numba on two
threads, numpy and scipy on two spawned worker processes (each half of the batch);
``*_1core`` rows use one. ``project*`` rows
run with the package's own XLA settings unless pinned (``*_w256``, ``*_w512``); the hand-fused
reference runs with 512-bit vectors where the CPU has AVX-512F, and each target ratio is taken
against the fastest 2-core row of its peer (the reference at its best on this CPU).

From Python, a peer set in one process: ``compare(["project", "jax_fused", "numba_prange"],
isa="AVX2")`` -> ``Comparison`` (``.ratios``, ``.targets``, ``.markdown()``, ``.machine``).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import traceback
from collections.abc import Sequence
from pathlib import Path

import _harness as H
from run_all_child import labels_on_grid, margins_at, measure, pinned_pools
from run_all_report import Comparison, agreement, build_report, sweep_agreement
from run_all_rows import (
    BEST,
    FAMILY,
    JAX_PARALLEL,
    POOLED,
    QUICK_ROWS,
    ROWS,
    SAME_SETTING,
    W128,
    W256,
    W512,
    bench_config_text,
    best_width,
    sweep_grid,
    sweep_targets,
    targets,
)

HERE = H.HERE
ROOT = H.ROOT

__all__ = [
    "BEST",
    "FAMILY",
    "HERE",
    "JAX_PARALLEL",
    "POOLED",
    "QUICK_ROWS",
    "ROOT",
    "ROWS",
    "SAME_SETTING",
    "W128",
    "W256",
    "W512",
    "Comparison",
    "agreement",
    "bench_config_text",
    "best_width",
    "build_report",
    "compare",
    "labels_on_grid",
    "main",
    "margins_at",
    "measure",
    "merge_rounds",
    "pinned_pools",
    "run_row",
    "run_sweep",
    "specs",
    "sweep_agreement",
    "sweep_grid",
    "sweep_targets",
    "targets",
]


def compare(
    rows: Sequence[str],
    *,
    B: int = 2048,
    t_end: float = 20.0,
    dt: float = 1e-3,
    seed: int = 0,
    rounds: int = 3,
    repeats: int = 2,
    isa: str | None = None,
    xla_flags: Sequence[str] = (),
    sets: Sequence[str] = (),
    cost: bool = False,
) -> Comparison:
    """compare(rows, B=2048, t_end=20, dt=1e-3, rounds=3, repeats=2, isa=None) -> Comparison.

    A peer set measured in ONE child process, rows alternating in each round: ``rows`` are
    names of ROWS ("project" is added if missing); a row's own XLA flag is not applied (one
    process has one XLA setting: ``xla_flags`` for all; None of them means the package's
    own choice). isa: an ISA limit for the whole process (``_harness.ISA_LIMITS``), checked
    afterwards (``Comparison.registers``). sets:
    --set overrides of the benchmark config (e.g. "model.magnets='large'"). cost: XLA cost per
    trajectory-step for the peers that have a step function. Batches: B, or a row's own
    smaller one (ROWS).
    """
    names = list(dict.fromkeys(["project", *rows]))
    unknown = [n for n in names if n not in ROWS]
    if unknown:
        raise ValueError(f"rows {unknown} are not known; allowed: {', '.join(ROWS)}")
    specs = [
        dict(name=n, peer=ROWS[n][0], B=min(ROWS[n][1] or B, B), cores=ROWS[n][3], xla="", isa=isa,
             t_end=t_end, dt=dt, seed=seed, repeats=repeats)
        for n in names
    ]  # fmt: skip
    with tempfile.TemporaryDirectory(prefix="magpend-compare-") as tmp:
        config = Path(tmp) / "bench.toml"
        config.write_text(bench_config_text(B, t_end, dt, 4096, 2))
        payload = dict(rows=specs, config=str(config), sets=list(sets), seed=seed,
                       rounds=rounds, repeats=repeats, cost=cost, isa=isa)  # fmt: skip
        env = H.child_env(cores=max(s["cores"] for s in specs), isa=isa, xla_flags=xla_flags)
        run = H.call("run_all_child:measure", payload, env=env)
        res = run.result
        for r in res["rows"].values():
            r["other_cores"] = run.other_cores
        c = Comparison(H.Machine.from_dict(res["machine"]), round(t_end / dt), res["rows"])
        c.agree = agreement(c, payload)
        if isa:
            c.registers = H.vector_registers(env)
    return c


def run_row(spec: dict, payload: dict, quiet: tuple[float, float, int], verbose: bool) -> dict:
    """One row in its own child process; adds the load the rest of the machine put on it.

    quiet = (max_load, timeout, retries): before each try wait for other load below
    max_load cores; retry while the load during the run exceeded it (keep the fastest try).
    """
    max_load, timeout, retries = quiet
    env = H.child_env(cores=spec["cores"], isa=spec.get("isa"), xla_flags=[spec["xla"]])
    best = None
    for attempt in range(retries + 1):
        H.wait_quiet(max_load, timeout)
        try:
            run = H.call("run_all_child:measure", dict(payload, rows=[spec], rounds=1), env=env)
        except RuntimeError as err:
            print(f"  {spec['name']}: FAILED: {err}")
            return dict(spec, failed=True, error=str(err))
        out = run.result["rows"][spec["name"]]
        out["other_cores"], out["attempts"] = run.other_cores, attempt + 1
        out["machine"] = run.result["machine"]
        if verbose:
            print(
                f"  {spec['name']:22s} B={spec['B']:5d} median "
                f"{statistics.median(out['walls']):7.3f} s  compile {out['compile_s']:6.2f} s"
                f"  other load {out['other_cores']:.2f} cores"
            )
        if best is None or statistics.median(out["walls"]) < statistics.median(best["walls"]):
            best = out  # other load only ever slows a measurement down
        if out["other_cores"] <= max_load:
            break
    return best


def merge_rounds(rounds: list[dict[str, dict]]) -> dict[str, dict]:
    """One result per row from several rounds: walls and CPU times pooled (round_walls per
    round), the worst other load, the largest RSS; labels must agree between rounds."""
    out = {}
    for name, first in rounds[0].items():
        runs = [r[name] for r in rounds if name in r and not r[name].get("failed")]
        if not runs:
            out[name] = first
            continue
        m = dict(runs[0])
        m["round_walls"] = [r["walls"] for r in runs]
        m["walls"] = [w for r in runs for w in r["walls"]]
        m["cpus"] = [x for r in runs for x in r["cpus"]]
        m["compile_s"] = statistics.median(r["compile_s"] for r in runs)
        m["other_cores"] = max(r["other_cores"] for r in runs)
        m["peak_rss_mb"] = max(r["peak_rss_mb"] for r in runs)
        if any(r["labels"] != m["labels"] for r in runs):
            raise RuntimeError(f"{name}: labels differ between rounds")
        out[name] = m
    return out


def specs(args, machine: H.Machine) -> list[dict]:
    """The rows of this run as child specs (--only, --quick and --B applied)."""
    names = list(ROWS)
    if args.only:
        keep = set(args.only.split(","))
        unknown = keep - set(ROWS)
        if unknown:
            raise SystemExit(
                f"--only {args.only}: {sorted(unknown)} unknown; allowed: {list(ROWS)}"
            )
        names = [n for n in names if n in keep or n == "project"]
    elif args.quick:
        names = [n for n in names if n in QUICK_ROWS]
    B = args.B or (256 if args.quick else 2048)
    out = []
    for n in names:
        peer, b, bq, cores, xla = ROWS[n]
        out.append(
            dict(name=n, peer=peer, B=(bq if args.quick else b) or B, cores=cores,
                 xla=best_width(machine) if xla == BEST else xla, isa=args.isa,
                 t_end=args.t_end, dt=args.dt, seed=args.seed, repeats=args.repeats,
                 jax_parallel=args.jax_parallel)
        )  # fmt: skip
    return out


def run_sweep(args, n: int, out_dir: Path) -> dict:
    """`sweep run` on the benchmark config at n points, ``--sweep-rounds`` times: cold then warm
    (the same command on the same compilation cache), each round after the machine went quiet;
    then the fixed costs (the same grid at t_end = 10 dt) alike, once. Walls: medians."""
    chunk = args.chunk_points or (64 if args.quick else 4096)
    out_dir.mkdir(parents=True, exist_ok=True)
    sweep_cfg = out_dir / "sweep.toml"
    sweep_cfg.write_text(bench_config_text(n, args.t_end, args.dt, chunk, 2))
    env = H.child_env(isa=args.isa)
    kw = dict(sets=args.sets, workers=2, env=env)
    colds, warms = [], []
    for k in range(args.sweep_rounds):
        H.wait_quiet(args.max_other_load, args.quiet_timeout)
        cold, warm = H.sweep_cold_warm(sweep_cfg, out_dir / f"round{k}", tag="sweep", **kw)
        colds.append(cold)
        warms.append(warm)
    fixed = [*args.sets, f"integrator.t_end={10 * args.dt!r}"]
    fcold, fwarm = H.sweep_cold_warm(sweep_cfg, out_dir, tag="fixed", **dict(kw, sets=fixed))
    return dict(
        name="sweep_run",
        B=n,
        chunk=chunk,
        workers=2,
        config=str(sweep_cfg),
        cold_walls=[r.wall for r in colds],
        warm_walls=[r.wall for r in warms],
        cold_wall=statistics.median(r.wall for r in colds),
        warm_wall=statistics.median(r.wall for r in warms),
        fixed_cold_wall=fcold.wall,
        fixed_warm_wall=fwarm.wall,
        other_cores=max(r.run.other_cores for r in colds + warms),
        cpu_s=colds[0].run.cpu_s,
        labels=_store_labels(colds[0]),
        warm_labels=_store_labels(warms[-1]),
    )


def _store_labels(run: H.SweepRun):
    import numpy as np

    return np.asarray(run.dataset()["success"].values).astype(bool).ravel()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--B", type=int, help="batch of the JAX, numba and project rows (2048)")
    ap.add_argument("--dt", type=float, default=1e-3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--rounds",
        type=int,
        help="rounds over all rows (default 3; 1 quick): slow drifts of a shared machine then "
        "touch every row alike, and the ratios come with their per-round range",
    )
    ap.add_argument("--only", help="comma-separated row names (project always runs)")
    ap.add_argument(
        "--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
        help="override the benchmark config (peers and `sweep run` alike), e.g. "
        "model.magnets='large'",
    )  # fmt: skip
    ap.add_argument("--cost", action="store_true", help="XLA cost per trajectory-step")
    ap.add_argument(
        "--sweep-points",
        type=int,
        help="grid points of `sweep run` (default 8 B: fixed costs amortized; B with --quick)",
    )
    ap.add_argument(
        "--chunk-points", type=int, help="chunk_points of `sweep run` (default 4096; 64 quick)"
    )
    ap.add_argument("--no-sweep", action="store_true", help="skip `sweep run`")
    ap.add_argument(
        "--sweep-rounds", type=int, help="cold + warm `sweep run` pairs (default 3; 1 quick)"
    )
    ap.add_argument(
        "--max-other-load",
        type=float,
        default=0.3,
        help="cores other processes may use during a measurement (default 0.3)",
    )
    ap.add_argument(
        "--quiet-timeout",
        type=float,
        help="s to wait for other load to drop before each measurement (default 120; 0 quick)",
    )
    ap.add_argument("--retries", type=int, help="reruns of a disturbed measurement (default 2)")
    ap.add_argument("--json", help="also write the raw results to this file")
    ap.add_argument(
        "--jax-parallel", choices=JAX_PARALLEL, default="procs",
        help="how JAX rows use several cores: one pinned process per core (procs, default: as "
        "`sweep run`'s workers) or several XLA CPU devices in one process (devices)",
    )  # fmt: skip
    quick = "t_end 2 s, small batches, one row per peer"
    args = H.parse_args(ap, argv, quick=quick, t_end=(20.0, 2.0), repeats=(2, 1))
    args.rounds = args.rounds or (1 if args.quick else 3)
    args.sweep_rounds = args.sweep_rounds or (1 if args.quick else 3)
    if args.quiet_timeout is None:
        args.quiet_timeout = 0.0 if args.quick else 120.0
    if args.retries is None:
        args.retries = 0 if args.quick else 2
    machine = H.Machine.current(H.child_env(cores=2, isa=args.isa))
    print(f"machine: {machine.line()}")
    quiet = (args.max_other_load, args.quiet_timeout, args.retries)
    rows = specs(args, machine)
    B = next(s["B"] for s in rows if s["name"] == "project")
    with tempfile.TemporaryDirectory(prefix="magpend-bench-") as tmp:
        tmp = Path(tmp)
        config = tmp / "bench.toml"
        config.write_text(bench_config_text(B, args.t_end, args.dt, 4096, 2))
        payload = dict(config=str(config), sets=args.sets, seed=args.seed, repeats=args.repeats,
                       cost=args.cost, isa=args.isa)  # fmt: skip
        rounds: list[dict[str, dict]] = []
        for k in range(args.rounds):
            if args.rounds > 1:
                print(f" round {k + 1} of {args.rounds}")
            rounds.append({s["name"]: run_row(s, payload, quiet, verbose=True) for s in rows})
            if args.json:  # kept up to date, so that an interrupted run loses nothing measured
                Path(args.json).write_text(json.dumps({"rounds": rounds}, default=str))
        results = merge_rounds(rounds)
        seen = next((r["machine"] for r in results.values() if "machine" in r), None)
        c = Comparison(H.Machine.from_dict(seen) if seen else machine,
                       round(args.t_end / args.dt), results)  # fmt: skip
        if not args.no_sweep:
            n = args.sweep_points or (B if args.quick else 8 * B)
            H.wait_quiet(args.max_other_load, args.quiet_timeout)
            try:
                c.sweep = run_sweep(args, n, tmp / "sweep")
            except Exception as err:  # report it, keep the peers' table
                c.sweep = {"name": "sweep_run", "B": n, "failed": True, "error": f"{err!r}"}
                print(traceback.format_exc())
            if not c.sweep.get("failed"):
                sweep_agreement(c.sweep, payload)
                print(
                    f"  sweep_run              {c.sweep['cold_wall']:.2f} s end to end cold, "
                    f"{c.sweep['warm_wall']:.2f} s warm (fixed costs "
                    f"{c.sweep['fixed_cold_wall']:.2f} s cold, {c.sweep['fixed_warm_wall']:.2f} s "
                    f"warm), labels {c.sweep['agree_txt']}"
                )
            else:
                print(f"  sweep_run: failed: {c.sweep.get('error')}")
        c.agree = agreement(c, payload)
        if args.isa:
            c.registers = H.vector_registers(H.child_env(isa=args.isa))
    report = c.markdown()
    if args.json:
        Path(args.json).write_text(json.dumps({"results": results, "sweep": c.sweep}, default=str))
    title = "Peers and `sweep run` throughput" + (f" under --isa {args.isa}" if args.isa else "")
    H.publish(args, title, report, script="run_all.py", machine=c.machine)
    return 0


if __name__ == "__main__":
    sys.exit(main())
