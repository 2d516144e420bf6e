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
import math
import os
import statistics
import sys
import tempfile
import time
import traceback
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import _harness as H

HERE = H.HERE
ROOT = H.ROOT
#: 128-bit vectors (xmm, 2 float64 lanes per instruction, FMA kept): a proxy for the FP width
#: of 128-bit units such as a first-generation Zen's (RESULTS L53), not such a CPU
W128 = "--xla_cpu_prefer_vector_width=128"
W256 = "--xla_cpu_prefer_vector_width=256"
W512 = "--xla_cpu_prefer_vector_width=512"
BEST = "best"  # a row's XLA flag: the hand-fused reference's best width on this CPU

#: row name -> (peer, batch (None: the common --B), batch with --quick, cores, XLA flag)
ROWS: dict[str, tuple[str, int | None, int | None, int, str]] = {
    "project": ("project", None, None, 2, ""),
    "project_1core": ("project", None, None, 1, ""),
    "project_w128": ("project", None, None, 2, W128),
    "project_w256": ("project", None, None, 2, W256),
    "project_w512": ("project", None, None, 2, W512),
    "project_1step": ("project_1step", None, None, 2, ""),
    "project_labels": ("project_labels", None, None, 2, ""),
    "jax_fused": ("jax_fused", None, None, 2, BEST),
    "jax_fused_1core": ("jax_fused", None, None, 1, BEST),
    "jax_fused_ee": ("jax_fused_ee", None, None, 2, BEST),
    "jax_fused_w256": ("jax_fused", None, None, 2, W256),
    "jax_fused_sqrt": ("jax_fused_sqrt", None, None, 2, BEST),
    "diffrax_fixed": ("diffrax_fixed", 256, 32, 2, ""),
    "diffrax_fixed_sqrt": ("diffrax_fixed_sqrt", 256, 32, 2, ""),
    "diffrax_fixed_b64": ("diffrax_fixed", 64, 16, 2, ""),
    "diffrax_adaptive": ("diffrax_adaptive", 64, 8, 2, ""),
    "numba_prange": ("numba_prange", None, None, 2, ""),
    "numpy_vec": ("numpy_vec", 512, 64, 2, ""),
    "scipy_ivp": ("scipy_ivp", 8, 2, 2, ""),
}

#: peer -> the target peer whose reference it may be (its variants: early exit, Q written as
#: sqrt and divide, peers.Q_FORMS): each target compares with the fastest of them
FAMILY = {
    "jax_fused_ee": "jax_fused",
    "jax_fused_sqrt": "jax_fused",
    "diffrax_fixed_sqrt": "diffrax_fixed",
}

#: the rows of a smoke run: one per peer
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

#: single-threaded peers: run on ``cores`` spawned processes, each a part of the batch
POOLED = ("numpy_vec", "scipy_ivp")

#: how the JAX rows (project, jax_*, diffrax_*) of several cores run: "procs", one spawned
#: process per core, pinned to it before JAX starts, each a part of the batch (as `sweep run`
#: runs its workers: one thread each); "devices", one process with that many XLA CPU devices
#: (``peers.on_devices``), the method of RESULTS L1-L40: there XLA:CPU splits fusions of every
#: step over the process's shared intra-op pool (RESULTS L41)
JAX_PARALLEL = ("procs", "devices")

#: pairs measured at the same settings (project row, hand-fused row)
SAME_SETTING = (
    ("project_w256", "jax_fused_w256"),
    ("project_w512", "jax_fused"),
    ("project_1core", "jax_fused_1core"),
    ("project", "jax_fused_ee"),
)


def targets(machine: H.Machine) -> dict[str, float]:
    """SPEC section 7, project integrator / peer >= target, for this CPU's kind: on 128-bit FP
    units (first-generation Zen) the numba target is 1.2, elsewhere 2."""
    narrow = machine.fp_bits == 128
    return {
        "jax_fused": 1.2,
        "diffrax_fixed": 4.0,
        "numba_prange": 1.2 if narrow else 2.0,
        "numpy_vec": 10.0,
        "scipy_ivp": 300.0,
    }


