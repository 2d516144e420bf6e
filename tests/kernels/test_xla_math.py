"""kernels._xla_math: arithmetic that XLA:CPU compiles to the same vector code on every ISA.

exp_nonpositive replaces jnp.exp in the magnetic torque (3): within 1 ulp of numpy's exp on
the domain the kernels use, the right edges (0, tiny, the underflow boundary, -inf, nan), its
derivative, and the full model's labels with it equal to those with XLA's exp except where a
verdict is within a hair of a threshold (benchmarks/peers.py ``margins``).
"""

import dataclasses
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import kernels as K
from kernels import _full
from kernels._xla_math import exp_nonpositive

TINY = np.finfo(np.float64).tiny


def _ulps(got: np.ndarray, want: np.ndarray) -> np.ndarray:
    return np.abs(got - want) / np.spacing(want)


def test_exp_within_one_ulp_of_numpy_on_the_kernels_domain():
    """x = -phi^2 / b over everything the torque sees: uniform on [-1, 0] (phi within a
    magnet width), on [-50, 0] and on [-708, 0] (far from the magnet, down to the last normal
    result), and log-spaced magnitudes 1e-300 .. 700. Max error 1 ulp (XLA's exp: 2 here)."""
    rng = np.random.default_rng(0)
    x = np.concatenate(
        [
            -rng.uniform(0.0, 1.0, 400_000),
            -rng.uniform(0.0, 50.0, 400_000),
            -rng.uniform(0.0, 708.0, 400_000),
            -np.geomspace(1e-300, 700.0, 200_000),
        ]
    )
    got = np.asarray(jax.jit(exp_nonpositive)(jnp.asarray(x)))
    want = np.exp(x)
    assert want.min() > TINY  # the normal range: compared ulp for ulp
    err = _ulps(got, want)
    assert err.max() <= 1.0, (err.max(), x[np.argmax(err)])
    assert np.mean(err > 0) < 0.2  # mostly the correctly rounded value, not just near it
    # against extended precision where the platform has it: at most 1 ulp plus rounding
    if np.finfo(np.longdouble).eps < np.finfo(np.float64).eps:
        exact = np.exp(x.astype(np.longdouble))
        err_exact = np.abs((got - exact) / np.spacing(want).astype(np.longdouble)).astype(float)
        assert err_exact.max() < 1.05, err_exact.max()


def test_exp_edges():
    """exp(0) = 1 (and of -0 and of the tiniest negatives), the underflow boundary (normal down
    to -708.39, then subnormal or 0 as the CPU does for XLA's exp, 0 from -745.14), -inf -> 0,
    nan -> nan; positive x is taken as 0."""
    x = np.array([0.0, -0.0, -5e-324, -1e-300, -1e-17, -1e-8, -708.39, -745.14, -746.0, -1e4,
                  -1e308, -np.inf, np.nan, 2.0])  # fmt: skip
    got = np.asarray(jax.jit(exp_nonpositive)(jnp.asarray(x)))
    np.testing.assert_array_equal(got[:4], 1.0)
    assert got[4] == np.exp(-1e-17) and _ulps(got[5:6], np.exp(x[5:6]))[0] <= 1.0
    assert _ulps(got[6:7], np.exp(x[6:7]))[0] <= 1.0 and got[6] >= TINY
    np.testing.assert_array_equal(got[7:12], 0.0)
    assert np.isnan(got[12]) and got[13] == 1.0
    # between the last normal and the last nonzero result: subnormal (within one rounding of
    # numpy) or flushed to 0, whichever XLA's own exp gives on this CPU
    sub = -np.linspace(708.4, 745.13, 4001)
    got, xla = (np.asarray(jax.jit(f)(jnp.asarray(sub))) for f in (exp_nonpositive, jnp.exp))
    assert np.all(got < TINY) and np.all(got >= 0.0)
    assert np.array_equal(got == 0.0, xla == 0.0) or np.all(got == 0.0)
    nz = got > 0
    if nz.any():
        np.testing.assert_allclose(got[nz], np.exp(sub[nz]), rtol=0, atol=2 * 5e-324)


