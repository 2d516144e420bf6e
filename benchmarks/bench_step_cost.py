"""Where the time of one RK4 step goes, per ISA: the step's parts, early exit, compile, peak.

    python benchmarks/bench_step_cost.py                  # the host's ISA and AVX2, appended
    python benchmarks/bench_step_cost.py --quick          # small sizes, printed only
    python benchmarks/bench_step_cost.py --isas AVX2      # one ISA limit only

Full model, feedback law (22), small magnets, RK4 dt = 1 ms, float64, the benchmark points of
``peers.make_points``. Every figure comes from a child process pinned to one core (one XLA
device, one numba thread), and is CPU time of that process, the median of ``--rounds`` rounds
in which all variants alternate (shuffled): on a shared machine the CPU time of a pinned
process moves far less than its wall time. Per ISA limit (``_harness.child_env(isa=...)``,
checked by the vector registers of code compiled under it):

1. The step's parts, ns per lane-step at a fixed batch (no early exit): the project's step,
   then variants that each remove one part: the smooth sign tanh (replaced by a clip of the same
   data flow), the magnetic exp (replaced by 1 + x), the controller (law ``none``: no
   observation, no law), the metric and verdict update (RK4 steps alone,
   ``integrate_trajectory``); a part costs the difference. The step with XLA's own exp
   (``jnp.exp``) in the torque instead of ``kernels._xla_math.exp_nonpositive`` (same labels,
   checked), and the numba peer's scalar step alongside. A variant that only reformulates (the
   same arithmetic) must give the same metrics bit for bit, checked.
2. Early exit on a full horizon: the lane-steps each side actually computes (the project's
   segments run frozen and padding lanes until a compaction; numba stops each trajectory at
   its verdict), the time inside the compiled segments and outside them (compaction gathers,
   host syncs, dispatch), and the cost per useful step of each.
3. Compile: the first call of a sweep chunk in a fresh process, by compiled function.
4. XLA's cost analysis of one step (flops, transcendentals per lane-step) against the
   machine's float64 peak (``_harness.peak_gflops``, the clock measured by
   ``_harness.measure_clock_ghz``): the fraction of peak the integrator's segments reach.
"""

from __future__ import annotations

import argparse
import dataclasses
import io
import logging
import os
import re
import statistics
import sys
import time

import _harness as H
import numpy as np

SIZES = dict(points=(1024, 256), t_end=(20.0, 2.0), repeats=(5, 2))
QUICK = "256 lanes, 200 steps, t_end 2 s, 2 rounds"


# -- the child --------------------------------------------------------------------------------


def _pin_last_core() -> int:
    core = sorted(os.sched_getaffinity(0))[-1]
    os.sched_setaffinity(0, {core})
    return core


