"""Throughput of the project's integrator and of `sweep run` against its peers (SPEC section 7).

    python benchmarks/run_all.py            # the full run (`make bench`), appends to RESULTS.md
    python benchmarks/run_all.py --quick    # a smoke run: short horizon, small batches

Every measurement runs in its own child process (``--child``), so that each has its own
environment (XLA_FLAGS, NUMBA_NUM_THREADS), its own compile caches and its own peak RSS. A
child warms up on the batch it measures (two calls: compile + runs; "compile s" is what they
took beyond two timed calls), then times ``--repeats`` calls; all rows run in ``--rounds``
rounds, so that the slow drifts of a shared virtual machine touch every row alike, and the
table reports the median (and the best) of all timed calls, the target ratios with the range
of their per-round values. Before each measurement the parent waits for the rest of the machine
to go quiet (``--max-other-load``) and reruns one that other processes disturbed.

The common currency is trajectory-steps of the full horizon per second: B * (t_end / dt) /
wall. Early-exit peers also report the steps they actually computed (per trajectory, on
average). Cores: JAX programs run on two CPU devices (the batch halved, one thread each;
``--xla_force_host_platform_device_count=2``), numba on NUMBA_NUM_THREADS=2, numpy and scipy
on two forked worker processes (each half of the batch); ``*_1core`` rows use one. XLA:CPU's
vector width matters on AVX-512 machines (``--xla_cpu_prefer_vector_width``): ``project*`` rows
run as the package sets it unless pinned (``*_w256``, ``*_w512``); the hand-fused reference runs
at its best (512 where the CPU has AVX-512).
"""

from __future__ import annotations

import argparse
import datetime as _dt
import itertools
import json
import math
import os
import platform
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
W256 = "--xla_cpu_prefer_vector_width=256"
W512 = "--xla_cpu_prefer_vector_width=512"

#: SPEC section 7: project / peer >= target
TARGETS = {
    "jax_fused": 0.8,
    "diffrax_fixed": 8.0,
    "numba_prange": 2.0,
    "numpy_vec": 10.0,
    "scipy_ivp": 300.0,
}


QUICK_ROWS = (
    "project",
    "jax_fused",
    "jax_fused_ee",
    "diffrax_fixed",
    "diffrax_adaptive",
    "numba_prange",
    "numpy_vec",
    "scipy_ivp",
)

# -- measurement specs ------------------------------------------------------------------------


def best_width() -> str:
    """The XLA:CPU vector width flag the hand-fused reference runs with: 512 bits where the CPU
    has AVX-512 (about 1.4x on this problem), else XLA's default."""
    try:
        avx512 = " avx512f" in Path("/proc/cpuinfo").read_text()
    except OSError:
        avx512 = False
    return W512 if avx512 else ""


def specs(args) -> list[dict]:
    """The measurements: name, peer, batch, cores, extra XLA flags.

    ``project*`` rows without a pinned width run with the package's own settings (as shipped:
    ``kernels`` may choose the vector width itself); ``*_w256`` / ``*_w512`` pin it.
    """
    q = args.quick
    B = args.B or (256 if q else 2048)
    best = best_width()
    rows = [
        ("project", "project", B, 2, ""),
        ("project_1core", "project", B, 1, ""),
        ("project_w256", "project", B, 2, W256),
        ("project_w512", "project", B, 2, W512),
        ("jax_fused", "jax_fused", B, 2, best),
        ("jax_fused_1core", "jax_fused", B, 1, best),
        ("jax_fused_ee", "jax_fused_ee", B, 2, best),
        ("jax_fused_w256", "jax_fused", B, 2, W256),
        ("diffrax_fixed", "diffrax_fixed", 32 if q else 256, 2, ""),
        ("diffrax_fixed_b64", "diffrax_fixed", 16 if q else 64, 2, ""),
        ("diffrax_adaptive", "diffrax_adaptive", 8 if q else 64, 2, ""),
        ("numba_prange", "numba_prange", B, 2, ""),
        ("numpy_vec", "numpy_vec", 64 if q else 512, 2, ""),
        ("scipy_ivp", "scipy_ivp", 2 if q else 8, 2, ""),
    ]
    if q and not args.only:  # the smoke run: one row per peer
        rows = [r for r in rows if r[0] in QUICK_ROWS]
    if args.only:
        keep = set(args.only.split(","))
        rows = [r for r in rows if r[0] in keep or r[0] == "project"]
    return [
        {
            "name": n,
            "peer": p,
            "B": b,
            "cores": c,
            "xla": x,
            "t_end": args.t_end,
            "dt": args.dt,
            "seed": args.seed,
            "repeats": args.repeats,
        }
        for n, p, b, c, x in rows
    ]