def sweep_targets(machine: H.Machine) -> dict[str, float]:
    """SPEC section 7 for `sweep run` end to end: / numba >= 1.5 on a 65k-point grid (1.0 on
    128-bit FP units); ``cold_over_warm``: a cold 16k-point sweep within 1.5 x the warm one."""
    return {"numba_prange": 1.0 if machine.fp_bits == 128 else 1.5, "cold_over_warm": 1.5}


def best_width(machine: H.Machine) -> str:
    """The XLA vector-width flag of the hand-fused reference: 512 bits where the CPU has
    AVX-512F and no ISA limit below it, else XLA's default."""
    limited = machine.xla_max_isa and not machine.xla_max_isa.upper().startswith("AVX512")
    return W512 if "AVX-512F" in machine.isa and not limited else ""


# -- the benchmark config ---------------------------------------------------------------------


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


def bench_config_text(n: int, t_end: float, dt: float, chunk: int, workers: int) -> str:
    """The benchmark's sweep config: full model, small magnets, feedback (22), n grid points."""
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


# -- the child: rows measured in one process --------------------------------------------------


def _timed_part(peer: str, y0, i0, prob):
    """One part of a pooled peer's batch, in a pool process: (result, CPU seconds)."""
    import peers as PB

    c = time.process_time()
    r = PB.PEERS[peer][0](y0, i0, prob)
    return r, time.process_time() - c


def _is_jax(peer: str) -> bool:
    return peer.startswith(("project", "jax", "diffrax"))


def _pin_jax_process(core: int) -> None:
    """Pool initializer of a JAX part: pin this process to ``core`` and start JAX with one CPU
    device (the parent's device count dropped), before any task imports JAX."""
    os.sched_setaffinity(0, {core})
    flags = [f for f in os.environ.get("XLA_FLAGS", "").split()
             if not f.startswith("--xla_force_host_platform_device_count")]  # fmt: skip
    os.environ["XLA_FLAGS"] = " ".join(flags)
    H.jax_process()


def _timed_jax_part(peer: str, y0, i0, prob):
    """One part of a JAX row's batch, in its pinned process: (result, CPU seconds)."""
    import peers as PB

    fn = PB.project if peer == "project" else PB.PEERS[peer][0]
    c = time.process_time()
    r = fn(y0, i0, prob)
    return r, time.process_time() - c


def _pinned_pools(spec: dict, prob, y0, i0):
    """(call, close) of a JAX row on one pinned process per core (JAX_PARALLEL "procs")."""
    import itertools
    import multiprocessing as mp

    import numpy as np
    import peers as PB

    peer, cores = spec["peer"], spec["cores"]
    mine = sorted(os.sched_getaffinity(0))
    if len(mine) < cores:
        raise RuntimeError(f"{spec['name']}: {cores} cores asked, this process may use {mine}")
    ctx = mp.get_context("spawn")
    pools = [ctx.Pool(1, initializer=_pin_jax_process, initargs=(c,)) for c in mine[:cores]]
    cuts = np.linspace(0, y0.shape[1], cores + 1).astype(int)
    parts = [(peer, y0[:, a:b], i0[a:b], prob) for a, b in itertools.pairwise(cuts)]

    def pooled():
        t = time.perf_counter()
        jobs = zip(pools, parts, strict=True)
        futures = [pool.apply_async(_timed_jax_part, part) for pool, part in jobs]
        outs = [f.get() for f in futures]
        wall = time.perf_counter() - t
        labels = np.concatenate([o[0].labels for o in outs])
        res = PB.PeerResult(labels, sum(o[0].steps for o in outs), None)
        return res, wall, sum(o[1] for o in outs)

    def close():
        for pool in pools:
            pool.close()
            pool.join()

    return pooled, close


