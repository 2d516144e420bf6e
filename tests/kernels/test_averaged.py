"""The averaged model: the corrected (17) against the full model, the envelope form against
(17), the regular form against a trajectory frozen at P = +-1, and (20)-(21) against (17)."""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import kernels as K
from sweep.config import Config
from sweep.engine.batch import evaluate_points

rng = np.random.default_rng(1)


def _random_states(n):
    E = rng.uniform(1.0, 40.0, n)
    P = rng.uniform(-0.95, 0.95, n)
    D = rng.uniform(0.0, 2 * np.pi, n)
    i1 = rng.uniform(-0.5, 0.5, n)
    i2 = rng.uniform(-0.5, 0.5, n)
    return E, P, D, i1, i2


def test_envelope_form_is_17_in_other_coordinates():
    """d(E, P, Delta)/dt of (17) equals the chain rule applied to the envelope field, term by
    term (friction, damping, coupling, cubic, magnetic), at random states and currents."""
    p = K.model_params(K.PRESETS["small"], friction_eps=1e-12)
    for E, P, D, i1, i2 in zip(*_random_states(20), strict=True):
        w = K.envelope_from_epd(E, P, D)
        dw = K.envelope_rhs(0.0, w, p, i1, i2)
        _, d_epd = jax.jvp(lambda w: jnp.stack(K.epd_from_envelope(w)), (w,), (dw,))
        expect = K.epd_rhs(0.0, jnp.array([E, P, D]), p, i1, i2)
        np.testing.assert_allclose(d_epd, expect, rtol=1e-9, atol=1e-11)
        # (18): the carrier frequency of pendulum 1 is Omega - d arg(w1)/dt
        darg1 = (w[0] * dw[1] - w[1] * dw[0]) / (w[0] ** 2 + w[1] ** 2)
        rate = K.fast_phase_rate(jnp.array([E, P, D]), p, i1)
        assert float(rate) == pytest.approx(float(p.Omega - darg1), rel=1e-11)


def test_printed_17_differs_only_in_friction_factor():
    p = K.model_params(K.PRESETS["small"])
    y = jnp.array([20.0, 0.3, 2.0])
    a = K.epd_rhs(0.0, y, p, 0.1, -0.1)
    b = K.epd_rhs_printed(0.0, y, p, 0.1, -0.1)
    assert float(a[0]) == float(b[0]) and float(a[2]) == float(b[2])
    p0 = p._replace(zeta1=0.0, zeta2=0.0)
    fa = a[1] - K.epd_rhs(0.0, y, p0, 0.1, -0.1)[1]
    fb = b[1] - K.epd_rhs_printed(0.0, y, p0, 0.1, -0.1)[1]
    assert float(fa / fb) == pytest.approx(float(p.Omega) ** 2, rel=1e-12)


def _trajectory(model, ctrl, y0, p, g, *, dt, t_end, save_dt):
    """(t, y) of the ideal loop saved every save_dt."""
    spec = K.Spec(model, ctrl, dt=dt, t_end=t_end)
    tr = K.integrate_trajectory(spec, y0, K.Inputs(p, g), save=K.SaveAt(dt=save_dt))
    return tr.t, tr.y


def _period_averaged_full(p, E0, P0, D0, dt, t_end):
    y0 = K.state_from_epd(E0, P0, D0, 0.0, p.Omega)
    t, ys = _trajectory(
        K.FULL, K.Controller("none"), y0, p, K.Gains(), dt=dt, t_end=t_end, save_dt=dt
    )
    m = K.energy_matrix(ys[:, 0], ys[:, 1], ys[:, 2], ys[:, 3], p.Omega)
    n = round(2 * np.pi / float(p.Omega) / dt)  # one carrier period

    def movavg(x):
        c = np.cumsum(np.r_[0.0, np.asarray(x)])
        return (c[n:] - c[:-n]) / n

    E11, E22 = movavg(m.E11), movavg(m.E22)
    tc = t[: len(E11)] + (n - 1) * dt / 2
    return tc, E11 + E22, (E11 - E22) / (E11 + E22)