def _variants(K, prob):
    """name -> (model, controller) of the step-part variants (see the module docstring)."""
    import jax.numpy as jnp

    from kernels import _full
    from kernels._xla_math import exp_nonpositive

    def rhs_with(smooth, gauss):
        def forces(y, p, i1, i2):
            phi1, v1, phi2, v2 = y[0], y[1], y[2], y[3]
            W, W2 = p.Omega, p.Omega * p.Omega
            dv, dphi = v1 - v2, phi1 - phi2
            inv_b, inv_eps = 1.0 / p.b, 1.0 / p.friction_eps
            mag1 = 2.0 * p.kmag * i1 * phi1 * gauss(-(phi1 * phi1) * inv_b)
            mag2 = 2.0 * p.kmag * i2 * phi2 * gauss(-(phi2 * phi2) * inv_b)
            f1 = (
                2.0 * W * (p.zeta1 * smooth(v1 * inv_eps) + p.alpha * dv)
                + W2 * (p.beta * dphi - phi1 * phi1 * phi1 / 6.0)
                - mag1
            )
            f2 = (
                2.0 * W * (p.zeta2 * smooth(v2 * inv_eps) - p.alpha * dv)
                + W2 * (-p.beta * dphi - phi2 * phi2 * phi2 / 6.0)
                - mag2
            )
            return f1, f2

        def rhs(t, y, p, i1, i2):
            f1, f2 = forces(y, p, i1, i2)
            W2 = p.Omega * p.Omega
            return jnp.stack([y[1], -W2 * y[0] - f1, y[3], -W2 * y[2] - f2])

        return rhs

    def clip1(x):
        return jnp.clip(x, -1.0, 1.0)

    def one_plus(x):
        return 1.0 + x

    def algebraic(u):  # u / sqrt(u^2 + 1); the max keeps XLA from rewriting it into rsqrt
        return u / jnp.maximum(jnp.sqrt(u * u + 1.0), 1.0)

    fb, none = K.Controller("feedback"), K.Controller("none")
    out = {
        "step": (K.FULL, fb),
        # the same formula written here: must cost and compute the same (checked)
        "step (copy)": (dataclasses.replace(K.FULL, rhs=rhs_with(jnp.tanh, exp_nonpositive)), fb),
        "no tanh": (dataclasses.replace(K.FULL, rhs=rhs_with(clip1, exp_nonpositive)), fb),
        # XLA's own exp in the torque (the step before kernels._xla_math.exp_nonpositive)
        "XLA exp": (dataclasses.replace(K.FULL, rhs=rhs_with(jnp.tanh, jnp.exp)), fb),
        "no exp": (dataclasses.replace(K.FULL, rhs=rhs_with(jnp.tanh, one_plus)), fb),
        "algebraic smooth sign": (
            dataclasses.replace(K.FULL, rhs=rhs_with(algebraic, exp_nonpositive)),
            fb,
        ),
        "no controller": (K.FULL, none),
    }
    # the "step" row is the kernel the copy copies: FULL's rhs is full_rhs, bit for bit
    probe = jnp.asarray([0.3, -0.2, 0.1, 0.4])
    p = prob.model_params()
    got, want = K.FULL.rhs(0.0, probe, p, 0.2, -0.1), _full.full_rhs(0.0, probe, p, 0.2, -0.1)
    assert bool(jnp.all(got == want)), (got, want)
    return out


def _q_variants(K):
    """Q = E12 / sqrt(E11 E22) written two ways: XLA rewrites a / sqrt(b) into a * rsqrt(b)
    (its AVX2 rsqrt is scalar code); through max(sqrt(b), sqrt(tiny)) it stays sqrt and
    divide (the same value: sqrt is monotonic and sqrt(tiny) is exact)."""
    import jax.numpy as jnp

    from kernels._descriptors import energy_matrix

    def observe(form):
        def f(y, p):
            m = energy_matrix(y[0], y[1], y[2], y[3], p.Omega)
            E = m.E11 + m.E22
            P = (m.E11 - m.E22) / E
            prod = m.E11 * m.E22
            tiny = jnp.finfo(prod.dtype).tiny
            if form == "rsqrt":
                Q = m.E12 / jnp.sqrt(jnp.maximum(prod, tiny))
            else:
                Q = m.E12 / jnp.maximum(jnp.sqrt(prod), jnp.sqrt(tiny))
            return E, P, jnp.clip(Q, -1.0, 1.0)

        return f

    return {
        "Q by a * rsqrt(b)": dataclasses.replace(K.FULL, observe=observe("rsqrt")),
        "Q by sqrt and divide": dataclasses.replace(K.FULL, observe=observe("sqrt")),
    }