def _timer(spec: dict, prob, y0, i0):
    """(call, close): call() -> (PeerResult, wall s, CPU s) of one batch of the row's peer."""
    import numpy as np
    import peers as PB

    peer, cores = spec["peer"], spec["cores"]
    if _is_jax(peer) and cores > 1 and spec.get("jax_parallel", "procs") == "procs":
        return _pinned_pools(spec, prob, y0, i0)
    if peer in POOLED:
        import itertools
        import multiprocessing as mp

        cuts = np.linspace(0, y0.shape[1], cores + 1).astype(int)
        parts = [(peer, y0[:, a:b], i0[a:b], prob) for a, b in itertools.pairwise(cuts)]
        pool = mp.get_context("spawn").Pool(cores)

        def pooled():
            t = time.perf_counter()
            outs = pool.starmap(_timed_part, parts)
            wall = time.perf_counter() - t
            labels = np.concatenate([o[0].labels for o in outs])
            res = PB.PeerResult(labels, sum(o[0].steps for o in outs), None)
            return res, wall, sum(o[1] for o in outs)

        def close():
            pool.close()
            pool.join()

        return pooled, close

    fn = PB.project if peer == "project" else PB.PEERS[peer][0]
    threads = None
    if peer.startswith("numba"):
        import numba

        threads = numba

    def direct():
        if threads is not None:
            threads.set_num_threads(cores)
        t, c = time.perf_counter(), time.process_time()
        r = PB.on_devices(lambda y, i: fn(y, i, prob), y0, i0, cores)
        return r, time.perf_counter() - t, time.process_time() - c

    return direct, lambda: None


#: peer -> its one-step XLA cost per trajectory (``_harness.xla_cost``), for --cost
def _step_costs():
    import peers as PB

    return {"jax_fused": PB.jax_fused_step_cost, "jax_fused_ee": PB.jax_fused_step_cost}


def measure(payload: dict) -> dict:
    """Child side: time the rows of ``payload`` in this process, in rounds.

    payload: rows (specs: name, peer, B, cores), config (path) and sets (its --set overrides),
    seed, rounds, repeats, cost (bool). Every row warms up (two calls) before the first round;
    each round times ``repeats`` calls of every row in turn. Returns {"machine": the
    Machine as this process sees it, "rows": {name: result}}; a result has round_walls and
    round_cpus (per round), walls and cpus (all), first_call, compile_s, steps, labels ("0"/"1"
    per trajectory), xla_width, peak_rss_mb (NaN when several rows share the process) and, with
    cost, the XLA cost per trajectory-step where the peer has a step function.
    """
    import resource

    import numpy as np
    import peers as PB

    from sweep.config import load_config

    H.jax_process()
    prob = PB.BenchProblem.from_config(load_config(payload["config"], payload.get("sets", [])))
    specs = payload["rows"]
    y0, i0, _ = PB.make_points(max(s["B"] for s in specs), payload["seed"], prob)
    timers, closers, out, ref = {}, [], {}, {}
    try:
        for s in specs:
            timers[s["name"]], close = _timer(s, prob, y0[:, : s["B"]], i0[: s["B"]])
            closers.append(close)
        for s in specs:  # compile + one run; a second call, because JAX may compile again for
            # the second device when two threads first call a function at once
            res, first, _ = timers[s["name"]]()
            _, second, _ = timers[s["name"]]()
            ref[s["name"]] = res.labels
            out[s["name"]] = dict(
                s, first_call=first, second_call=second, steps=res.steps, round_walls=[],
                round_cpus=[], labels="".join("1" if v else "0" for v in res.labels),
            )  # fmt: skip
        for _ in range(payload["rounds"]):
            for s in specs:
                walls, cpus = [], []
                for _ in range(payload["repeats"]):
                    r, w, c = timers[s["name"]]()
                    if not np.array_equal(r.labels, ref[s["name"]]):
                        raise RuntimeError(f"{s['name']}: labels changed between repeats")
                    walls.append(w)
                    cpus.append(c)
                out[s["name"]]["round_walls"].append(walls)
                out[s["name"]]["round_cpus"].append(cpus)
    finally:
        for close in closers:
            close()
    xla = os.environ.get("XLA_FLAGS", "")  # as kernels left it: the flags in effect
    width = H.xla_flag(xla, "xla_cpu_prefer_vector_width") or "default"
    rss = max(
        resource.getrusage(resource.RUSAGE_SELF).ru_maxrss,
        resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss,
    )
    costs = _step_costs() if payload.get("cost") else {}
    for r in out.values():
        r["walls"] = [w for ws in r["round_walls"] for w in ws]
        r["cpus"] = [c for cs in r["round_cpus"] for c in cs]
        med = statistics.median(r["walls"])
        r["compile_s"] = max(r.pop("first_call") - med, 0.0) + max(r.pop("second_call") - med, 0)
        is_jax = _is_jax(r["peer"])
        r["xla_width"] = width if is_jax else "-"
        r["peak_rss_mb"] = rss / 1024.0 if len(out) == 1 else math.nan
        if r["peer"] in costs:
            r["cost"] = costs[r["peer"]](prob)
    return {"machine": H.Machine.current().to_dict(), "rows": out}