def child_env(spec: dict) -> dict:
    env = dict(os.environ)
    cores = spec["cores"]
    flags = [f"--xla_force_host_platform_device_count={cores}"]
    if spec.get("xla"):
        flags.append(spec["xla"])
    env["XLA_FLAGS"] = " ".join(flags)
    env["NUMBA_NUM_THREADS"] = str(cores)
    for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        env[k] = "1"
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), str(HERE), env.get("PYTHONPATH", "")])
    return env


# -- the child --------------------------------------------------------------------------------


def _pool_peer(fn, y0, i0, prob, cores):
    """Run a single-threaded peer on ``cores`` forked processes, each a part of the batch."""
    import multiprocessing as mp

    import numpy as np

    cuts = np.linspace(0, y0.shape[1], cores + 1).astype(int)
    parts = [(y0[:, a:b], i0[a:b]) for a, b in itertools.pairwise(cuts)]
    pool = mp.get_context("fork").Pool(cores)

    def call():
        t = time.perf_counter()
        outs = pool.starmap(_timed_call, [(fn, y, i, prob) for y, i in parts])
        wall = time.perf_counter() - t
        from peers import PeerResult

        res = PeerResult(
            np.concatenate([o[0].labels for o in outs]),
            sum(o[0].steps for o in outs),
            None,
        )
        return res, wall, sum(o[1] for o in outs)

    return call, pool


def _timed_call(fn, y, i, prob):
    c = time.process_time()
    r = fn(y, i, prob)
    return r, time.process_time() - c


def run_child(spec: dict) -> dict:
    """Measure one spec; returns a JSON-able dict (printed as the last stdout line)."""
    import numpy as np
    import peers as PB

    prob = PB.BenchProblem.from_preset(t_end=spec["t_end"], dt=spec["dt"])
    B, cores = spec["B"], spec["cores"]
    y0, i0, _ = PB.make_points(B, spec["seed"], prob)
    fn, _kind = PB.PEERS.get(spec["peer"], (None, None))
    pool = None
    if spec["peer"] == "project":
        fn = PB.project
    if spec["peer"] in ("numpy_vec", "scipy_ivp"):
        pool_call, pool = _pool_peer(fn, y0, i0, prob, cores)

        def call():
            return pool_call()

    else:

        def call():
            t, c = time.perf_counter(), time.process_time()
            r = PB.on_devices(lambda y, i: fn(y, i, prob), y0, i0, cores)
            return r, time.perf_counter() - t, time.process_time() - c

    # warm-up: compile + one run; a second call, because JAX may compile a function again
    # for the second device when two threads first call it at once
    res, first, _ = call()
    _, second, _ = call()
    walls, cpus = [], []
    for _ in range(spec["repeats"]):
        r, w, c = call()
        walls.append(w)
        cpus.append(c)
        if not np.array_equal(r.labels, res.labels):
            raise RuntimeError(f"{spec['name']}: labels changed between repeats")
    if pool is not None:
        pool.close()
        pool.join()
    med = statistics.median(walls)
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    rss_children = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    import re

    width = re.search(r"prefer_vector_width=(\d+)", os.environ.get("XLA_FLAGS", ""))
    is_jax = spec["peer"].startswith(("project", "jax", "diffrax"))
    return dict(
        spec,
        xla_width=(width.group(1) if width else "default") if is_jax else "-",
        walls=walls,
        cpus=cpus,
        first_call=first,
        compile_s=max(first - med, 0.0) + max(second - med, 0.0),
        steps=res.steps,
        labels="".join("1" if v else "0" for v in res.labels),
        peak_rss_mb=max(rss, rss_children) / 1024.0,
    )


# -- the parent -------------------------------------------------------------------------------