def test_exp_derivative_and_shapes():
    """d/dx exp(x) = exp(x) (custom JVP; round and the bit steps have none), vmap and grad
    compose, the dtype and shape are kept."""
    x = jnp.asarray(-np.linspace(0.0, 30.0, 301))
    g = jax.vmap(jax.grad(exp_nonpositive))(x)
    np.testing.assert_array_equal(np.asarray(g), np.asarray(exp_nonpositive(x)))
    y = exp_nonpositive(jnp.zeros((2, 3)))
    assert y.shape == (2, 3) and y.dtype == jnp.float64
    # float32 (the integrator's float32 option) stays float32: XLA's exp of min(x, 0)
    x32 = jnp.asarray([-30.0, -1.5, -1e-3, 0.0, 2.0], jnp.float32)
    y32 = exp_nonpositive(x32)
    assert y32.dtype == jnp.float32
    np.testing.assert_allclose(np.asarray(y32), np.exp(np.minimum(np.asarray(x32), 0)), rtol=1e-6)
    assert "exponential" not in jax.jit(exp_nonpositive).lower(x).compile().as_text()


def test_torque_uses_it_and_keeps_the_formula():
    """magnetic_torque computes (3) with exp_nonpositive: as close to the same formula with
    XLA's exp as the conditioning of exp allows (x = -phi^2 / b rounded once, perhaps
    differently in the two fusions: a relative error |x| eps; 2 ulps between the exps and the
    products), exactly 0 at phi = 0, odd in phi."""
    a, b = K.PRESETS["small"].a, K.PRESETS["small"].b
    half = np.linspace(0.0, np.pi, 1001)
    phi = jnp.asarray(np.concatenate([-half[:0:-1], half]))  # symmetric to the bit
    ref = np.asarray(jax.jit(lambda f: (2.0 * a / b) * jnp.exp(-(f * f) / b) * f)(phi))
    got = np.asarray(jax.jit(lambda f: K.magnetic_torque(f, a, b))(phi))
    x = np.asarray(phi) ** 2 / b
    eps = np.finfo(np.float64).eps
    nz = ref != 0
    assert np.all(np.abs(got[nz] - ref[nz]) <= 4 * eps * (1 + x[nz]) * np.abs(ref[nz]))
    np.testing.assert_array_equal(got, -got[::-1])
    assert float(K.magnetic_torque(0.0, a, b)) == 0.0


def _xla_exp_model():
    """The full model with XLA's exp in the torque: a new rhs object (a fresh trace) that calls
    kernels' own full_rhs while ``_full.exp_nonpositive`` is jnp.exp."""

    def rhs(*args, **kw):
        return _full.full_rhs(*args, **kw)

    return dataclasses.replace(K.FULL, rhs=rhs)


@pytest.mark.slow
def test_labels_equal_those_with_xla_exp_on_2048_starts(monkeypatch):
    """The benchmark problem (full model, feedback law, 20 s, 2048 random starts): the success
    labels with exp_nonpositive equal those with jnp.exp on >= 99.9 % of the starts, and every
    disagreement is within a hair (1e-3) of a threshold."""
    pytest.importorskip("numba")
    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
    import peers as PB

    prob = PB.BenchProblem.from_preset(t_end=20.0, dt=1e-3)
    y0, i0, _ = PB.make_points(2048, seed=0, prob=prob)
    kw = dict(dt=prob.dt, t_end=prob.t_end)
    ctrl = K.Controller("feedback")
    inputs = K.Inputs(prob.model_params(), K.Gains(i0=jnp.asarray(i0)), prob.thresholds())
    args = (jnp.asarray(y0), inputs)
    ours = K.integrate_metrics(K.Spec(K.FULL, ctrl, **kw), *args)
    with monkeypatch.context() as m:
        m.setattr(_full, "exp_nonpositive", jnp.exp)
        xla = K.integrate_metrics(K.Spec(_xla_exp_model(), ctrl, **kw), *args)
    # the patch took effect: the exps differ by an ulp here and there, so do the trajectories
    assert not np.array_equal(ours["E_end"], xla["E_end"])
    a, b = ours["success"].astype(bool), xla["success"].astype(bool)
    print(f"labels differ at {np.count_nonzero(a != b)} of {a.size} starts")
    assert 0.2 * a.size < a.sum() < 0.8 * a.size  # both verdicts well represented
    differ = np.flatnonzero(a != b)
    assert differ.size <= 0.001 * a.size, differ.size
    if differ.size:
        margin = PB.margins(y0[:, differ], i0[differ], prob)
        assert np.all(np.abs(margin) < 1e-3), margin
    # the verdict times agree where the labels do (the exp differs by <= 1 ulp per call)
    same = np.flatnonzero((a == b) & a)
    np.testing.assert_allclose(ours["t_reach"][same], xla["t_reach"][same], atol=0.05)