def labels_on_grid(payload: dict) -> dict:
    """Child side: the project's integrator on every point of the config's grid (store order,
    C order over the dims), 2 CPU devices: labels ("0"/"1") and steps taken."""
    import numpy as np
    import peers as PB

    import kernels as K
    from sweep.config import load_config

    H.jax_process()
    cfg = load_config(payload["config"], payload.get("sets", []))
    prob = PB.BenchProblem.from_config(cfg)
    coords = cfg.grid_coords()
    extra = [d for d, v in coords.items() if d not in ("E0", "P0", "Delta0", "i0") and len(v) > 1]
    if extra:
        raise ValueError(f"the benchmark grid may sweep only E0, P0, Delta0, i0; it sweeps {extra}")
    mesh = dict(zip(coords, np.meshgrid(*coords.values(), indexing="ij"), strict=True))
    pts = {k: v.ravel() for k, v in mesh.items()}
    y0 = np.asarray(K.state_from_epd(pts["E0"], pts["P0"], pts["Delta0"], 0.0, prob.Omega))
    r = PB.on_devices(lambda y, i: PB.project(y, i, prob), y0, pts["i0"], payload["cores"])
    return {"labels": "".join("1" if v else "0" for v in r.labels), "steps": r.steps}


def margins_at(payload: dict) -> list[float]:
    """Child side: ``peers.margins`` of the benchmark points at ``payload["idx"]``."""
    import numpy as np
    import peers as PB

    from sweep.config import load_config

    H.jax_process()
    prob = PB.BenchProblem.from_config(load_config(payload["config"], payload.get("sets", [])))
    y0, i0, _ = PB.make_points(payload["n"], payload["seed"], prob)
    idx = np.asarray(payload["idx"], int)
    return PB.margins(y0[:, idx], i0[idx], prob).tolist()


# -- the parent -------------------------------------------------------------------------------


def _labels(s: str):
    import numpy as np

    return np.frombuffer(s.encode(), np.uint8) == ord("1")


