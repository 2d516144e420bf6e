"""What the sweep engine costs on top of the integrator: `sweep run` end to end against
`sweep.engine.batch.evaluate_points` alone, on the same points, chunks and number of processes.

    python benchmarks/bench_engine_overhead.py                 # the default job (2 workers)
    python benchmarks/bench_engine_overhead.py --quick         # a 48-point grid, t_end = 2 s
    python benchmarks/bench_engine_overhead.py --config C --set grid.E0=20.0 --repeats 3

Both paths run as fresh child processes, timed from outside (interpreter start to exit), each
with the workers' compilation cache in a fresh directory (both cold, like for like):

- ``evaluate_points``: a spawn ``multiprocessing.Pool`` of W processes set up as sweep workers
  are, each evaluating whole chunks (the engine's chunks, padded to the same capacity),
  results dropped: the integrator with its imports and compiles, and nothing else;
- ``sweep run``: the real CLI with W local Dask workers: cluster start, zarr template, one
  task per chunk writing its region and its done block, progress and the final report.

Throughput is trajectory-steps per second, counting the steps each trajectory actually took
(t_stop over the model's own step, ``Config.model_dt``: early exit included), the same number
for both paths. The two paths alternate (base, sweep, base, sweep, ...) so that the load of a
shared machine hits both; the table shows the best of the repeats.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import _harness as H

QUICK = [
    "grid.E0={start = 5.0, stop = 40.0, num = 2}",
    "grid.P0={start = -0.9, stop = 0.9, num = 3}",
    "grid.Delta0={start = 0.0, stop = 6.283185307179586, num = 4, endpoint = false}",
    "grid.i0=[0.1, 0.35]",
    "grid.eta=0.2",
    "integrator.t_end=2.0",
    "run.chunk_points=16",
]


# -- the baseline child -----------------------------------------------------------------------


def steps_taken(t_stop, cfg) -> int:
    """Steps the trajectories took: t_stop over the step the configured model takes."""
    import numpy as np

    return int(np.rint(np.asarray(t_stop, np.float64) / cfg.model_dt).sum())


def _eval_chunk(job):
    """One chunk through evaluate_points, as a pool task: returns (steps, seconds)."""
    from sweep.engine.batch import evaluate_points

    cfg, grid, chunk = job
    t0 = time.perf_counter()
    out = evaluate_points(
        cfg, grid.points(chunk), pad_to=grid.capacity, early_exit=cfg.integrator.early_exit
    )
    return steps_taken(out["t_stop"], cfg), time.perf_counter() - t0


def _pool_init(cores):
    """Set a pool process up as a sweep worker is: one core of its own (taken from the
    queue before JAX starts), float64, the compilation cache of $MAGPEND_SWEEP_JAX_CACHE."""
    from sweep.engine.workers import setup_worker_process

    setup_worker_process(cores.get())


def child_baseline(payload: dict) -> dict:
    """Child side: every chunk of the config through a pool of ``workers`` processes."""
    import multiprocessing as mp

    from sweep.config import load_config
    from sweep.engine.workers import local_cores
    from sweep.store import Grid

    cfg = load_config(payload["config"], payload["sets"])
    grid = Grid.from_config(cfg)
    jobs = [(cfg, grid, c) for c in grid.chunk_ids()]
    workers = payload["workers"]
    ctx = mp.get_context("spawn")
    cores = ctx.Queue()
    for core in local_cores(workers) or [None] * workers:
        cores.put(core)
    with ctx.Pool(workers, initializer=_pool_init, initargs=(cores,)) as pool:
        res = list(pool.imap_unordered(_eval_chunk, jobs, chunksize=1))
    return {
        "points": grid.size,
        "chunks": grid.n_chunks,
        "steps": sum(s for s, _ in res),
        "task_s": sum(t for _, t in res),
    }


# -- the parent -------------------------------------------------------------------------------


def run_baseline(config: str, workers: int, sets: list[str], tmp: Path, tag: str) -> dict:
    env = H.child_env(extra={"MAGPEND_SWEEP_JAX_CACHE": str(tmp / f"{tag}.jax_cache")})
    payload = {"config": config, "workers": workers, "sets": sets}
    run = H.call("bench_engine_overhead:child_baseline", payload, env=env)
    return dict(run.result, wall=run.wall)


def run_engine(config: str, workers: int, sets: list[str], tmp: Path, tag: str) -> dict:
    import numpy as np

    sw = H.sweep_run(config, tmp, tag=tag, sets=sets, workers=workers)
    task_s = sw.chunk_seconds()
    ds = sw.dataset()
    return {
        "points": int(ds.done.size),
        "chunks": len(task_s),
        "steps": sw.steps(),
        "task_s": sum(task_s),
        "wall": sw.wall,
        "store_mb": sum(p.stat().st_size for p in sw.store.rglob("*") if p.is_file()) / 2**20,
        "all_done": bool(np.all(ds.done.values == 1)),
    }


def report(cfg_name: str, sets, workers: int, base: list[dict], eng: list[dict], load):
    b = min(base, key=lambda r: r["wall"])
    e = min(eng, key=lambda r: r["wall"])
    rows = [
        (f"`evaluate_points` alone ({workers} spawned processes, no store)", b),
        (f"`sweep run` ({workers} local Dask workers, zarr writes)", e),
    ]
    L = [
        f"Load average {load[0]:.2f} before, {load[1]:.2f} after.",
        f"Workload: `{cfg_name}`" + (f" with `{' '.join(sets)}`" if sets else "") + f": "
        f"{b['points']:,} points in {b['chunks']} chunks, {b['steps']:.3e} trajectory-steps "
        "(steps actually taken, early exit included).",
        "",
        "| path | wall (s) | trajectory-steps/s | in-task compute (s) | relative throughput |",
        "| --- | ---: | ---: | ---: | ---: |",
    ]
    for name, r in rows:
        L.append(
            f"| {name} | {r['wall']:.1f} | {r['steps'] / r['wall']:.3e} | {r['task_s']:.1f} | "
            f"{b['wall'] / r['wall']:.3f} |"
        )
    over = e["wall"] / b["wall"] - 1
    pairs = [x["wall"] / y["wall"] - 1 for x, y in zip(eng, base, strict=True)]
    L += [
        "",
        f"Engine overhead (end to end, best of {len(base)} each): {100 * over:+.1f} % wall time "
        "(target < 10 %); per back-to-back pair: "
        + ", ".join(f"{100 * p:+.1f} %" for p in pairs)
        + "; all walls: evaluate_points "
        + ", ".join(f"{r['wall']:.1f}" for r in base)
        + " s, sweep run "
        + ", ".join(f"{r['wall']:.1f}" for r in eng)
        + f" s. Store: {e['store_mb']:.1f} MiB. A shared machine: compare the load averages.",
    ]
    return "\n".join(L), over


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="configs/default.toml")
    ap.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--workers", type=int, default=2)
    args = H.parse_args(ap, argv, quick="a 48-point grid, t_end = 2 s", repeats=(1, 1))
    sets = (QUICK if args.quick else []) + args.sets
    config = str((H.ROOT / args.config) if not os.path.isabs(args.config) else args.config)
    print(f"config {args.config} {' '.join(sets)}")
    load0 = os.getloadavg()[0]
    base, eng = [], []
    with tempfile.TemporaryDirectory(prefix="magpend-overhead-") as tmp:
        for i in range(args.repeats):
            base.append(run_baseline(config, args.workers, sets, Path(tmp), f"base{i}"))
            print(f"  [{i + 1}] evaluate_points  {base[-1]['wall']:.1f} s", flush=True)
            eng.append(run_engine(config, args.workers, sets, Path(tmp), f"engine{i}"))
            print(f"  [{i + 1}] sweep run        {eng[-1]['wall']:.1f} s", flush=True)
    load1 = os.getloadavg()[0]
    for b, e in zip(base, eng, strict=True):
        if b["steps"] != e["steps"] or not e["all_done"]:
            raise RuntimeError(f"the two paths did different work: {b} vs {e}")
    text, _ = report(args.config, sets, args.workers, base, eng, (load0, load1))
    title = "Engine overhead: `sweep run` vs `evaluate_points`"
    H.publish(args, title, text, script="bench_engine_overhead.py")
    return 0


if __name__ == "__main__":
    sys.exit(main())