def _cpu_busy() -> float:
    """System-wide busy CPU seconds (all cores) so far, from /proc/stat."""
    try:
        with open("/proc/stat") as f:
            vals = [float(v) for v in f.readline().split()[1:]]
    except OSError:
        return math.nan
    idle = vals[3] + (vals[4] if len(vals) > 4 else 0.0)
    return (sum(vals[:8]) - idle) / os.sysconf("SC_CLK_TCK")


def other_load(seconds: float = 1.0) -> float:
    """Cores busy on this machine over the next ``seconds`` (no child of ours running)."""
    b0, t0 = _cpu_busy(), time.perf_counter()
    time.sleep(seconds)
    return (_cpu_busy() - b0) / (time.perf_counter() - t0)


def wait_quiet(max_load: float, timeout: float) -> float:
    """Wait (up to ``timeout`` s) until other processes use less than ``max_load`` cores;
    returns the last load seen. Other users of a shared machine skew every wall time."""
    t_end = time.perf_counter() + timeout
    load = other_load()
    while load > max_load and time.perf_counter() < t_end:
        load = other_load(2.0)
    return load


def run_spec(spec: dict, verbose: bool, quiet: tuple[float, float, int] = (9.0, 0.0, 0)) -> dict:
    """Run one child; adds the CPU the rest of the machine used meanwhile (``other_cores``).

    quiet = (max_load, timeout, retries): before each try wait for other load below
    max_load cores; retry while the load during the run exceeded it.
    """
    max_load, timeout, retries = quiet
    cmd = [sys.executable, str(Path(__file__).resolve()), "--child", "-"]  # the spec on stdin
    best = None
    for attempt in range(retries + 1):
        if timeout > 0:
            wait_quiet(max_load, timeout)
        ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        busy0, t0 = _cpu_busy(), time.perf_counter()
        proc = subprocess.run(
            cmd, input=json.dumps(spec), env=child_env(spec), capture_output=True, text=True
        )
        wall, busy1 = time.perf_counter() - t0, _cpu_busy()
        ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        if proc.returncode != 0:
            tail = proc.stderr.strip().splitlines()[-5:]
            print(f"  {spec['name']}: FAILED (exit {proc.returncode}): " + " | ".join(tail))
            return dict(spec, failed=True, error=" | ".join(tail))
        out = json.loads(proc.stdout.strip().splitlines()[-1])
        own = (ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime)
        out["other_cores"] = max((busy1 - busy0) - own, 0.0) / wall
        out["attempts"] = attempt + 1
        if verbose:
            print(
                f"  {spec['name']:22s} B={spec['B']:5d} median "
                f"{statistics.median(out['walls']):7.3f} s  first call {out['first_call']:6.2f} s"
                f"  other load {out['other_cores']:.2f} cores"
            )
        # other load only ever slows a measurement down: keep the fastest attempt
        if best is None or statistics.median(out["walls"]) < statistics.median(best["walls"]):
            best = out
        if out["other_cores"] <= max_load:
            break
    return best


def machine_info() -> dict:
    import diffrax
    import jax
    import jaxlib
    import numba
    import numpy
    import scipy

    model = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    flags = ""
    try:
        text = Path("/proc/cpuinfo").read_text()
        flags = "avx512f" if " avx512f" in text else ("avx2" if " avx2" in text else "")
    except OSError:
        pass
    try:
        avail = len(os.sched_getaffinity(0))
    except AttributeError:
        avail = os.cpu_count()
    return {
        "cpu": model,
        "simd": flags,
        "cores": avail,
        "python": platform.python_version(),
        "jax": jax.__version__,
        "jaxlib": jaxlib.__version__,
        "numba": numba.__version__,
        "diffrax": diffrax.__version__,
        "numpy": numpy.__version__,
        "scipy": scipy.__version__,
        "load_avg": os.getloadavg(),
    }


def sweep_available() -> str | None:
    """None if `sweep run` can be tried, else why not."""
    import importlib.util

    if importlib.util.find_spec("sweep.engine") is None:
        return "sweep.engine is missing"
    try:
        import sweep.engine  # noqa: F401
    except Exception as err:  # an engine under construction
        return f"sweep.engine does not import ({type(err).__name__}: {err})"
    return None