@dataclass
class Comparison:
    """Rows measured on one machine: ratios of the project's full-horizon rate to each peer's.

    machine: as the measuring process saw it; n_steps: steps of the full horizon; rows:
    {name: result of ``measure``}; sweep: the `sweep run` results, if run; agree: label
    agreement of each row with the project; registers: under an ISA limit, the widest vector
    registers of code compiled under it (``_harness.vector_registers``).
    """

    machine: H.Machine
    n_steps: int
    rows: dict[str, dict]
    sweep: dict | None = None
    agree: dict[str, dict] = field(default_factory=dict)
    registers: dict | None = None

    def ok(self, name: str) -> bool:
        r = self.rows.get(name)
        return r is not None and not r.get("failed")

    def rate(self, name: str, walls: Sequence[float] | None = None) -> float:
        """Trajectory-steps of the full horizon per second (median wall)."""
        r = self.rows[name]
        return r["B"] * self.n_steps / statistics.median(walls or r["walls"])

    def reference(self, peer: str) -> str | None:
        """The fastest 2-core row of ``peer`` or of its variants (``FAMILY``): the peer at its
        best on this CPU, or None."""
        names = [
            n
            for n, r in self.rows.items()
            if self.ok(n)
            and FAMILY.get(r["peer"], r["peer"]) == peer
            and r["cores"] == 2
            and n != "project"
        ]
        return max(names, key=self.rate, default=None)

    def ratio(self, name: str, of: str = "project") -> tuple[float, list[float]]:
        """(rate(of) / rate(name), the per-round ratios where both have the same rounds)."""
        value = self.rate(of) / self.rate(name)
        a, b = self.rows[of]["round_walls"], self.rows[name]["round_walls"]
        per = []
        if len(a) > 1 and len(a) == len(b):
            per = [self.rate(of, x) / self.rate(name, y) for x, y in zip(a, b, strict=True)]
        return value, per

    @property
    def targets(self) -> dict[str, float]:
        return targets(self.machine)

    @property
    def ratios(self) -> dict[str, float]:
        """{peer: project / the peer's reference row} for every target peer that was run."""
        if not self.ok("project"):
            return {}
        out = {}
        for peer in self.targets:
            ref = self.reference(peer)
            if ref is not None:
                out[peer] = self.ratio(ref)[0]
        return out

    def markdown(self) -> str:
        return build_report(self)


def _cell(value: float, per: list[float]) -> str:
    return f"{value:.2f} [{min(per):.2f}-{max(per):.2f}]" if per else f"{value:.2f}"