def parts(payload: dict) -> dict:
    """Child side of section 1: ns per lane-step of every variant (CPU time, one core)."""
    core = _pin_last_core()
    H.jax_process()
    import jax
    import jax.numpy as jnp
    import peers as PB

    import kernels as K

    B, n_steps, rounds = payload["B"], payload["steps"], payload["rounds"]
    dt = 1e-3
    prob = PB.BenchProblem.from_preset(t_end=n_steps * dt)
    y0, i0, _ = PB.make_points(B, 0, prob)
    y = jnp.asarray(y0)
    p, g, th = prob.model_params(), K.Gains(i0=jnp.asarray(i0)), prob.thresholds()
    kw = dict(dt=dt, t_end=prob.t_end)
    inputs, plain = K.Inputs(p, g, th), K.Schedule(early_exit=False)

    def metrics(model, ctrl):
        return K.integrate_metrics(K.Spec(model, ctrl, **kw), y, inputs, schedule=plain)

    runs = {}
    for name, (model, ctrl) in _variants(K, prob).items():
        runs[name] = lambda m=model, c=ctrl: metrics(m, c)
    for name, model in _q_variants(K).items():
        runs[name] = lambda m=model: metrics(m, K.Controller("feedback"))
    rk4 = K.Spec(K.FULL, K.Controller("feedback"), **kw)
    runs["RK4 only"] = lambda: jax.block_until_ready(
        K.integrate_trajectory(rk4, y, inputs, save=K.SaveAt(dt=prob.t_end)).y
    )
    runs["numba step"] = lambda: PB.numba_prange(y0, i0, prob, early_exit=False)
    first = {name: fn() for name, fn in runs.items()}  # compile

    def bits(a, b):
        return all(np.array_equal(first[a][k], first[b][k], equal_nan=True) for k in first[b])

    same = {
        "step (copy)": bits("step (copy)", "step"),
        "Q by sqrt and divide": bits("Q by sqrt and divide", "step"),
        "XLA exp": bool(np.array_equal(first["XLA exp"]["success"], first["step"]["success"])),
        "Q by a * rsqrt(b)": bool(
            np.array_equal(first["Q by a * rsqrt(b)"]["success"], first["step"]["success"])
        ),
    }
    cpu: dict[str, list[float]] = {k: [] for k in runs}
    order = list(runs)
    rng = np.random.default_rng(0)
    for _ in range(rounds):
        rng.shuffle(order)  # no variant always runs right after the same one
        for name in order:
            fn = runs[name]
            c = time.process_time()
            fn()
            cpu[name].append(time.process_time() - c)
    lane_steps = B * n_steps
    return {
        "core": core,
        "B": B,
        "steps": n_steps,
        "ns": {k: statistics.median(v) / lane_steps * 1e9 for k, v in cpu.items()},
        "spread": {
            k: (min(v) * 1e9 / lane_steps, max(v) * 1e9 / lane_steps) for k, v in cpu.items()
        },
        "same": same,
        "machine": H.Machine.current().to_dict(),
    }