def sweep_grid(n: int) -> tuple[dict, int]:
    """A grid of about n points over the benchmark ranges: E0 x P0 x Delta0 (a each) x i0."""
    a = next(a for a in (8, 4, 2, 1) if n % a**3 == 0 and n >= a**3)
    grid = {
        "E0": {"start": 5.0, "stop": 40.0, "num": a},
        "P0": {"start": -0.9, "stop": 0.9, "num": a},
        "Delta0": {"start": 0.0, "stop": 2 * math.pi, "num": a, "endpoint": False},
        "i0": {"start": 0.05, "stop": 0.5, "num": n // a**3},
    }
    return grid, a**3 * (n // a**3)


def sweep_config_text(n: int, t_end: float, dt: float, chunk: int, workers: int) -> str:
    grid, _ = sweep_grid(n)
    lines = [
        "[model]",
        'kind = "full"',
        'magnets = "small"',
        "friction_eps = 1e-3",
        "[control]",
        'law = "feedback"',
        "target = 2",
        "[integrator]",
        f"dt = {dt!r}",
        f"t_end = {t_end!r}",
        "[success]",
        "s_reach = 0.9",
        "s_hold = 0.5",
        "e_floor = 0.01",
        "[grid]",
    ]
    for k, v in grid.items():
        if v["num"] == 1:
            lines.append(f"{k} = {v['start']!r}")
        else:
            items = ", ".join(f"{kk} = {json.dumps(vv)}" for kk, vv in v.items())
            lines.append(f"{k} = {{{items}}}")
    lines += ["eta = 0.2", "[run]", f"chunk_points = {chunk}", f"workers = {workers}"]
    return "\n".join(lines) + "\n"


def sweep_command() -> list[str]:
    exe = Path(sys.executable).with_name("sweep")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "sweep.cli"]


def sweep_chunk(args) -> int:
    """chunk_points of the benchmark sweep: SPEC's default 4096 (64 with --quick)."""
    return args.chunk_points or (64 if args.quick else 4096)


def run_sweep(args, n: int, extra_env: dict | None = None, label: str = "sweep_run") -> dict:
    """`sweep run` end to end on a temp config and store, with the workers' persistent
    compilation cache in a fresh directory: first cold (every program compiled), then warm
    (the same command again, programs loaded); plus near-zero-horizon runs of the same grid
    (t_end = 10 dt) for the fixed costs (start-up, dask, compile, store), cold and warm."""
    tmp = Path(tempfile.mkdtemp(prefix="magpend-bench-"))
    out = {"name": label, "B": n}
    try:
        chunk = sweep_chunk(args)
        base_env = dict(os.environ, **(extra_env or {}))
        base_env["PYTHONPATH"] = os.pathsep.join([str(ROOT), base_env.get("PYTHONPATH", "")])
        base_env.pop("JAX_COMPILATION_CACHE_DIR", None)  # the workers' own cache setting
        cache = {"MAGPEND_SWEEP_JAX_CACHE": str(tmp / "jax_cache")}
        cache_fixed = {"MAGPEND_SWEEP_JAX_CACHE": str(tmp / "jax_cache_fixed")}
        runs = [
            ("full", args.t_end, cache),  # cold
            ("warm", args.t_end, cache),
            ("fixed_costs", 10 * args.dt, cache_fixed),  # cold
            ("fixed_costs_warm", 10 * args.dt, cache_fixed),
        ]
        for tag, t_end, more in runs:
            env = dict(base_env, **more)
            cfg = tmp / f"bench_{tag}.toml"
            cfg.write_text(sweep_config_text(n, t_end, args.dt, chunk, 2))
            store = tmp / f"bench_{tag}.zarr"
            cmd = [*sweep_command(), "run", str(cfg), "-o", str(store), "-q", "--workers", "2"]
            busy0, t0 = _cpu_busy(), time.perf_counter()
            ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
            proc = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=tmp)
            wall = time.perf_counter() - t0
            ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)
            own = (ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime)
            if proc.returncode != 0:
                tail = (proc.stderr or proc.stdout).strip().splitlines()[-3:]
                out.update(failed=True, error=f"exit {proc.returncode}: " + " | ".join(tail))
                return out
            out[f"{tag}_wall"] = wall
            if tag == "full":
                out["other_cores"] = max((_cpu_busy() - busy0) - own, 0.0) / wall
                out["cpu_s"] = own
                out["labels"], out["points"] = read_sweep_labels(store)
                out["config"] = cfg.read_text()
            if tag == "warm":
                out["warm_labels"], _ = read_sweep_labels(store)
        out["walls"] = [out["full_wall"]]
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return out


