"""The rows of the peer comparison (``ROWS``: peer, batch, cores, XLA flag of each), the
target ratios of SPEC section 7 for a CPU's kind (``targets``, ``sweep_targets``), the
reference's vector width (``best_width``) and the benchmark's sweep config
(``bench_config_text``)."""

from __future__ import annotations

import json
import math

import _harness as H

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
