"""The child side of the peer comparison: the rows of a payload timed in one process
(``measure``, each row's peer on its cores: pinned processes, a pool, numba threads or XLA
devices), the integrator's labels on a sweep's grid (``labels_on_grid``) and the margins of
disagreeing points (``margins_at``). The parent starts each through ``_harness.call``."""

from __future__ import annotations

import math
import os
import statistics
import time

import _harness as H
from run_all_rows import POOLED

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


def pinned_pools(spec: dict, prob, y0, i0):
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
        return pinned_pools(spec, prob, y0, i0)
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