def test_corrected_17_tracks_full_model_printed_does_not():
    """Uncoupled pendulums (ke = ce = 0), no currents, unequal dry friction: averaging is exact
    to leading order, and the energy shifts to the pendulum with less friction. The corrected
    (17) follows the full model's period-averaged P; the printed Omega^2/E^2 factor misses
    almost all of the drift."""
    rig = K.PRESETS["small"]._replace(ke=0.0, ce=0.0)
    p = K.model_params(rig, 1e-4)
    E0, P0, D0 = 4.0, 0.2, 1.0
    tc, E_full, P_full = _period_averaged_full(p, E0, P0, D0, dt=2.5e-4, t_end=4.0)
    sel = (tc > 0.5) & (tc < 3.5)
    drift = abs(P_full[sel][-1] - P0)
    assert drift > 0.05  # the regime really moves P
    err = {}
    for model in (K.EPD, K.EPD_PRINTED):
        ta, ya = _trajectory(
            model,
            K.Controller("none"),
            jnp.array([E0, P0, D0]),
            p,
            K.Gains(),
            dt=1e-3,
            t_end=4.0,
            save_dt=1e-3,
        )
        err[model.name] = (
            np.abs(np.interp(tc, ta, ya[:, 1]) - P_full)[sel].max(),
            np.abs(np.interp(tc, ta, ya[:, 0]) - E_full)[sel].max() / E0,
        )
    assert err["epd"][0] < 0.012  # measured 0.0067
    assert err["epd"][1] < 0.01  # measured 0.0038
    assert err["epd_printed"][0] > 0.8 * drift  # measured 0.085 for a drift of 0.085
    assert err["epd_printed"][0] > 8 * err["epd"][0]


FIG13 = {"antiphase": np.pi - 0.001, "rotating": np.pi / 2 - 0.001, "inphase": -0.001}


def test_fig13_localization_times_agree_full_vs_averaged():
    """Fig. 13 (small magnets, feedback (22), i0 = 0.35, E0 = 30, P0 = 0.02): the averaged
    model's localization times are within 10 % of the full model's (measured 2-5 %)."""
    pts = {
        "E0": np.full(3, 30.0),
        "P0": np.full(3, 0.02),
        "Delta0": np.array(list(FIG13.values())),
        "i0": np.full(3, 0.35),
        "eta": np.zeros(3),
    }
    out = {}
    for kind in ("full", "averaged"):
        cfg = Config.model_validate({"model": {"kind": kind}, "control": {"law": "feedback"}})
        out[kind] = evaluate_points(cfg, pts)
    assert out["full"]["success"].all() and out["averaged"]["success"].all()
    rel = np.abs(out["averaged"]["t_reach"] / out["full"]["t_reach"] - 1)
    assert (rel < 0.10).all(), rel


def test_default_averaged_step_is_converged_on_the_default_grid():
    """The averaged model's default step (integrator.averaged_dt) against a step 8x smaller
    on every 23rd point of configs/default.toml: the labels agree where the step cannot
    matter much, and the localization times are close. Measured on all 76,032 points:
    labels 99.50 % equal, median |dt_reach| 1.4 ms (0.2 s: 98.5 %, 5.8 ms)."""
    from pathlib import Path

    from sweep.config import load_config

    path = Path(__file__).resolve().parents[2] / "configs" / "default.toml"
    cfg = load_config(path, ["model.kind='averaged'"])
    fine = load_config(path, ["model.kind='averaged'", f"integrator.averaged_dt={DT_FINE}"])
    assert cfg.integrator.averaged_dt == 8 * DT_FINE
    coords = cfg.grid_coords()
    mesh = np.meshgrid(*coords.values(), indexing="ij")
    pts = {k: m.ravel()[::23] for k, m in zip(coords, mesh, strict=True)}
    a, b = evaluate_points(cfg, pts), evaluate_points(fine, pts)
    assert 0.1 < b["success"].mean() < 0.9  # both labels present
    assert np.mean(a["success"] == b["success"]) >= 0.985
    both = np.isfinite(a["t_reach"]) & np.isfinite(b["t_reach"])
    assert both.sum() > 100
    assert np.median(np.abs(a["t_reach"] - b["t_reach"])[both]) < 0.01


DT_FINE = 0.0125