def read_sweep_labels(store: Path):
    import numpy as np
    import xarray as xr

    ds = xr.open_zarr(store)
    st = ds["success"].stack(pt=list(ds["success"].dims)).load()
    pts = {d: np.asarray(st[d].values, np.float64) for d in ("E0", "P0", "Delta0", "i0", "eta")}
    return np.asarray(st.values).astype(bool), pts


def project_on_grid(points: dict, args) -> dict:
    """The project's integrator on the sweep's grid points (child process, 2 cores)."""
    spec = dict(
        name="project_grid",
        peer="project_grid",
        B=len(points["E0"]),
        cores=2,
        xla="",
        t_end=args.t_end,
        dt=args.dt,
        seed=args.seed,
        repeats=1,
        points={k: v.tolist() for k, v in points.items()},
    )
    return run_spec(spec, verbose=False)


def run_child_grid(spec: dict) -> dict:
    import numpy as np
    import peers as PB

    import kernels as K

    prob = PB.BenchProblem.from_preset(t_end=spec["t_end"], dt=spec["dt"])
    pts = {k: np.asarray(v) for k, v in spec["points"].items()}
    y0 = np.asarray(K.state_from_epd(pts["E0"], pts["P0"], pts["Delta0"], 0.0, prob.Omega))
    t = time.perf_counter()
    r = PB.on_devices(lambda y, i: PB.project(y, i, prob), y0, pts["i0"], spec["cores"])
    wall = time.perf_counter() - t
    out = {k: v for k, v in spec.items() if k != "points"}
    return dict(
        out,
        walls=[wall],
        cpus=[math.nan],
        first_call=wall,
        compile_s=math.nan,
        steps=r.steps,
        labels="".join("1" if v else "0" for v in r.labels),
        peak_rss_mb=math.nan,
    )


# -- report -----------------------------------------------------------------------------------


def _labels(s: str):
    import numpy as np

    return np.frombuffer(s.encode(), np.uint8) == ord("1")


def agreement(results: dict[str, dict], args) -> dict[str, dict]:
    """Label agreement of every row with the project's labels (on its first B points), and the
    margins (distance from a threshold) of the disagreeing trajectories."""
    import numpy as np
    import peers as PB

    ref = _labels(results["project"]["labels"])
    prob = PB.BenchProblem.from_preset(t_end=args.t_end, dt=args.dt)
    y0, i0, _ = PB.make_points(len(ref), args.seed, prob)
    out, bad = {}, {}
    for name, r in results.items():
        if r.get("failed") or name.startswith("sweep") or name == "project_grid":
            continue
        lab = _labels(r["labels"])
        n = len(lab)
        diff = np.flatnonzero(lab != ref[:n])
        out[name] = {"n": n, "agree": 1.0 - len(diff) / n, "disagree": diff.tolist()}
        bad[name] = diff
    union = np.unique(np.concatenate([v for v in bad.values()] + [np.zeros(0, int)]))
    if union.size:
        m = PB.margins(y0[:, union], i0[union], prob)
        lookup = dict(zip(union.tolist(), m.tolist(), strict=True))
        for v in out.values():
            v["margins"] = [lookup[j] for j in v["disagree"]]
    return out


def rate(r: dict, n_steps: int, best: bool = False) -> float:
    w = min(r["walls"]) if best else statistics.median(r["walls"])
    return r["B"] * n_steps / w


def merge_rounds(rounds: list[dict[str, dict]]) -> dict[str, dict]:
    """One result per row from several rounds: all walls and CPU times pooled, the worst other
    load, the per-round results kept (``rounds``) for per-round ratios."""
    out = {}
    for name, first in rounds[0].items():
        runs = [r[name] for r in rounds if name in r and not r[name].get("failed")]
        if not runs:
            out[name] = first
            continue
        m = dict(runs[0])
        m["walls"] = [w for r in runs for w in r["walls"]]
        m["cpus"] = [c for r in runs for c in r["cpus"]]
        m["compile_s"] = statistics.median(r["compile_s"] for r in runs)
        m["other_cores"] = max(r["other_cores"] for r in runs)
        m["peak_rss_mb"] = max(r["peak_rss_mb"] for r in runs)
        if any(r["labels"] != m["labels"] for r in runs):
            raise RuntimeError(f"{name}: labels differ between rounds")
        m["rounds"] = runs
        out[name] = m
    return out


