"""What the compilers make of the code: the widest vector registers of code compiled under an
ISA limit (``vector_registers``: how to check that the limit took effect) and XLA's cost
analysis of a jitted function (``xla_cost``)."""

from __future__ import annotations

import math
import os
import re
import shutil
import subprocess
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from harness_procs import call, jax_process, merge_xla_flags

# -- checking an ISA limit --------------------------------------------------------------------


def _widest_register(asm: str) -> str | None:
    """ "zmm", "ymm" or "xmm": the widest vector register class named in assembly text."""
    for reg in ("zmm", "ymm", "xmm"):
        if re.search(rf"\b%?{reg}\d", asm):
            return reg
    return None


def probe_vector_registers(_payload: Any = None) -> dict[str, str | None]:
    """Child side of ``vector_registers``: compile a small float64 loop with numba and with XLA
    (512-bit vectors preferred) in this process's environment and name the widest vector
    registers each one's machine code uses; None where a tool (numba, objdump) is missing."""
    import tempfile

    out: dict[str, str | None] = {"numba": None, "xla": None}
    dump = tempfile.mkdtemp(prefix="magpend-isa-probe-")
    os.environ["XLA_FLAGS"] = merge_xla_flags(
        os.environ.get("XLA_FLAGS", ""),
        "--xla_cpu_prefer_vector_width=512",
        f"--xla_dump_to={dump}",
    )
    try:
        try:
            import numba
            import numpy as np
        except ImportError:
            pass
        else:

            @numba.njit
            def loop(x, y):
                for i in range(x.size):
                    y[i] = math.sqrt(x[i]) * 2.0 + x[i] * x[i]

            x = np.ones(1024)
            loop(x, np.empty_like(x))
            out["numba"] = _widest_register("\n".join(loop.inspect_asm().values()))
        objdump = shutil.which("objdump")
        if objdump:
            jax_process()
            import jax
            import jax.numpy as jnp

            a = jnp.linspace(0.0, 1.0, 4096)
            jax.jit(lambda a, b: jnp.tanh(a) * b + a * a)(a, a).block_until_ready()
            objs = [str(p) for p in Path(dump).rglob("*.o")]
            if objs:
                asm = subprocess.run([objdump, "-d", *objs], capture_output=True, text=True)
                out["xla"] = _widest_register(asm.stdout)
    finally:
        shutil.rmtree(dump, ignore_errors=True)
    return out


def vector_registers(env: Mapping[str, str] | None = None) -> dict[str, str | None]:
    """vector_registers(env=None) -> {"numba": reg, "xla": reg}: the widest vector registers
    ("zmm" 512-bit, "ymm" 256, "xmm" 128) in code compiled by a child with ``env`` (default
    ``child_env()``): how to check that an ISA limit took effect (``child_env(isa="AVX2")``
    must give "ymm" on an AVX-512 machine)."""
    return call("harness_isa:probe_vector_registers", None, env=env).result


# -- XLA cost analysis ------------------------------------------------------------------------


def xla_cost(fn, *args, lanes: int = 1) -> dict[str, float]:
    """xla_cost(fn, *args, lanes=1) -> {"flops", "transcendentals", "bytes accessed"} of the
    XLA program ``jax.jit(fn)(*args)``, divided by ``lanes`` (the batch width: per trajectory).

    XLA's HloCostAnalysis counts every elementwise op as one flop; a loop body is counted
    once, so pass one step, not a loop."""
    import jax

    cost = jax.jit(fn).lower(*args).compile().cost_analysis()
    if isinstance(cost, list | tuple):
        cost = cost[0] if cost else {}
    keys = ("flops", "transcendentals", "bytes accessed")
    return {k: float(cost[k]) / lanes for k in keys if k in cost}
