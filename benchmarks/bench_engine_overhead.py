"""What the sweep engine costs on top of the integrator: `sweep run` end to end against
`sweep.batch.evaluate_points` alone, on the same points, chunks and number of processes.

    python benchmarks/bench_engine_overhead.py                 # the default job (2 workers)
    python benchmarks/bench_engine_overhead.py --quick         # a smaller grid, t_end = 5 s
    python benchmarks/bench_engine_overhead.py --config C --set grid.E0=20.0 --repeats 3

Both paths run as fresh child processes, timed from outside (interpreter start to exit):

- ``evaluate_points``: a spawn ``multiprocessing.Pool`` of W processes, each evaluating whole
  chunks (the engine's chunks, padded to the same capacity), results dropped: the integrator
  with its imports and compiles, and nothing else;
- ``sweep run``: the real CLI with W local Dask workers: cluster start, zarr template, one
  task per chunk writing its region and its done block, progress and the final report.

Throughput is trajectory-steps per second, counting the RK4 steps each trajectory actually
took (sum of t_stop/dt: early exit included), the same number for both paths. The two paths
alternate (base, sweep, base, sweep, ...) so that the load of a shared machine hits both; the
table shows the best of the repeats. Appends the table to benchmarks/RESULTS.md.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
QUICK = ["grid.E0={start = 5.0, stop = 40.0, num = 4}", "integrator.t_end=5.0"]


def _env() -> dict[str, str]:
    """Child environment: the repo on the path and the workers' compilation cache in a fresh
    directory, so both paths compile everything they run (cold, like for like)."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")])
    env["MAGPEND_SWEEP_JAX_CACHE"] = tempfile.mkdtemp(prefix="magpend-bench-cache-")
    return env


def _sets(sets: list[str]) -> list[str]:
    return [a for s in sets for a in ("--set", s)]


# -- the baseline child -----------------------------------------------------------------------


def _eval_chunk(job):
    """One chunk through evaluate_points, as a pool task: returns (steps, seconds)."""
    import numpy as np

    from sweep.batch import evaluate_points

    cfg, grid, chunk = job
    t0 = time.perf_counter()
    out = evaluate_points(
        cfg, grid.points(chunk), pad_to=grid.capacity, early_exit=cfg.integrator.early_exit
    )
    steps = int(np.rint(np.asarray(out["t_stop"], np.float64) / cfg.integrator.dt).sum())
    return steps, time.perf_counter() - t0


def _pool_init(cores):
    """Set a pool process up as a sweep worker is: one core of its own (taken from the
    queue before JAX starts), float64, the compilation cache of $MAGPEND_SWEEP_JAX_CACHE."""
    from sweep.tasks import setup_worker_process

    setup_worker_process(cores.get())


def child_baseline(config: str, workers: int, sets: list[str]) -> None:
    import multiprocessing as mp

    from sweep.config import load_config
    from sweep.grid import Grid

    cfg = load_config(config, sets)
    grid = Grid.from_config(cfg)
    jobs = [(cfg, grid, c) for c in grid.chunk_ids()]
    from sweep.tasks import local_cores

    ctx = mp.get_context("spawn")
    cores = ctx.Queue()
    for core in local_cores(workers) or [None] * workers:
        cores.put(core)
    with ctx.Pool(workers, initializer=_pool_init, initargs=(cores,)) as pool:
        res = list(pool.imap_unordered(_eval_chunk, jobs, chunksize=1))
    print(
        json.dumps(
            {
                "points": grid.size,
                "chunks": grid.n_chunks,
                "steps": sum(s for s, _ in res),
                "task_s": sum(t for _, t in res),
            }
        )
    )


# -- the parent -------------------------------------------------------------------------------


def run_baseline(config: str, workers: int, sets: list[str]) -> dict:
    cmd = [sys.executable, __file__, "--child-baseline", config, str(workers), *sets]
    env = _env()
    t0 = time.perf_counter()
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=ROOT)
    wall = time.perf_counter() - t0
    shutil.rmtree(env["MAGPEND_SWEEP_JAX_CACHE"], ignore_errors=True)
    if r.returncode:
        raise RuntimeError(f"baseline failed: {r.stderr.strip()[-2000:]}")
    return dict(json.loads(r.stdout.strip().splitlines()[-1]), wall=wall)