def early_exit(payload: dict) -> dict:
    """Child side of section 2: the project's early exit (segments, compaction) against numba's,
    on the same points, full horizon; lane-steps computed and CPU time inside and outside the
    compiled segments."""
    _pin_last_core()
    H.jax_process()
    import jax
    import jax.numpy as jnp
    import peers as PB

    from kernels import _integrate as I

    B, t_end, rounds = payload["B"], payload["t_end"], payload["rounds"]
    prob = PB.BenchProblem.from_preset(t_end=t_end)
    y0, i0, _ = PB.make_points(B, 0, prob)
    log: list[tuple[int, int, int, float]] = []
    inner = I._advance

    def advance(prog, block, inputs, carry, window):  # blocks of ``width`` lanes, each
        # leaving its segment when decided: steps n0..n1-1 of the first nb blocks
        (n0, n1, nb), width = (int(v) for v in window), block[0]
        c = time.process_time()
        out = jax.block_until_ready(inner(prog, block, inputs, carry, window))
        spent = time.process_time() - c
        carried = [m.name for m in prog.metrics if m.carried]
        active = np.asarray(out.core.active)[: nb * width].reshape(nb, width)
        t_stop = np.asarray(out.metrics[carried.index("t_stop")])[: nb * width]
        last = np.rint(t_stop.reshape(nb, width).max(axis=1) / prob.dt).astype(int) - n0
        ran = np.where(active.any(axis=1), n1 - n0, np.clip(last, 0, n1 - n0))
        log.append((nb * width, n0, int(ran.sum()) * width / max(nb * width, 1), spent))
        return out

    I._advance = advance
    try:
        PB.project(jnp.asarray(y0), i0, prob)  # compile every bucket
        PB.numba_prange(y0, i0, prob)
        proj, nb = [], []
        for _ in range(rounds):
            log.clear()
            c = time.process_time()
            r = PB.project(jnp.asarray(y0), i0, prob)
            total = time.process_time() - c
            seg = list(log)
            proj.append((total, seg, r.steps))
            c = time.process_time()
            rn = PB.numba_prange(y0, i0, prob)
            nb.append((time.process_time() - c, rn.steps))
    finally:
        I._advance = inner
    k = int(np.argsort([t for t, _, _ in proj])[len(proj) // 2])
    total, seg, useful = proj[k]
    return {
        "B": B,
        "t_end": t_end,
        "total_s": total,
        "segments_s": sum(s[3] for s in seg),
        "n_segments": len(seg),
        "widths": sorted({s[0] for s in seg}, reverse=True),
        "lane_steps": sum(s[0] * s[2] for s in seg),
        "useful_steps": useful,
        "numba_s": statistics.median(t for t, _ in nb),
        "numba_steps": nb[0][1],
        "labels_agree": bool(np.array_equal(r.labels, rn.labels)),
    }


def compile_cost(payload: dict) -> dict:
    """Child side of section 3: a fresh process runs one sweep chunk (4096 points) twice;
    compile seconds by function from JAX's compile log, and the chunk's first and second call."""
    _pin_last_core()
    H.jax_process()
    import jax

    jax.config.update("jax_log_compiles", True)
    buf = io.StringIO()
    handler = logging.StreamHandler(buf)
    logger = logging.getLogger("jax")
    logger.addHandler(handler)
    logger.setLevel(logging.DEBUG)
    from sweep.config import load_config
    from sweep.engine.batch import evaluate_points
    from sweep.store import Grid

    cfg = load_config(payload["config"])
    grid = Grid.from_config(cfg)
    walls = []
    for chunk in (0, 0, 1):
        t = time.perf_counter()
        evaluate_points(cfg, grid.points(chunk), pad_to=grid.capacity, early_exit=True)
        walls.append(time.perf_counter() - t)
    by_fn: dict[str, list[float]] = {}
    for m in re.finditer(r"Finished XLA compilation of (\S+) in ([0-9.e+-]+) s", buf.getvalue()):
        by_fn.setdefault(m.group(1), []).append(float(m.group(2)))
    return {"walls": walls, "by_fn": by_fn, "points": grid.capacity}


def cost(payload: dict) -> dict:
    """Child side of section 4: XLA's cost analysis of one step of the integrator, per lane,
    and the machine's clock."""
    H.jax_process()
    import jax.numpy as jnp
    import peers as PB

    import kernels as K
    from kernels import _integrate as I
    from kernels import _loop as L

    B = 1024
    prob = PB.BenchProblem.from_preset(t_end=1e-3)
    y0, i0, _ = PB.make_points(B, 0, prob)
    ctrl = K.Controller("feedback")
    prog = K.Spec(K.FULL, ctrl, dt=prob.dt, t_end=prob.t_end).program
    p = L.batch_tree(prob.model_params(), B, jnp.float64)
    g = L.batch_tree(ctrl.gains_of(K.Gains(i0=jnp.asarray(i0))), B, jnp.float64)
    th = L.batch_tree(prob.thresholds(), B, jnp.float64)
    inputs = K.Inputs(p, g, th)
    c0 = I._init(prog, jnp.asarray(y0), inputs, jnp.int32(B))

    def one_step(c):
        return L.step(prog, inputs, 0, c)

    out = H.xla_cost(one_step, c0, lanes=B)
    out["clock_ghz"] = H.measure_clock_ghz()
    return out


# -- the parent -------------------------------------------------------------------------------


def _fmt(x: float) -> str:
    return f"{x:.1f}"


def report_parts(r: dict, ghz: float) -> list[str]:
    ns = r["ns"]
    step = ns["step"]
    rows = [
        ("the project's step (RK4, observation, law, metrics, verdict)", step),
        ("  tanh of the smooth sign (8 per step)", step - ns["no tanh"]),
        ("  exp of the magnetic torque (8 per step)", step - ns["no exp"]),
        ("  controller: observation (E, P, Q) and law, 4 per step", step - ns["no controller"]),
        ("  metric and verdict update", step - ns["RK4 only"]),
        ("  the rest of RK4 (polynomial terms, stage sums)", None),
        ("the step with XLA's exp (jnp.exp) in the torque", ns["XLA exp"]),
        ("  XLA's exp of the magnetic torque (8 per step)", ns["XLA exp"] - ns["no exp"]),
        ("Q by a * rsqrt(b) (the step as XLA rewrites it)", ns["Q by a * rsqrt(b)"]),
        ("Q by sqrt and divide (rewrite avoided)", ns["Q by sqrt and divide"]),
        ("smooth sign v / sqrt(v^2 + eps^2) instead of tanh", ns["algebraic smooth sign"]),
        ("numba's scalar step (its label logic only)", ns["numba step"]),
    ]
    known = sum(v for _, v in rows[1:5])
    rows[5] = (rows[5][0], step - known)
    L = [
        f"Fixed batch of {r['B']} lanes, {r['steps']} steps, no early exit, one core; CPU time "
        f"per lane-step, median of the rounds [range]; cycles at {ghz:.2f} GHz.",
        "",
        "| part | ns / lane-step | cycles / lane-step | share of the step |",
        "| --- | ---: | ---: | ---: |",
    ]
    names = {
        "the project's step (RK4, observation, law, metrics, verdict)": "step",
        "Q by a * rsqrt(b) (the step as XLA rewrites it)": "Q by a * rsqrt(b)",
        "Q by sqrt and divide (rewrite avoided)": "Q by sqrt and divide",
        "the step with XLA's exp (jnp.exp) in the torque": "XLA exp",
        "smooth sign v / sqrt(v^2 + eps^2) instead of tanh": "algebraic smooth sign",
        "numba's scalar step (its label logic only)": "numba step",
    }
    for label, v in rows:
        key = names.get(label)
        rng = ""
        if key:
            lo, hi = r["spread"][key]
            rng = f" [{lo:.1f}-{hi:.1f}]"
        L.append(f"| {label} | {_fmt(v)}{rng} | {v * ghz:.0f} | {v / step:.0%} |")
    same = r["same"]
    L += [
        "",
        "Checks: the step written here computes the same metrics as kernels' "
        + ("(bit for bit)" if same["step (copy)"] else "(NOT bit for bit)")
        + "; kernels' Q is the sqrt-and-divide form "
        + ("(bit for bit)" if same["Q by sqrt and divide"] else "(NOT bit for bit)")
        + "; the rsqrt form's labels "
        + ("are the same" if same["Q by a * rsqrt(b)"] else "DIFFER")
        + "; XLA's exp gives "
        + ("the same labels." if same.get("XLA exp", True) else "DIFFERENT labels."),
    ]
    return L


def report_early(r: dict) -> list[str]:
    proj_ns = r["segments_s"] / r["lane_steps"] * 1e9
    useful_ns = r["total_s"] / r["useful_steps"] * 1e9
    nb_ns = r["numba_s"] / r["numba_steps"] * 1e9
    waste = r["lane_steps"] / r["useful_steps"]
    return [
        f"{r['B']} points, t_end = {r['t_end']:g} s, one core, CPU time. The project: "
        f"{r['n_segments']} segments over {r['widths']} lanes; {r['lane_steps']:.3e} lane-steps "
        f"computed for {r['useful_steps']:.3e} useful ones ({waste:.2f} x: frozen and padding "
        f"lanes); {r['segments_s']:.3f} s inside the compiled segments "
        f"({proj_ns:.1f} ns per lane-step computed), {r['total_s'] - r['segments_s']:.3f} s "
        f"outside them (compaction, host syncs, dispatch: "
        f"{(r['total_s'] - r['segments_s']) / r['total_s']:.0%}); {r['total_s']:.3f} s in all, "
        f"{useful_ns:.1f} ns per useful step. numba: {r['numba_steps']:.3e} steps (each "
        f"trajectory to its verdict), {r['numba_s']:.3f} s, {nb_ns:.1f} ns per step. Project / "
        f"numba per useful step: {nb_ns / useful_ns:.2f} x; labels "
        f"{'agree' if r['labels_agree'] else 'DIFFER'}.",
    ]


def report_compile(r: dict) -> list[str]:
    fns = sorted(r["by_fn"].items(), key=lambda kv: -sum(kv[1]))
    total = sum(sum(v) for v in r["by_fn"].values())
    parts = ", ".join(f"{k} {sum(v):.2f} s ({len(v)} x)" for k, v in fns[:6])
    w = r["walls"]
    return [
        f"A fresh process, one core, persistent cache off: the first call of a {r['points']}-point "
        f"chunk took {w[0]:.2f} s, the same chunk again {w[1]:.2f} s, the next chunk "
        f"{w[2]:.2f} s. Compiled: {total:.2f} s in "
        f"{sum(len(v) for v in r['by_fn'].values())} programs; {parts}.",
    ]


def report_peak(c: dict, machine: H.Machine, rate_ns: float) -> list[str]:
    peak = H.peak_gflops(machine, c["clock_ghz"], cores=1)
    flops, tr = c.get("flops", float("nan")), c.get("transcendentals", float("nan"))
    gf = flops / rate_ns  # flops per ns = GFLOP/s
    return [
        f"XLA cost analysis of one step, per lane: {flops:.0f} flops, {tr:.0f} transcendentals, "
        f"{c.get('bytes accessed', float('nan')):.0f} bytes. Peak of one core: {peak['text']}. "
        f"At {rate_ns:.1f} ns per lane-step (the segments of section 2) the step runs "
        f"{gf:.2f} GFLOP/s of XLA-counted flops: {gf / peak['gflops']:.1%} of peak (a "
        f"transcendental counted as one flop; XLA's float64 tanh and exp are 20-30 FP "
        f"instructions each, so the FP pipes are busier than that).",
    ]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--isas", default="host,AVX2", help="comma-separated: host and/or ISA limits")
    ap.add_argument("--rounds", type=int, help="rounds (default 5; 2 with --quick)")
    ap.add_argument("--steps", type=int, help="steps of section 1 (default 2000; 200 quick)")
    args = H.parse_args(ap, argv, quick=QUICK, **SIZES)
    rounds = args.rounds or (2 if args.quick else 5)
    steps = args.steps or (200 if args.quick else 2000)
    import tempfile

    import run_all

    lines: list[str] = []
    machine = H.Machine.current()
    with tempfile.TemporaryDirectory(prefix="magpend-stepcost-") as tmp:
        config = os.path.join(tmp, "chunk.toml")
        with open(config, "w") as f:
            chunk = 256 if args.quick else 4096
            f.write(run_all.bench_config_text(2 * chunk, args.t_end, 1e-3, chunk, 1))
        for isa in [s.strip() for s in args.isas.split(",") if s.strip()]:
            limit = None if isa.lower() == "host" else isa.upper()
            env = H.child_env(cores=1, isa=limit)
            m = H.Machine.current(env)
            regs = H.vector_registers(env) if limit else None
            print(f"-- {m.kind}", flush=True)
            c = H.call("bench_step_cost:cost", {}, env=env).result
            pr = H.call("bench_step_cost:parts", dict(B=args.points, steps=steps, rounds=rounds),
                        env=env).result  # fmt: skip
            ee = H.call("bench_step_cost:early_exit",
                        dict(B=2 * args.points, t_end=args.t_end, rounds=max(1, rounds // 2)),
                        env=env).result  # fmt: skip
            env_nc = dict(env, MAGPEND_SWEEP_JAX_CACHE="off")
            cc = H.call("bench_step_cost:compile_cost", dict(config=config), env=env_nc).result
            seg_ns = ee["segments_s"] / ee["lane_steps"] * 1e9
            lines += [f"#### {m.kind}", ""]
            if regs:
                lines += [
                    f"ISA limit {m.limit_text()}: the widest vector registers of code compiled "
                    f"under it are {regs.get('xla')} (XLA) and {regs.get('numba')} (numba).",
                    "",
                ]
            lines += ["Step parts:", "", *report_parts(pr, c["clock_ghz"]), ""]
            lines += ["Early exit:", "", *report_early(ee), ""]
            lines += ["Compile:", "", *report_compile(cc), ""]
            lines += ["Distance to the peak:", "", *report_peak(c, m, seg_ns), ""]
    H.publish(args, "Step cost by part, early exit, compile and peak", lines,
              script="bench_step_cost.py", machine=machine)  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
