"""CPU-dependent code paths give the labels of the default path, bit for bit where the
arithmetic is the same (SPEC section 7: whatever helps one CPU kind is chosen at run time).

XLA compiles the step for the CPU it runs on: vector width (AVX2 256-bit, AVX-512 512-bit)
and the flags the project asks for on that CPU kind. Every such path must compute the same
float64 metrics as the host's default path. The paths of other CPU kinds are reproduced here by
limiting the ISA of a child process (--xla_cpu_max_isa) and by the vector width preference.
"""

import os
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import kernels as K

ROOT = Path(__file__).resolve().parents[2]
FLAGS = (Path("/proc/cpuinfo").read_text() if Path("/proc/cpuinfo").exists() else "").split()

CHILD = """
import sys
import numpy as np
import kernels as K

K.configure_jax()  # the entry point's setup: float64, the CPU's XLA flags
import jax.numpy as jnp

p = K.model_params(K.PRESETS["small"], 1e-3)
rng = np.random.default_rng(3)
n = 64
y0 = K.state_from_epd(rng.uniform(5, 40, n), rng.uniform(-0.9, 0.9, n),
                      rng.uniform(0, 2 * np.pi, n), 0.0, p.Omega)
g = K.Gains(i0=jnp.asarray(rng.uniform(0.05, 0.5, n)), eta=0.2)
spec = K.Spec(K.FULL, K.Controller("feedback_decay"), dt=1e-3, t_end=3.0)
m = K.integrate_metrics(spec, y0, K.Inputs(p, g))
assert m["t_reach"].dtype == np.float64
np.savez(sys.argv[1], **m)
"""


def _metrics_in_child(tmp_path: Path, name: str, xla_flags: str | None) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    if xla_flags is not None:
        env["XLA_FLAGS"] = xla_flags
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")])
    out = tmp_path / f"{name}.npz"
    proc = subprocess.run(
        [sys.executable, "-c", CHILD, str(out)], env=env, capture_output=True, text=True
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    with np.load(out) as d:
        return {k: d[k] for k in d.files}


def test_observation_is_sqrt_and_divide_on_every_cpu():
    """Q = E12 / sqrt(max(E11 E22, tiny)) compiles without rsqrt (scalar code on AVX2, an
    approximation on AVX-512) and is that formula (to the rounding of XLA's fused
    multiply-adds in the energy matrix), finite at rest and below the floor."""
    rng = np.random.default_rng(0)
    y = rng.normal(size=(4, 4096)) * np.array([[0.3], [2.0], [0.3], [2.0]])
    y[:, :3] = [[0.0, 1e-200, 0.2], [0.0, 0.0, 0.0], [0.1, 1e-200, 0.0], [0.0, 1e-160, 0.0]]
    Omega = 6.26
    f = jax.jit(lambda y: K.epq_from_state(y, Omega))
    assert "rsqrt" not in f.lower(jnp.asarray(y)).compile().as_text()
    _, P, Q = (np.asarray(a) for a in f(jnp.asarray(y)))
    W2 = Omega * Omega
    E11 = 0.5 * (y[1] * y[1] + W2 * y[0] * y[0])
    E22 = 0.5 * (y[3] * y[3] + W2 * y[2] * y[2])
    E12 = 0.5 * (y[1] * y[3] + W2 * y[0] * y[2])
    tiny = np.finfo(np.float64).tiny
    ref = np.clip(E12 / np.sqrt(np.maximum(E11 * E22, tiny)), -1.0, 1.0)
    np.testing.assert_allclose(Q, ref, rtol=1e-12, atol=1e-15)
    assert np.array_equal(Q[:2], [0.0, 0.0])  # at rest, and with a product below the floor
    np.testing.assert_allclose(P[3:], ((E11 - E22) / (E11 + E22))[3:], rtol=1e-12, atol=1e-15)


@pytest.mark.skipif("avx2" not in FLAGS or "fma" not in FLAGS, reason="needs AVX2 and FMA")
def test_every_isa_path_gives_the_default_metrics_bit_for_bit(tmp_path):
    """The host's default path against the code an AVX2-only CPU runs (the ISA limited to
    AVX2) and, on an AVX-512 host (512-bit vectors by default), 256-bit vectors: identical
    metrics."""
    default = _metrics_in_child(tmp_path, "default", None)
    paths = {"AVX2": "--xla_cpu_max_isa=AVX2"}
    if "avx512f" in FLAGS:  # the default there asks for 512-bit vectors (kernels.xla_cpu_flags)
        assert "--xla_cpu_prefer_vector_width=512" in K.xla_cpu_flags(FLAGS)
        paths["AVX-512, 256-bit vectors"] = "--xla_cpu_prefer_vector_width=256"
    assert default["success"].any() and not default["success"].all()
    for name, flags in paths.items():
        got = _metrics_in_child(tmp_path, name.replace(" ", "_"), flags)
        for k, v in default.items():
            np.testing.assert_array_equal(got[k], v, err_msg=f"{name}: {k}")