def run_engine(config: str, workers: int, sets: list[str], tmp: Path) -> dict:
    import numpy as np
    import xarray as xr

    store = tmp / "bench.zarr"
    shutil.rmtree(store, ignore_errors=True)
    cmd = [sys.executable, "-m", "sweep.cli", "run", config, "-o", str(store), "-q"]
    cmd += ["--workers", str(workers), *_sets(sets)]
    env = _env()
    t0 = time.perf_counter()
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=ROOT)
    wall = time.perf_counter() - t0
    shutil.rmtree(env["MAGPEND_SWEEP_JAX_CACHE"], ignore_errors=True)
    if r.returncode:
        raise RuntimeError(f"sweep run failed: {r.stderr.strip()[-2000:]}")
    ds = xr.open_zarr(store)
    dt = float(ds.attrs["dt"])
    steps = int(np.rint(ds.t_stop.values / dt).sum())
    task_s = sum(
        float(line.split(" points in ")[1].split(" s")[0])
        for line in r.stdout.splitlines()
        if line.startswith("chunk ")
    )
    out = {
        "points": int(ds.done.size),
        "chunks": sum(1 for line in r.stdout.splitlines() if line.startswith("chunk ")),
        "steps": steps,
        "task_s": task_s,
        "wall": wall,
        "store_mb": sum(p.stat().st_size for p in store.rglob("*") if p.is_file()) / 2**20,
        "all_done": bool(np.all(ds.done.values == 1)),
    }
    shutil.rmtree(store, ignore_errors=True)
    return out


def machine() -> dict:
    model = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {
        "cpu": model,
        "cores": os.cpu_count(),
        "usable_cores": len(os.sched_getaffinity(0)),
        "python": platform.python_version(),
    }


def report(cfg_name: str, sets, workers: int, base: list[dict], eng: list[dict], m, load):
    b = min(base, key=lambda r: r["wall"])
    e = min(eng, key=lambda r: r["wall"])
    rows = [
        (f"`evaluate_points` alone ({workers} spawned processes, no store)", b),
        (f"`sweep run` ({workers} local Dask workers, zarr writes)", e),
    ]
    L = [
        f"Machine: {m['cpu']}, {m['cores']} cores ({m['usable_cores']} usable), Python "
        f"{m['python']}; load average {load[0]:.2f} before, {load[1]:.2f} after.",
        f"Workload: `{cfg_name}`" + (f" with `{' '.join(sets)}`" if sets else "") + f": "
        f"{b['points']:,} points in {b['chunks']} chunks, {b['steps']:.3e} trajectory-steps "
        "(RK4 steps actually taken, early exit included).",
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


def append_results(text: str, cmd: str, path: Path) -> None:
    if not path.exists():
        path.write_text(
            "# Benchmark results\n\nEach section is one benchmark run, appended (never "
            "rewritten): the machine, the table and the exact command.\n"
        )
    stamp = _dt.datetime.now().astimezone().strftime("%Y-%m-%d %H:%M %Z")
    with path.open("a") as f:
        f.write(f"\n## Engine overhead: `sweep run` vs `evaluate_points`, {stamp}\n\n")
        f.write(f"Command: `{cmd}`\n\n{text}\n")


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "--child-baseline":
        child_baseline(argv[1], int(argv[2]), argv[3:])
        return 0
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="configs/default.toml")
    ap.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--quick", action="store_true", help="E0 x 4 values, t_end = 5 s")
    ap.add_argument("--results", default=str(HERE / "RESULTS.md"))
    ap.add_argument("--no-append", action="store_true")
    args = ap.parse_args(argv)
    sets = (QUICK if args.quick else []) + args.sets
    m = machine()
    print(f"machine: {m['cpu']}, {m['cores']} cores; config {args.config} {' '.join(sets)}")
    load0 = os.getloadavg()[0]
    base, eng = [], []
    with tempfile.TemporaryDirectory(prefix="magpend-overhead-") as tmp:
        for i in range(args.repeats):
            base.append(run_baseline(args.config, args.workers, sets))
            print(f"  [{i + 1}] evaluate_points  {base[-1]['wall']:.1f} s", flush=True)
            eng.append(run_engine(args.config, args.workers, sets, Path(tmp)))
            print(f"  [{i + 1}] sweep run        {eng[-1]['wall']:.1f} s", flush=True)
    load1 = os.getloadavg()[0]
    for b, e in zip(base, eng, strict=True):
        if b["steps"] != e["steps"] or not e["all_done"]:
            raise RuntimeError(f"the two paths did different work: {b} vs {e}")
    text, _ = report(args.config, sets, args.workers, base, eng, m, (load0, load1))
    print()
    print(text)
    if not args.no_append:
        cmd = "python benchmarks/bench_engine_overhead.py " + " ".join(
            f"'{a}'" if " " in a else a for a in argv
        )
        append_results(text, cmd.strip(), Path(args.results))
        print(f"\nappended to {Path(args.results).relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
