"""Phase portraits of (17) at frozen E (Fig. 6), the Fig. 4 classification, the linearized
trajectories (20)-(21) and the mode names: kernels only, checked against independent routes
(the linearizations' coefficients, scipy's integrators, autodiff Hessians, closed forms)."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import kernels as K

E20 = 20.0


def _field_residual(q, E, p, i1, i2) -> float:
    d = K.epd_rhs(0.0, np.array([E, q.P, q.Delta]), p, i1, i2)
    return float(max(abs(d[1]), abs(d[2])))


def test_conservative_free_portrait_has_two_centres(large):
    """Without dissipation and currents, (17) at frozen E has exactly the inphase (0, 0) and
    antiphase (pi, 0) points, both centres; their frequencies^2 are the stiffness of (20)
    and (21) at (0, 0) (an independent formula)."""
    p = K.conservative(large)
    pts = K.stationary_points(E20, p, 0.0, 0.0)
    assert [q.label for q in pts] == ["centre", "centre"]
    inphase, antiphase = sorted(pts, key=lambda q: abs(q.Delta))
    assert inphase.Delta == pytest.approx(0.0, abs=1e-9) and inphase.P == pytest.approx(
        0.0, abs=1e-9
    )
    assert abs(antiphase.Delta) == pytest.approx(math.pi, abs=1e-9)
    for q, mode in ((inphase, "inphase"), (antiphase, "antiphase")):
        omega2 = float(K.linearized_coefficients(E20, p, 0.0, 0.0, mode).stiffness)
        ev = np.array(q.eigenvalues)
        np.testing.assert_allclose(ev.real, 0.0, atol=1e-12)
        np.testing.assert_allclose(
            np.sort(ev.imag), [-math.sqrt(omega2), math.sqrt(omega2)], rtol=1e-9
        )


def test_damped_free_portrait_two_unstable_foci_with_the_trace_of_20_21(large):
    """With dissipation both points are unstable foci at E = 20 (Sec. 4.5: 'the dissipation
    has a destabilizing effect'); the trace of the Jacobian at each is minus the damping
    coefficient of (20) / (21) (the points sit within 0.03 rad and 0.002 of (0, 0), (pi, 0))."""
    pts = K.stationary_points(E20, large, 0.0, 0.0)
    assert [q.label for q in pts] == ["unstable focus", "unstable focus"]
    inphase, antiphase = sorted(pts, key=lambda q: abs(q.Delta))
    assert abs(inphase.Delta) < 0.05 and abs(inphase.P) < 0.002
    assert abs(abs(antiphase.Delta) - math.pi) < 0.05 and abs(antiphase.P) < 0.002
    for q, mode in ((inphase, "inphase"), (antiphase, "antiphase")):
        trace = float(sum(np.array(q.eigenvalues).real))
        damping = float(K.linearized_coefficients(E20, large, 0.0, 0.0, mode).damping)
        assert trace == pytest.approx(-damping, rel=0.02)
        assert _field_residual(q, E20, large, 0.0, 0.0) < 1e-10


def test_known_portrait_one_repelling_coil_has_four_points(large):
    """Large magnets, E = 20, i1 = 0.1 A, i2 = 0 (Fig. 6 b): the antiphase focus moved to
    P < 0, a saddle and a stable local-mode focus near P = -1 below it, the inphase focus at
    P > 0: four points, each a zero of the field (checked on epd_rhs directly), the same with
    twice as many Newton starts."""
    pts = K.stationary_points(E20, large, 0.1, 0.0)
    labels = sorted(q.label for q in pts)
    assert labels == ["saddle", "stable focus", "unstable focus", "unstable focus"]
    saddle = next(q for q in pts if q.kind == "saddle")
    local = next(q for q in pts if q.stability == "stable")
    assert -0.9 < saddle.P < -0.4 and local.P < -0.95 and abs(saddle.Delta - math.pi) < 0.2
    ev = np.array(saddle.eigenvalues)
    assert ev.real.min() < 0 < ev.real.max() and np.all(ev.imag == 0)
    for q in pts:
        assert _field_residual(q, E20, large, 0.1, 0.0) < 1e-10
    denser = K.stationary_points(E20, large, 0.1, 0.0, seeds=(72, 61))
    assert len(denser) == len(pts)
    for a, b in zip(pts, denser, strict=True):
        assert (a.Delta, a.P) == pytest.approx((b.Delta, b.P), abs=1e-7)


def test_topology_changes_are_bracketed(large):
    """The saddle/local-mode pair is born between 0.06 and 0.07 A and the antiphase focus
    annihilates with the saddle between 0.12 and 0.13 A (E = 20, i2 = 0): the counts on
    either side of each bisected current differ as stated."""
    birth = K.count_change_current(E20, large, (1.0, 0.0), (0.0, 0.1))
    death = K.count_change_current(E20, large, (1.0, 0.0), (0.1, 0.2))
    assert 0.06 < birth < 0.07 and 0.12 < death < 0.13

    def count(i1):
        return len(K.stationary_points(E20, large, i1, 0.0))

    assert (count(birth - 1e-3), count(birth + 1e-3)) == (2, 4)
    assert (count(death - 1e-3), count(death + 1e-3)) == (4, 2)
    with pytest.raises(ValueError, match="bracket"):
        K.count_change_current(E20, large, (1.0, 0.0), (0.0, 0.05))


def test_inphase_stability_switch_and_split_follow_21(large, small):
    """The inphase focus turns stable where the damping of (21) changes sign, within 2 %
    (the point is displaced from (0, 0) by the unequal friction), and splits into a saddle
    and two local modes where the stiffness of (21) vanishes, within 2 %."""
    switch = K.stability_change_energy(large, 0.0, 0.0, (0.0, 0.0), (20.0, 46.5))
    assert switch == pytest.approx(float(K.inphase_damping_threshold(large)) ** 2, rel=0.02)
    for p in (large, small):
        split = K.count_change_energy(p, 0.0, 0.0, (30.0, 80.0))
        Es = np.linspace(30.0, 80.0, 5001)
        stiff = np.asarray(K.linearized_coefficients(Es, p, 0.0, 0.0, "inphase").stiffness)
        root = Es[np.flatnonzero(stiff < 0)[0]]
        assert split == pytest.approx(root, rel=0.02)
    # small magnets: (21)'s damping changes sign only above the split: never a stable focus
    assert float(K.inphase_damping_threshold(small)) ** 2 > K.count_change_energy(
        small, 0, 0, (30, 80)
    )


@pytest.mark.parametrize(
    ("jac", "kind", "stability"),
    [
        ([[0.0, 1.0], [-2.0, 0.0]], "centre", "neutral"),
        ([[1.0, 0.0], [0.0, -1.0]], "saddle", "unstable"),
        ([[-0.1, 1.0], [-1.0, -0.1]], "focus", "stable"),
        ([[0.1, 1.0], [-1.0, 0.1]], "focus", "unstable"),
        ([[-1.0, 0.0], [0.0, -2.0]], "node", "stable"),
        ([[2.0, 0.0], [0.0, 1.0]], "node", "unstable"),
        ([[1.0, 1.0], [1.0, 1.0]], "degenerate", "neutral"),
    ],
)
def test_classify_jacobian(jac, kind, stability):
    assert K.classify_jacobian(np.array(jac)) == (kind, stability)


def test_frozen_flow_matches_scipy(large):
    """RK4 of the frozen-E field against scipy's DOP853 on (17) directly."""
    D0, P0 = np.array([3.0, 1.0, 0.2]), np.array([0.1, -0.3, 0.5])
    r = K.frozen_flow((D0, P0), E20, large, (0.05, -0.05), t_end=5.0, dt=0.005)

    rhs = jax.jit(
        lambda x: K.epd_rhs(0.0, jnp.stack([E20 + 0 * x[0], x[1], x[0]]), large, 0.05, -0.05)
    )

    def f(t, x):
        d = np.asarray(rhs(jnp.asarray(x)))
        return [d[2], d[1]]

    for k in range(3):
        ref = solve_ivp(f, (0, 5.0), [D0[k], P0[k]], method="DOP853", rtol=1e-11, atol=1e-12)
        assert r["Delta"][k] == pytest.approx(ref.y[0, -1], abs=1e-7)
        assert r["P"][k] == pytest.approx(ref.y[1, -1], abs=1e-7)
        assert r["P_min"][k] <= min(P0[k], ref.y[1].min()) + 1e-6


def test_linearized_trajectory_matches_scipy(small):
    """(20) with E(t) and i(t) on a grid, RK4, against DOP853 on the same linear ODE."""
    t = np.linspace(0.0, 4.0, 401)
    E = 30.0 * np.exp(-0.1 * t)
    i1 = 0.001 + 0.4 * np.sin(np.pi * t / 11.236) ** 2
    P = np.asarray(K.linearized_trajectory(t, E, (i1, -i1), small, "antiphase", (0.02, 0.0)))

    @jax.jit
    def rhs(s, y):
        e = 30.0 * jnp.exp(-0.1 * s)
        a = 0.001 + 0.4 * jnp.sin(jnp.pi * s / 11.236) ** 2
        return K.linearized_rhs(0.0, y, K.linearized_coefficients(e, small, a, -a, "antiphase"))

    def f(s, y):
        return np.asarray(rhs(s, jnp.asarray(y)))

    ref = solve_ivp(f, (0, 4.0), [0.02, 0.0], method="DOP853", rtol=1e-10, atol=1e-12, t_eval=t)
    np.testing.assert_allclose(P, ref.y[0], atol=2e-5)
    assert abs(P[-1]) > 0.1  # the currents really move P


def test_fig4_classification_equals_hessian_of_4_and_flips_at_critical_currents(large):
    """(5) are the eigenvalues of the Hessian of (4) (autodiff); the type changes at the
    closed-form critical currents on the diagonal and on an axis."""
    i = np.linspace(-0.4, 0.4, 41)
    I1, I2 = np.meshgrid(i, i)
    w = np.stack([np.asarray(v) for v in K.eigenfrequencies_squared(large, I1, I2)], -1)
    np.testing.assert_allclose(
        np.asarray(K.hessian_eigenvalues(large, I1, I2)), w, rtol=1e-12, atol=1e-9
    )
    c = {k: float(v) for k, v in K.critical_currents(large).items()}
    W2, k2 = float(large.Omega) ** 2, 2.0 * float(large.kmag)
    assert c["diagonal_saddle"] == pytest.approx(W2 / k2, rel=1e-12)
    kind = K.classify_equilibrium
    eps = 1e-6
    assert int(kind(large, c["diagonal_saddle"] - eps, c["diagonal_saddle"] - eps)) == K.MINIMUM
    assert int(kind(large, c["diagonal_saddle"] + eps, c["diagonal_saddle"] + eps)) == K.SADDLE
    assert int(kind(large, c["diagonal_maximum"] - eps, c["diagonal_maximum"] - eps)) == K.SADDLE
    assert int(kind(large, c["diagonal_maximum"] + eps, c["diagonal_maximum"] + eps)) == K.MAXIMUM
    assert int(kind(large, c["one_coil"] - eps, 0.0)) == K.MINIMUM
    assert int(kind(large, c["one_coil"] + eps, 0.0)) == K.SADDLE
    assert int(kind(large, 0.0, c["one_coil"] + eps)) == K.SADDLE
    # large magnets: the minimum ends at 0.1120 A on the diagonal (Table 2: Omega^2 = mgs/J)
    rig = K.PRESETS["large"]
    assert c["diagonal_saddle"] == pytest.approx(
        rig.mgs / rig.J / (2 * rig.a / (rig.b * rig.J)), rel=1e-12
    )
    assert c["diagonal_saddle"] == pytest.approx(0.11195, abs=1e-5)


def test_mode_names():
    assert [K.mode_name(q) for q in (-1.0, -0.6, -0.4, 0.0, 0.4, 0.6, 1.0)] == [
        "antiphase",
        "antiphase",
        "elliptic",
        "elliptic",
        "elliptic",
        "inphase",
        "inphase",
    ]