def ratio_cell(proj: dict, peer: dict, n_steps: int) -> tuple[float, str]:
    """(ratio of pooled medians, "r [lo-hi]") with the range of the per-round ratios."""
    ratio = rate(proj, n_steps) / rate(peer, n_steps)
    a, b = proj.get("rounds", []), peer.get("rounds", [])
    if len(a) > 1 and len(a) == len(b):
        per = [rate(x, n_steps) / rate(y, n_steps) for x, y in zip(a, b, strict=True)]
        return ratio, f"{ratio:.2f} [{min(per):.2f}-{max(per):.2f}]"
    return ratio, f"{ratio:.2f}"


def build_report(results: dict[str, dict], agree: dict, info: dict, args) -> str:
    n_steps = round(args.t_end / args.dt)
    L = []
    L.append(
        f"Machine: {info['cpu']} ({info['simd']}), {info['cores']} cores available; python "
        f"{info['python']}, jax {info['jax']} (jaxlib {info['jaxlib']}), numba {info['numba']}, "
        f"diffrax {info['diffrax']}, numpy {info['numpy']}, scipy {info['scipy']}; load average "
        f"at start {info['load_avg'][0]:.2f}."
    )
    L.append(
        f"Problem: full model, small magnets, feedback law (22), i0 in [0.05, 0.5] A, RK4 "
        f"dt = {args.dt:g} s, t_end = {args.t_end:g} s ({n_steps} steps), float64, random "
        f"(E0, P0, Delta0) (seed {args.seed}); {args.rounds} round(s) over all rows, each "
        f"{args.repeats} timed repeats after two warm-up calls; median (best) of all."
    )
    L.append("")
    L.append(
        "| run | cores | XLA vector width | B | steps done / traj | wall s median (best) | "
        "Mtraj-steps/s (full horizon) | per CPU-s | compile s | other load (cores) | "
        "peak RSS MB | labels agree |"
    )
    L.append("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for name, r in results.items():
        if name == "project_grid":
            continue
        if r.get("failed"):
            L.append(
                f"| {name} | | | {r.get('B', '')} | failed: {r.get('error', '')[:120]} |" + " |" * 7
            )
            continue
        med, best = statistics.median(r["walls"]), min(r["walls"])
        done = r.get("steps", math.nan) / r["B"] if "steps" in r else math.nan
        a = agree.get(name)
        if name.startswith("sweep"):
            ag = r.get("agree_txt", "")
        elif a is None:
            ag = ""
        else:
            ag = f"{a['agree'] * 100:.2f}% of {a['n']}"
        comp = r.get("compile_s", math.nan)
        cpus = [c for c in r.get("cpus", [r.get("cpu_s", math.nan)]) if c == c]
        per_cpu = r["B"] * n_steps / statistics.median(cpus) / 1e6 if cpus else math.nan
        L.append(
            f"| {name} | {r.get('cores', 2)} | {r.get('xla_width', '')} | {r['B']} | {done:.0f} | "
            f"{med:.3f} ({best:.3f}) | "
            f"{rate(r, n_steps) / 1e6:.2f} | {per_cpu:.2f} | {comp:.1f} | "
            f"{r.get('other_cores', math.nan):.2f} | "
            f"{r.get('peak_rss_mb', math.nan):.0f} | {ag} |"
        )
    L.append("")
    L.append(
        "Ratios project / peer of full-horizon rates (median walls"
        + (f"; [range of the {args.rounds} per-round ratios]" if args.rounds > 1 else "")
        + "), SPEC section 7 targets:"
    )
    L.append("")
    L.append(
        "| peer | target | project integrator (2 cores) | met | `sweep run`, cold cache | met "
        "| `sweep run`, warm cache | met |"
    )
    L.append("|---|---|---|---|---|---|---|---|")
    proj = results.get("project")
    sw = results.get("sweep_run")
    sw_ok = sw is not None and not sw.get("failed")
    for peer, tgt in TARGETS.items():
        r = results.get(peer)
        if r is None or r.get("failed") or proj is None or proj.get("failed"):
            L.append(f"| {peer} | >= {tgt:g} | n/a | | n/a | | n/a | |")
            continue
        ratio, cell = ratio_cell(proj, r, n_steps)
        cells = []
        for key in ("full_wall", "warm_wall"):
            if not sw_ok:
                cells.append("not run | " if sw is None else "not available | ")
                continue
            rs = rate(dict(sw, walls=[sw[key]]), n_steps) / rate(r, n_steps)
            cells.append(f"{rs:.2f} | {'yes' if rs >= tgt else 'NO'}")
        L.append(
            f"| {peer} | >= {tgt:g} | {cell} | {'yes' if ratio >= tgt else 'NO'} | "
            + " | ".join(cells)
            + " |"
        )
    extra = []
    for a, b in (
        ("project_w256", "jax_fused_w256"),
        ("project_w512", "jax_fused"),
        ("project_1core", "jax_fused_1core"),
        ("project", "jax_fused_ee"),
    ):
        ra, rb = results.get(a), results.get(b)
        if ra and rb and not ra.get("failed") and not rb.get("failed"):
            extra.append(f"{a} / {b} = {ratio_cell(ra, rb, n_steps)[1]}")
    if extra:
        L.append("")
        L.append("Same-setting pairs: " + "; ".join(extra) + ".")
    if sw_ok:
        L.append("")
        fixed, fixed_w = sw["fixed_costs_wall"], sw["fixed_costs_warm_wall"]
        cold, warm = sw["full_wall"], sw["warm_wall"]

        def marginal(wall, fix):
            net = wall - fix
            return f"{sw['B'] * n_steps / net / 1e6:.2f}" if net > 0.1 * wall else "n/a"

        L.append(
            f"`sweep run`: {sw['B']} grid points, 2 local workers (one core each), chunk_points "
            f"{sweep_chunk(args)}, the workers' compilation cache in a fresh directory: "
            f"{cold:.2f} s end to end cold ({sw['B'] * n_steps / cold / 1e6:.2f} M "
            f"traj-steps/s), {warm:.2f} s warm, the same command again "
            f"({sw['B'] * n_steps / warm / 1e6:.2f} M traj-steps/s). Fixed costs (the same "
            f"grid at t_end = 10 dt: start-up, dask, compile, store): {fixed:.2f} s cold, "
            f"{fixed_w:.2f} s warm; marginal rate {marginal(cold, fixed)} M traj-steps/s cold, "
            f"{marginal(warm, fixed_w)} warm. Labels vs the project's integrator on the same "
            f"grid points: {sw.get('agree_txt', 'n/a')} (warm run: "
            f"{sw.get('warm_agree_txt', 'n/a')})."
        )
    elif sw is not None:
        L.append("")
        L.append(f"`sweep run`: {sw.get('error', 'not available yet')}")
    L.append("")
    L.append(
        "Label disagreements with the project (index: margin from a threshold, see "
        "`peers.margins`):"
    )
    for name, a in agree.items():
        if a["disagree"]:
            pairs = ", ".join(
                f"{j}: {m:.1e}" for j, m in zip(a["disagree"], a.get("margins", []), strict=False)
            )
            L.append(f"- {name}: {len(a['disagree'])} of {a['n']} ({pairs})")
    if all(not a["disagree"] for a in agree.values()):
        L.append("- none")
    return "\n".join(L)


def append_results(report: str, cmd: str, path: Path) -> None:
    header = (
        "# Benchmark results\n\n"
        "Each section is one run of `benchmarks/run_all.py` (appended, never rewritten): the "
        "machine, the table and the exact command.\n"
    )
    if not path.exists():
        path.write_text(header)
    stamp = _dt.datetime.now().astimezone().strftime("%Y-%m-%d %H:%M %Z")
    with path.open("a") as f:
        f.write(f"\n## Peers and `sweep run` throughput, {stamp}\n\nCommand: `{cmd}`\n\n")
        f.write(report + "\n")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="smoke run: t_end 2 s, small batches")
    ap.add_argument("--B", type=int, help="batch of the JAX, numba and project rows")
    ap.add_argument("--t-end", type=float, help="horizon, s (default 20; 2 with --quick)")
    ap.add_argument("--dt", type=float, default=1e-3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeats", type=int, help="timed repeats per round (default 2; 1 quick)")
    ap.add_argument(
        "--rounds",
        type=int,
        help="rounds over all rows (default 3; 1 quick): slow drifts of a shared machine then "
        "touch every row alike, and the ratios come with their per-round range",
    )
    ap.add_argument("--only", help="comma-separated row names (project always runs)")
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
    ap.add_argument("--results", default=str(HERE / "RESULTS.md"))
    ap.add_argument("--no-append", action="store_true", help="print only (default with --quick)")
    ap.add_argument("--json", help="also write the raw results to this file")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        spec = json.loads(sys.stdin.read() if args.child == "-" else args.child)
        out = run_child_grid(spec) if spec["peer"] == "project_grid" else run_child(spec)
        print(json.dumps(out))
        return 0
    args.t_end = args.t_end or (2.0 if args.quick else 20.0)
    args.repeats = args.repeats or (1 if args.quick else 2)
    args.rounds = args.rounds or (1 if args.quick else 3)
    if args.quiet_timeout is None:
        args.quiet_timeout = 0.0 if args.quick else 120.0
    if args.retries is None:
        args.retries = 0 if args.quick else 2
    sys.path[:0] = [str(ROOT), str(HERE)]
    info = machine_info()
    quiet = (args.max_other_load, args.quiet_timeout, args.retries)
    print(f"machine: {info['cpu']}, {info['cores']} cores, load avg {info['load_avg'][0]:.2f}")
    rounds: list[dict[str, dict]] = []
    for k in range(args.rounds):
        if args.rounds > 1:
            print(f" round {k + 1} of {args.rounds}")
        rounds.append({})
        for spec in specs(args):
            rounds[-1][spec["name"]] = run_spec(spec, verbose=True, quiet=quiet)
            if args.json:  # kept up to date, so that an interrupted run loses nothing measured
                Path(args.json).write_text(json.dumps({"info": info, "rounds": rounds}))
    results = merge_rounds(rounds)
    B = results["project"]["B"]
    if not args.no_sweep:
        why = sweep_available()
        if why:
            print(f"sweep run: not available yet ({why})")
            results["sweep_run"] = {
                "name": "sweep_run",
                "failed": True,
                "B": 0,
                "error": f"not available yet ({why})",
            }
        else:
            n = args.sweep_points or (B if args.quick else 8 * B)
            if args.quiet_timeout > 0:
                wait_quiet(args.max_other_load, args.quiet_timeout)
            try:
                sw = run_sweep(args, n)
            except Exception as err:  # report it, keep the peers' table
                sw = {"name": "sweep_run", "B": n, "failed": True, "error": repr(err)}
            if not sw.get("failed"):
                import numpy as np

                grid_ref = project_on_grid(sw["points"], args)
                if grid_ref.get("failed"):
                    sw["agree_txt"] = (
                        f"n/a (the integrator on the grid failed: {grid_ref['error']})"
                    )
                else:
                    ref = _labels(grid_ref["labels"])
                    agree = float(np.mean(ref == sw["labels"]))
                    sw["agree_txt"] = f"{agree * 100:.2f}% of {len(ref)}"
                    agree_w = float(np.mean(ref == sw["warm_labels"]))
                    sw["warm_agree_txt"] = f"{agree_w * 100:.2f}% of {len(ref)}"
                    sw["steps"] = grid_ref["steps"]
                sw["cores"] = 2
                sw.pop("points")
                sw.pop("labels")
                sw.pop("warm_labels")
                print(
                    f"  sweep_run              {sw['full_wall']:.2f} s end to end cold, "
                    f"{sw['warm_wall']:.2f} s warm (fixed costs {sw['fixed_costs_wall']:.2f} s "
                    f"cold, {sw['fixed_costs_warm_wall']:.2f} s warm), labels {sw['agree_txt']}"
                )
            else:
                print(f"  sweep_run: failed: {sw.get('error')}")
            results["sweep_run"] = sw
    agree = agreement(results, args)
    report = build_report(results, agree, info, args)
    print()
    print(report)
    if args.json:
        Path(args.json).write_text(json.dumps({"info": info, "results": results}, default=str))
    if not (args.no_append or args.quick):
        # the command as run, machine paths (a scratch --json file) reduced to their names
        words = [
            f"<scratch>/{Path(w).name}" if os.path.isabs(w) else w for w in (argv or sys.argv[1:])
        ]
        cmd = " ".join(["python benchmarks/run_all.py", *words])
        append_results(report, cmd, Path(args.results))
        print(f"\nappended to {Path(args.results).relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