def test_envelope_and_epd_integrate_the_same_dynamics():
    """Away from P = +-1 both averaged forms give the same trajectory (to RK4 accuracy)."""
    p = K.model_params(K.PRESETS["small"], 1e-9)
    ctrl, g = K.Controller("feedback"), K.Gains(i0=0.2)
    E0, P0, D0 = 25.0, 0.1, 2.5
    _t, ye = _trajectory(
        K.ENVELOPE, ctrl, K.envelope_from_epd(E0, P0, D0), p, g, dt=1e-3, t_end=1.5, save_dt=0.1
    )
    _, yp = _trajectory(K.EPD, ctrl, jnp.array([E0, P0, D0]), p, g, dt=1e-3, t_end=1.5, save_dt=0.1)
    E, P, Q = K.epq_from_envelope(ye.T)
    assert np.abs(P).max() < 0.9
    np.testing.assert_allclose(E, yp[:, 0], rtol=1e-9)
    np.testing.assert_allclose(P, yp[:, 1], atol=1e-9)
    np.testing.assert_allclose(Q, np.cos(yp[:, 2]), atol=1e-9)


def test_regular_form_agrees_with_full_far_better_than_frozen():
    """On a grid of closed-loop cases (feedback_decay) the envelope form's success labels
    agree with the full model's far better than the (E, P, Delta) form frozen at its singular
    boundary, whose hold verdict is decided by the coordinates instead of the dynamics."""
    grid = np.array(
        list(
            itertools.product(
                [10.0, 30.0],
                [-0.5, 0.5],
                np.linspace(0, 2 * np.pi, 6, endpoint=False),
                [0.03, 0.1, 0.35],
                [0.05, 0.5],
            )
        )
    ).T
    pts = dict(zip(["E0", "P0", "Delta0", "i0", "eta"], grid, strict=True))
    labels = {}
    for name, model in {
        "full": {"kind": "full"},
        "envelope": {"kind": "averaged"},
        "frozen": {"kind": "averaged", "averaged_form": "epd"},
    }.items():
        cfg = Config.model_validate({"model": model, "control": {"law": "feedback_decay"}})
        out = evaluate_points(cfg, pts)
        labels[name] = out["success"]
        if name == "frozen":
            assert (out["status"] == K.Status.SINGULAR).any()
    full = labels["full"]
    assert 0.1 < full.mean() < 0.9  # a grid with both verdicts
    agree_env = (labels["envelope"] == full).mean()
    agree_frozen = (labels["frozen"] == full).mean()
    assert agree_env >= 0.95, agree_env
    assert agree_frozen <= 0.85, agree_frozen
    assert agree_env - agree_frozen >= 0.15


@pytest.mark.parametrize("mode, Delta", [("antiphase", np.pi), ("inphase", 0.0)])
@pytest.mark.parametrize("E", [5.0, 20.0, 35.0])
@pytest.mark.parametrize("i1, i2", [(0.0, 0.0), (0.2, -0.2), (0.3, 0.1), (-0.1, -0.25)])
def test_linearized_20_21_match_jacobian_of_17(mode, Delta, E, i1, i2):
    """(20)/(21) are (17) linearized in (P, Delta) about P = 0, Delta = pi (or 0), E frozen:
    with J the Jacobian and b the field at the point,
    P'' - tr(J) P' + det(J) P = J12 b2 - J22 b1."""
    p = K.model_params(K.PRESETS["large"])

    def field(x):  # the exact G: this test checks the algebra of (20)-(21)
        y = jnp.array([E, x[0], x[1]])
        return K.epd_rhs(0.0, y, p, i1, i2, gain=K.bessel_gain_reference)[1:]

    x0 = jnp.array([0.0, Delta])
    J = jax.jacfwd(field)(x0)
    b = field(x0)
    c = K.linearized_coefficients(E, p, i1, i2, mode)
    assert float(c.damping) == pytest.approx(-float(J[0, 0] + J[1, 1]), rel=1e-10, abs=1e-12)
    det = float(J[0, 0] * J[1, 1] - J[0, 1] * J[1, 0])
    assert float(c.stiffness) == pytest.approx(det, rel=1e-10, abs=1e-12)
    rhs = float(J[0, 1] * b[1] - J[1, 1] * b[0])
    assert float(c.forcing) == pytest.approx(rhs, rel=1e-10, abs=1e-12)