def build_report(c: Comparison) -> str:
    """The rows table, the target ratios, the same-setting pairs, `sweep run`, disagreements."""
    first = next(iter(c.rows.values()))
    n_steps = c.n_steps
    L = [
        f"Problem: full model, feedback law (22), the rig of the benchmark config, i0 in "
        f"[0.05, 0.5] A, RK4 dt = {first['dt']:g} s, t_end = {first['t_end']:g} s ({n_steps} "
        f"steps), float64, random (E0, P0, Delta0) (seed {first['seed']}); "
        f"{len(first.get('round_walls', [])) or 1} round(s) over all rows, each "
        f"{first['repeats']} timed repeats after two warm-up calls; median (best) of all. "
        + (
            "JAX rows of 2 cores: two XLA CPU devices in one process (--jax-parallel devices)."
            if first.get("jax_parallel") == "devices"
            else "JAX rows of 2 cores: one process per core, pinned before JAX starts, each "
            "half of the batch (as `sweep run`'s workers)."
        ),
        "",
        "| run | cores | XLA vector width | B | steps done / traj | wall s median (best) | "
        "Mtraj-steps/s (full horizon) | per CPU-s | compile s | other load (cores) | "
        "peak RSS MB | labels agree |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, r in c.rows.items():
        if r.get("failed"):
            L.append(
                f"| {name} | | | {r.get('B', '')} | failed: {r.get('error', '')[:160]} |" + " |" * 7
            )
            continue
        med, best = statistics.median(r["walls"]), min(r["walls"])
        cpus = [x for x in r.get("cpus", []) if x == x]
        per_cpu = r["B"] * n_steps / statistics.median(cpus) / 1e6 if cpus else math.nan
        a = c.agree.get(name)
        ag = f"{a['agree'] * 100:.2f}% of {a['n']}" if a else ""
        L.append(
            f"| {name} | {r['cores']} | {r.get('xla_width', '')} | {r['B']} | "
            f"{r['steps'] / r['B']:.0f} | {med:.3f} ({best:.3f}) | {c.rate(name) / 1e6:.2f} | "
            f"{per_cpu:.2f} | {r.get('compile_s', math.nan):.1f} | "
            f"{r.get('other_cores', math.nan):.2f} | {r.get('peak_rss_mb', math.nan):.0f} | {ag} |"
        )
    sw = c.sweep if c.sweep and not c.sweep.get("failed") else None
    st = sweep_targets(c.machine)
    L += [
        "",
        "Ratios project / peer of full-horizon rates (median walls; [range of the per-round "
        f"ratios]) against the peer's fastest 2-core row, SPEC section 7 targets for this CPU "
        f"kind ({c.machine.kind}):",
        "",
        "| peer (reference row) | target | project integrator (2 cores) | met | "
        "`sweep run`, cold cache | `sweep run`, warm cache | `sweep run` target | met |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for peer, tgt in c.targets.items():
        ref = c.reference(peer)
        if ref is None or not c.ok("project"):
            L.append(f"| {peer} | >= {tgt:g} | not run | | | | | |")
            continue
        value, per = c.ratio(ref)
        cells = ["not run", "not run"]
        met_sw, tgt_sw = "", st.get(peer)
        if sw:
            rs = [sw["B"] * n_steps / sw[k] / c.rate(ref) for k in ("cold_wall", "warm_wall")]
            cells = [f"{x:.2f}" for x in rs]
            if tgt_sw is not None:
                met_sw = "yes" if min(rs) >= tgt_sw else "NO"
        L.append(
            f"| {peer} ({ref}) | >= {tgt:g} | {_cell(value, per)} | "
            f"{'yes' if value >= tgt else 'NO'} | {cells[0]} | {cells[1]} | "
            f"{'>= ' + format(tgt_sw, 'g') if tgt_sw is not None else '-'} | {met_sw} |"
        )
    extra = [
        f"{a} / {b} = {_cell(*c.ratio(b, of=a))}" for a, b in SAME_SETTING if c.ok(a) and c.ok(b)
    ]
    if extra:
        L += ["", "Same-setting pairs: " + "; ".join(extra) + "."]
    if c.registers:
        L += [
            "",
            f"ISA limit ({c.machine.limit_text()}) checked: the widest vector registers in "
            f"code compiled under it are {c.registers.get('xla')} (XLA) and "
            f"{c.registers.get('numba')} (numba); zmm = 512-bit, ymm = 256, xmm = 128.",
        ]
    costs = {n: r["cost"] for n, r in c.rows.items() if r.get("cost")}
    if costs:
        L += ["", "XLA cost analysis of one RK4 step, per trajectory: " + "; ".join(
            f"{n}: {v.get('flops', math.nan):.0f} flops, {v.get('transcendentals', math.nan):.0f} "
            f"transcendentals, {v.get('bytes accessed', math.nan):.0f} bytes"
            for n, v in costs.items()
        ) + "."]  # fmt: skip
    if sw:
        cold, warm = sw["cold_wall"], sw["warm_wall"]
        fixed, fixed_w = sw["fixed_cold_wall"], sw["fixed_warm_wall"]

        def marginal(wall, fix):
            net = wall - fix
            return f"{sw['B'] * n_steps / net / 1e6:.2f}" if net > 0.1 * wall else "n/a"

        cw, cw_max = cold / warm, st["cold_over_warm"]
        per = [c_ / w_ for c_, w_ in zip(sw.get("cold_walls", []), sw.get("warm_walls", []),
                                         strict=True)]  # fmt: skip
        cw_range = (
            f" [{min(per):.2f}-{max(per):.2f}] over {len(per)} rounds" if len(per) > 1 else ""
        )
        if sw["B"] == 16384:
            cw_txt = f"target <= {cw_max:g} at 16k points: {'yes' if cw <= cw_max else 'NO'}"
        else:
            cw_txt = f"the target <= {cw_max:g} holds at 16k points, not judged at {sw['B']}"
        L += [
            "",
            f"`sweep run`: {sw['B']} grid points, {sw['workers']} local workers (one core each), "
            f"chunk_points {sw['chunk']}, the workers' compilation cache in a fresh directory "
            f"(medians of {len(sw.get('cold_walls', [cold]))} rounds): "
            f"{cold:.2f} s end to end cold ({sw['B'] * n_steps / cold / 1e6:.2f} M traj-steps/s), "
            f"{warm:.2f} s warm, the same command again ({sw['B'] * n_steps / warm / 1e6:.2f} M "
            f"traj-steps/s); cold / warm = {cw:.2f}{cw_range} ({cw_txt}). Fixed costs "
            f"(the same grid at t_end = 10 dt: start-up, dask, compile, store): {fixed:.2f} s "
            f"cold, {fixed_w:.2f} s warm; marginal rate {marginal(cold, fixed)} M traj-steps/s "
            f"cold, {marginal(warm, fixed_w)} warm. Most other load during a run: "
            f"{sw['other_cores']:.2f} cores. Labels vs the project's integrator on the same grid "
            f"points: {sw.get('agree_txt', 'n/a')} (warm run: {sw.get('warm_agree_txt', 'n/a')}).",
        ]
    elif c.sweep is not None:
        L += ["", f"`sweep run`: {c.sweep.get('error', 'not available')}"]
    L += [
        "",
        "Label disagreements with the project (index: margin from a threshold, see "
        "`peers.margins`):",
    ]
    bad = [(n, a) for n, a in c.agree.items() if a["disagree"]]
    for name, a in bad:
        pairs = ", ".join(
            f"{j}: {m:.1e}" for j, m in zip(a["disagree"], a.get("margins", []), strict=False)
        )
        L.append(f"- {name}: {len(a['disagree'])} of {a['n']} ({pairs})")
    if not bad:
        L.append("- none")
    return "\n".join(L)


def agreement(c: Comparison, payload: dict) -> dict[str, dict]:
    """Label agreement of every row with the project's labels (on its first B points), and the
    margins (distance from a threshold) of the disagreeing trajectories (one child)."""
    import numpy as np

    if not c.ok("project"):
        return {}
    ref = _labels(c.rows["project"]["labels"])
    out = {}
    for name, r in c.rows.items():
        if not c.ok(name):
            continue
        lab = _labels(r["labels"])
        n = min(len(lab), len(ref))  # the first points are the same points (make_points)
        diff = np.flatnonzero(lab[:n] != ref[:n])
        out[name] = {"n": n, "agree": 1.0 - len(diff) / n, "disagree": diff.tolist()}
    union = sorted({j for a in out.values() for j in a["disagree"]})
    if union:
        m = H.call(
            "run_all:margins_at",
            dict(payload, n=len(ref), idx=union),
            env=H.child_env(cores=1, isa=payload.get("isa")),
        ).result
        lookup = dict(zip(union, m, strict=True))
        for a in out.values():
            a["margins"] = [lookup[j] for j in a["disagree"]]
    return out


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
        run = H.call("run_all:measure", payload, env=env)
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
            run = H.call("run_all:measure", dict(payload, rows=[spec], rounds=1), env=env)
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


def sweep_agreement(sw: dict, payload: dict) -> None:
    """Labels of the sweep's cold and warm stores against the integrator on the same grid."""
    import numpy as np

    try:
        ref = H.call(
            "run_all:labels_on_grid",
            dict(payload, config=sw["config"], cores=2),
            env=H.child_env(cores=2, isa=payload.get("isa")),
        ).result
    except RuntimeError as err:
        sw["agree_txt"] = sw["warm_agree_txt"] = f"n/a (the integrator on the grid failed: {err})"
    else:
        lab = _labels(ref["labels"])
        sw["agree_txt"] = f"{np.mean(lab == sw['labels']) * 100:.2f}% of {len(lab)}"
        sw["warm_agree_txt"] = f"{np.mean(lab == sw['warm_labels']) * 100:.2f}% of {len(lab)}"
        sw["steps"] = ref["steps"]
    sw.pop("labels")
    sw.pop("warm_labels")


if __name__ == "__main__":
    sys.exit(main())