def test_printed_21_magnetic_sign_would_fail():
    """The (i1 + i2) term of (21) as printed (same sign as in (20)) contradicts (17)."""
    p = K.model_params(K.PRESETS["large"])
    E, i1, i2 = 20.0, 0.3, 0.1
    c = K.linearized_coefficients(E, p, i1, i2, "inphase")
    c0 = K.linearized_coefficients(E, p, 0.0, 0.0, "inphase")
    printed = float(c0.stiffness) - (float(c.stiffness) - float(c0.stiffness))

    def field(x):
        y = jnp.array([E, x[0], x[1]])
        return K.epd_rhs(0.0, y, p, i1, i2, gain=K.bessel_gain_reference)[1:]

    J = jax.jacfwd(field)(jnp.array([0.0, 0.0]))
    det = float(J[0, 0] * J[1, 1] - J[0, 1] * J[1, 0])
    assert abs(printed - det) > 1e3 * abs(float(c.stiffness) - det)


def test_inphase_damping_threshold_is_where_21_damping_changes_sign():
    p = K.model_params(K.PRESETS["small"])
    sqE = float(K.inphase_damping_threshold(p))
    lo = K.linearized_coefficients((0.99 * sqE) ** 2, p, 0.0, 0.0, "inphase").damping
    hi = K.linearized_coefficients((1.01 * sqE) ** 2, p, 0.0, 0.0, "inphase").damping
    assert float(lo) < 0 < float(hi)


def test_linearized_model_tracks_17_for_small_P():
    """(20) integrated from P(0), P'(0) of (17) follows (17) with E frozen (small P, Delta ~ pi)."""
    p = K.model_params(K.PRESETS["small"])
    E, i1, i2 = 20.0, 0.02, -0.02
    p_frozenE = p

    def f17(t, y, p, a, b):  # (17) with E frozen
        d = K.epd_rhs(t, jnp.concatenate([jnp.array([E]), y]), p, i1, i2)
        return d[1:]

    y17 = jnp.array([0.01, np.pi + 0.01])
    dP0 = f17(0.0, y17, p, 0, 0)[0]
    lin = K.Model(
        "lin",
        ("P", "dP"),
        lambda t, y, p, a, b: K.linearized_rhs(
            t, y, K.linearized_coefficients(E, p, i1, i2, "antiphase")
        ),
        lambda y, p: (y[0], y[0], y[0]),
        lambda y, p: y[0] * 0,
    )
    ful = K.Model("f17", ("P", "D"), f17, lambda y, p: (y[0], y[0], y[0]), lambda y, p: y[0] * 0)
    _, yl = _trajectory(
        lin,
        K.Controller("none"),
        jnp.array([0.01, dP0]),
        p_frozenE,
        K.Gains(),
        dt=1e-3,
        t_end=1.0,
        save_dt=0.05,
    )
    _, yf = _trajectory(
        ful, K.Controller("none"), y17, p_frozenE, K.Gains(), dt=1e-3, t_end=1.0, save_dt=0.05
    )
    assert np.abs(yf[:, 0]).max() < 0.2
    np.testing.assert_allclose(yl[:, 0], yf[:, 0], atol=0.1 * np.abs(yf[:, 0]).max())


def test_fast_bessel_gives_the_same_labels_as_jax_scipy():
    """Envelope model with the fast G against the same model with jax.scipy's i0e - i1e."""
    from kernels import _averaged

    p = K.model_params(K.PRESETS["small"], 1e-3)
    r = np.random.default_rng(5)
    n = 64
    E, P, D = r.uniform(5, 40, n), r.uniform(-0.9, 0.9, n), r.uniform(0, 2 * np.pi, n)
    w0 = K.envelope_from_epd(E, P, D)
    g = K.Gains(i0=r.uniform(0.02, 0.5, n), eta=0.2)

    def rows_ref(t, w, p, i1, i2):
        return _averaged.envelope_rhs_rows(t, w, p, i1, i2, gain=K.bessel_gain_reference)

    ref_model = K.Model(
        "envelope_ref",
        K.ENVELOPE.state_names,
        K.ENVELOPE.rhs,
        K.ENVELOPE.observe,
        K.ENVELOPE.amplitude,
        rhs_rows=rows_ref,
    )
    kw = dict(dt=0.05, t_end=20.0)
    ctrl, inputs = K.Controller("feedback_decay"), K.Inputs(p, g)
    fast = K.integrate_metrics(K.Spec(K.ENVELOPE, ctrl, **kw), w0, inputs)
    ref = K.integrate_metrics(K.Spec(ref_model, ctrl, **kw), w0, inputs)
    np.testing.assert_array_equal(fast["success"], ref["success"])
    assert 0 < fast["success"].mean() < 1
    np.testing.assert_allclose(fast["t_reach"], ref["t_reach"], rtol=1e-8)
