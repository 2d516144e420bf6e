"""The batched RK4 with streamed metrics: order, convergence of the metrics, early exit,
batch independence, status codes; and the linear stability of (5)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import kernels as K

FIG13_DELTA = np.array([np.pi - 0.001, np.pi / 2 - 0.001, -0.001])


def _closed_loop_numpy(p, ctrl, g):
    f = K.closed_loop(K.FULL, ctrl, p, g)
    f = jax.jit(f)
    return lambda t, y: np.asarray(f(t, jnp.asarray(y)))


@pytest.mark.parametrize("law", ["feedback", "open_loop", "none"])
def test_rk4_converges_with_order_four(law):
    """Log-log slope of the error against DOP853 (rtol 1e-11) is 4 +- 0.3 on the full model
    with the friction transition resolved by the step (friction_eps = 1 rad/s)."""
    p = K.model_params(K.PRESETS["small"], friction_eps=1.0)
    ctrl = K.Controller(law)
    g = K.Gains(i0=0.35, A=0.001, B=0.4, tk=11.236)
    y0 = K.state_from_epd(30.0, 0.3, 2.0, 0.0, p.Omega)
    t_end = 2.0
    ref = solve_ivp(
        _closed_loop_numpy(p, ctrl, g),
        (0, t_end),
        np.asarray(y0),
        method="DOP853",
        rtol=1e-11,
        atol=1e-13,
    ).y[:, -1]
    dts = np.array([0.02, 0.01, 0.005, 0.0025])
    errs = []
    for dt in dts:
        spec = K.Spec(K.FULL, ctrl, dt=float(dt), t_end=t_end)
        ys = K.integrate_trajectory(spec, y0, K.Inputs(p, g), save=K.SaveAt(dt=t_end)).y
        errs.append(np.linalg.norm(ys[-1] - ref))
    slope = np.polyfit(np.log(dts), np.log(errs), 1)[0]
    assert abs(slope - 4.0) < 0.3, (slope, errs)


def _metrics(model, p, y0, g, dt, t_end=20.0, law="feedback", realism=None, **schedule):
    """integrate_metrics in y0's dtype; ``schedule``: the fields of K.Schedule."""
    spec = K.Spec(model, K.Controller(law), dt=dt, t_end=t_end, dtype=y0.dtype)
    loop = K.Loop(realism=realism)
    return K.integrate_metrics(spec, y0, K.Inputs(p, g), schedule=K.Schedule(**schedule), loop=loop)


@pytest.mark.parametrize("smoothing", K.FRICTION_SMOOTHINGS)
def test_metrics_converge_as_dt_and_friction_width_shrink(smoothing):
    """At the default settings (dt = 1e-3, friction_eps = 1e-3) the metrics of the Fig. 13
    cases converge as dt and friction_eps shrink together; the sequence of changes falls.
    Both smooth signs (tanh, algebraic) tend to sgn and so converge."""
    seq = [(4e-3, 4e-3), (2e-3, 2e-3), (1e-3, 1e-3), (5e-4, 5e-4), (2.5e-4, 2.5e-4)]
    model = K.full_model(smoothing)
    rows = []
    for dt, eps in seq:
        p = K.model_params(K.PRESETS["small"], friction_eps=eps)
        y0 = K.state_from_epd(jnp.full(3, 30.0), jnp.full(3, 0.02), FIG13_DELTA, 0.0, p.Omega)
        m = _metrics(model, p, y0, K.Gains(i0=0.35), dt)
        rows.append(np.concatenate([m["t_reach"], m["E_reach"], m["P_min"]]))
    rows = np.array(rows)
    changes = np.abs(np.diff(rows, axis=0)).max(axis=1)
    print("max change of (t_reach, E_reach, P_min) between successive (dt, eps):", changes)
    assert np.all(np.diff(changes) < 0), changes  # monotone convergence
    # the default settings are within 1 % of the finest in t_reach
    np.testing.assert_allclose(rows[2][:3], rows[-1][:3], rtol=0.01)
    assert changes[-1] < 0.25 * changes[0]


def test_algebraic_smooth_sign_keeps_the_labels_of_tanh(small):
    """model.friction_smoothing = "algebraic" (v / sqrt(v^2 + eps^2), cheaper than tanh)
    changes the friction by O((eps/v)^2) away from v = 0: on 1024 random closed-loop starts
    the success labels agree with tanh's on >= 99 % of the points and the localization times
    of the points both reach agree within 10 ms on >= 99 % of them."""
    rng = np.random.default_rng(2)
    n = 1024
    y0 = K.state_from_epd(rng.uniform(5, 40, n), rng.uniform(-0.9, 0.9, n),
                          rng.uniform(0, 2 * np.pi, n), 0.0, small.Omega)  # fmt: skip
    g = K.Gains(i0=jnp.asarray(rng.uniform(0.05, 0.5, n)))
    out = {
        s: _metrics(K.full_model(s), small, y0, g, dt=1e-3, t_end=8.0)
        for s in K.FRICTION_SMOOTHINGS
    }
    a, b = out["tanh"], out["algebraic"]
    assert 0.3 < a["success"].mean() < 0.95
    agree = np.mean(a["success"] == b["success"])
    assert agree >= 0.99, agree
    both = np.isfinite(a["t_reach"]) & np.isfinite(b["t_reach"])
    assert both.sum() > n // 2
    assert np.mean(np.abs(a["t_reach"] - b["t_reach"])[both] < 0.01) >= 0.99
    assert not np.array_equal(a["t_reach"][both], b["t_reach"][both])  # really another field
    with pytest.raises(ValueError, match="'erf'"):
        K.full_model("erf")


def test_friction_smoothing_of_the_config_reaches_the_integrator():
    from sweep.config import config_from_dict
    from sweep.engine.batch import Problem, evaluate_points

    base = {"integrator": {"t_end": 1.0}, "control": {"law": "feedback"}}
    pts = {k: np.array(v) for k, v in dict(E0=[30.0, 12.0], P0=[0.02, 0.4], Delta0=[3.1, 1.0],
                                             i0=[0.35, 0.2], eta=[0.2, 0.2]).items()}  # fmt: skip
    got = {}
    for s in K.FRICTION_SMOOTHINGS:
        cfg = config_from_dict({**base, "model": {"friction_smoothing": s}})
        assert Problem.from_config(cfg).model is K.full_model(s)
        got[s] = evaluate_points(cfg, pts)
    p = K.model_params(K.PRESETS["small"], 1e-3)
    y0 = K.state_from_epd(pts["E0"], pts["P0"], pts["Delta0"], 0.0, p.Omega)
    direct = _metrics(K.FULL_ALGEBRAIC, p, y0, K.Gains(i0=jnp.asarray(pts["i0"])), 1e-3, 1.0)
    np.testing.assert_array_equal(got["algebraic"]["P_min"], direct["P_min"])
    assert not np.array_equal(got["algebraic"]["P_min"], got["tanh"]["P_min"])


def _mixed_batch(p):
    """Trajectories that end in every way: success, hold lost, floor, status 1 and 2."""
    E0 = jnp.array([30.0, 30.0, 5.0, 20.0, 30.0, 39.0, 12.0, 30.0])
    P0 = jnp.array([0.02, 0.5, -0.3, 0.9, -0.95, 0.0, 0.1, 0.2])
    D0 = jnp.array([np.pi - 0.001, 1.0, 4.0, 0.0, 2.0, np.pi, 5.0, np.nan])
    i0 = jnp.array([0.35, 0.03, 0.1, 0.35, 0.35, 20.0, 0.0, 0.35])
    y0 = K.state_from_epd(E0, P0, D0, 0.0, p.Omega)
    return y0, K.Gains(i0=i0, eta=0.2)


def test_a_spec_is_one_hashable_record_and_equal_specs_compile_once(small):
    """Specs built from equal parts are equal and hash alike (a jit static argument); a second
    call with an equal spec, and a call with another horizon, compile nothing new; a
    horizon that is not whole steps is refused when the spec is built."""
    from kernels import _integrate as I

    def spec(t_end=2.0):
        return K.Spec(K.FULL, K.Controller("feedback_decay"), dt=1e-3, t_end=t_end)

    assert spec() == spec() and hash(spec()) == hash(spec()) and spec() != spec(3.0)
    assert spec().metrics == tuple(K.METRICS.values()) and spec().dtype == "float64"
    assert spec().program == spec(3.0).program
    y0, g = _mixed_batch(small)
    first = K.integrate_metrics(spec(), y0, K.Inputs(small, g))
    sizes = (I._init._cache_size(), I._advance._cache_size(), I._take_lanes._cache_size())
    again = K.integrate_metrics(spec(), y0, K.Inputs(small, g))
    K.integrate_metrics(spec(3.0), y0, K.Inputs(small, g))
    assert (I._init._cache_size(), I._advance._cache_size(), I._take_lanes._cache_size()) == sizes
    for name in K.METRICS:
        np.testing.assert_array_equal(again[name], first[name], err_msg=name)
    with pytest.raises(ValueError, match="whole multiple of dt"):
        spec(2.0005)


def test_one_trajectory_entry_saves_the_currents_on_request(small):
    """integrate_trajectory of the ideal loop: the states do not depend on SaveAt.currents,
    which adds the law's currents on the saved states; a realistic loop always returns the
    currents its plant carried, an ideal Loop() is the ideal program."""
    spec = K.Spec(K.FULL, K.Controller("feedback"), dt=1e-3, t_end=1.0)
    inputs = K.Inputs(small, K.Gains(i0=0.35))
    y0 = K.FULL.from_epd(30.0, 0.02, 3.1, small)
    plain = K.integrate_trajectory(spec, y0, inputs, save=K.SaveAt(dt=0.1))
    assert plain.currents is None and plain.y.shape == (11, 4)
    np.testing.assert_array_equal(plain.t, np.arange(11) * 0.1)
    both = K.integrate_trajectory(spec, y0, inputs, save=K.SaveAt(dt=0.1, currents=True))
    ideal = K.integrate_trajectory(spec, y0, inputs, save=K.SaveAt(dt=0.1), loop=K.Loop())
    np.testing.assert_array_equal(both.y, plain.y)
    np.testing.assert_array_equal(ideal.y, plain.y)
    series = K.trajectory_series(spec, plain, inputs)
    np.testing.assert_allclose(both.currents, np.stack([series["i1"], series["i2"]], 1), 0, 1e-15)
    held = K.integrate_trajectory(
        spec, y0, inputs, save=K.SaveAt(dt=0.1), loop=K.Loop(realism=K.Realism(update_every=7))
    )
    assert held.currents.shape == (11, 2) and not np.array_equal(held.y, plain.y)
    with pytest.raises(ValueError, match="whole multiple of save_dt"):
        K.integrate_trajectory(spec, y0, inputs, save=K.SaveAt(dt=0.3))


def test_early_exit_and_compaction_change_no_metric(small):
    y0, g = _mixed_batch(small)
    kw = dict(dt=1e-3, t_end=20.0, law="feedback_decay")
    ref = _metrics(K.FULL, small, y0, g, early_exit=False, **kw)
    fast = _metrics(K.FULL, small, y0, g, early_exit=True, segment_steps=700, min_bucket=1, **kw)
    plain = _metrics(K.FULL, small, y0, g, early_exit=True, segment_steps=20000, **kw)
    for name in K.METRICS:
        np.testing.assert_array_equal(fast[name], ref[name], err_msg=name)
        np.testing.assert_array_equal(plain[name], ref[name], err_msg=name)
    # the batch really covers the cases
    assert set(ref["status"].tolist()) >= {0, 1, 2}
    assert ref["success"].any() and not ref["success"].all()
    assert (ref["t_stop"] < 20.0).any()


def test_blocks_packed_between_segments_change_no_metric_and_compile_once(small):
    """Early exit in blocks: 37 trajectories (every ending, several stop times) in blocks of
    8 lanes, packed into fewer blocks as they are decided, give the metrics of the full-batch
    loop bit for bit; the segments run one compiled program whatever the number of blocks."""
    from kernels import _integrate as I

    y0, g = _mixed_batch(small)
    rng = np.random.default_rng(5)
    reps = [y0] + [y0 * (1.0 + 0.01 * rng.standard_normal(y0.shape)) for _ in range(4)]
    y = jnp.concatenate(reps, axis=1)[:, :37]
    gg = K.Gains(i0=jnp.tile(g["i0"], 5)[:37] * rng.uniform(0.5, 1.5, 37), eta=0.2)
    kw = dict(dt=1e-3, t_end=8.0, law="feedback_decay")
    ref = _metrics(K.FULL, small, y, gg, early_exit=False, **kw)
    before = I._advance._cache_size()
    blocks = _metrics(K.FULL, small, y, gg, segment_steps=300, block_lanes=8, **kw)
    assert I._advance._cache_size() == before + 1
    kept = _metrics(K.FULL, small, y, gg, segment_steps=300, block_lanes=8, min_bucket=40, **kw)
    for name in K.METRICS:
        np.testing.assert_array_equal(blocks[name], ref[name], err_msg=name)
        np.testing.assert_array_equal(kept[name], ref[name], err_msg=name)
    stops = ref["t_stop"]
    assert len(np.unique(np.round(stops))) > 4 and (stops < 4.0).sum() > 8  # blocks emptied
    with pytest.raises(ValueError, match="block_lanes = 4"):
        _metrics(K.FULL, small, y, gg, block_lanes=4, **kw)


@pytest.mark.parametrize("realistic", [False, True])
def test_steps_per_iteration_change_no_metric(small, realistic):
    """The early-exit loop takes STEPS_PER_ITERATION RK steps per loop iteration; with the
    default and with 3 (segments of 299 steps: the last iteration of a segment runs past its
    end, where every lane must be inactive) the metrics are those of the one-step reference
    loop bit for bit, in the ideal loop and in the realistic loop (held commands, encoder,
    velocity filter and coil states: controller memory that a step not taken must keep)."""
    default = K.Schedule().steps_per_iteration
    assert default > 1  # the default path is the unrolled one
    y0, g = _mixed_batch(small)
    rng = np.random.default_rng(11)
    y = jnp.concatenate([y0, y0 * (1.0 + 0.01 * rng.standard_normal(y0.shape))], axis=1)
    gg = K.Gains(i0=jnp.tile(g["i0"], 2) * rng.uniform(0.5, 1.5, 16), eta=0.2)
    rz = None
    if realistic:
        rz = K.Realism(update_every=7, encoder_step=2e-4, velocity_filter=5e-3, coil_L=0.02)
    kw = dict(dt=1e-3, t_end=6.0, law="feedback_decay", realism=rz)
    ref = _metrics(K.FULL, small, y, gg, early_exit=False, **kw)
    for unroll in (default, 3):
        got = _metrics(K.FULL, small, y, gg, segment_steps=299, block_lanes=8,
                       steps_per_iteration=unroll, **kw)  # fmt: skip
        for name in K.METRICS:
            np.testing.assert_array_equal(got[name], ref[name], err_msg=f"{unroll}: {name}")
    stops = ref["t_stop"]
    assert (stops < 6.0).sum() >= 4 and len(np.unique(np.round(stops, 3))) > 4  # stops vary
    with pytest.raises(ValueError, match="steps_per_iteration = 0"):
        _metrics(K.FULL, small, y, gg, steps_per_iteration=0, **kw)


def test_each_trajectory_same_alone_as_in_a_mixed_batch(small):
    y0, g = _mixed_batch(small)
    kw = dict(dt=1e-3, t_end=20.0, law="feedback_decay")
    batch = _metrics(K.FULL, small, y0, g, **kw)
    for j in range(y0.shape[1]):
        alone = _metrics(K.FULL, small, y0[:, j : j + 1], K.Gains(i0=g["i0"][j], eta=0.2), **kw)
        for name in K.METRICS:
            np.testing.assert_array_equal(alone[name][0], batch[name][j], err_msg=(j, name))


def test_status_codes_never_pollute_metrics(small):
    y0, g = _mixed_batch(small)
    m = _metrics(K.FULL, small, y0, g, dt=1e-3, law="feedback_decay")
    nonfinite = m["status"] == K.Status.NONFINITE
    invalid = m["status"] == K.Status.INVALID
    assert nonfinite[7] and invalid[5]  # NaN initial phase; i0 = 20 A throws pendulum 1 out
    for name in ("P_min", "P_max", "P_end", "E_end", "i_peak", "coil_energy", "t_stop"):
        assert np.isfinite(m[name][~nonfinite]).all(), name
    assert not m["success"][nonfinite | invalid].any()
    # the excursion stops before |phi| exceeds phi_max: t_stop is the last valid step
    assert 0 < m["t_stop"][5] < 20.0


def test_frozen_at_singular_boundary_is_status_3(small):
    y0 = jnp.array([[30.0], [0.02], [np.pi - 0.001]])
    m = _metrics(K.EPD, small, y0, K.Gains(i0=0.35), dt=0.01)
    assert m["status"][0] == K.Status.SINGULAR
    assert m["P_min"][0] <= -0.999 and m["success"][0]


def test_energy_floor_stops_every_model(small):
    for model, y0 in [
        (K.FULL, K.state_from_epd(5.0, 0.0, 0.3, 0.0, small.Omega)),
        (K.ENVELOPE, K.envelope_from_epd(5.0, 0.0, 0.3)),
    ]:
        m = _metrics(model, small, y0[:, None], K.Gains(), dt=1e-3, t_end=30.0, law="none")
        assert m["status"][0] == 0 and m["t_stop"][0] < 30.0
        assert m["E_end"][0] < 0.01 * 5.0 <= m["E_end"][0] * 1.05


def test_float32_runs_in_float32_with_the_labels_of_float64(small):
    """The float32 option (integrator.precision): every model runs in float32 end to end (a
    float64 constant anywhere in the step would promote the loop's carry and stop it) and
    gives the float64 labels on the mixed batch; float64 inputs give float64 metrics."""
    y0, g = _mixed_batch(small)
    kw = dict(dt=1e-3, t_end=8.0, law="feedback_decay")
    cases = [(K.FULL, y0), (K.ENVELOPE, K.envelope_from_epd(30.0, jnp.linspace(-0.9, 0.9, 8), 1.0))]
    for model, y in cases:
        m64 = _metrics(model, small, y, g, **kw)
        m32 = _metrics(model, small, np.asarray(y).astype(np.float32), g, **kw)
        assert m32["t_stop"].dtype == np.float32 and m64["t_stop"].dtype == np.float64
        np.testing.assert_array_equal(m32["success"], m64["success"], err_msg=model.name)
        np.testing.assert_array_equal(m32["status"], m64["status"], err_msg=model.name)
        assert 0 < m64["success"].sum() < len(m64["success"])  # both labels to agree on


def test_coil_energy_of_constant_current(small):
    """Open loop with B = 0 holds i1 = A, i2 = -A: coil energy = R 2 A^2 t_stop (Table 1 R)."""
    y0 = K.state_from_epd(jnp.array([10.0]), jnp.array([0.0]), jnp.array([1.0]), 0.0, small.Omega)
    g = K.Gains(A=0.1, B=0.0, tk=1.0)
    m = _metrics(K.FULL, small, y0, g, dt=1e-3, t_end=2.0, law="open_loop")
    assert m["t_stop"][0] == pytest.approx(2.0)
    assert m["i_peak"][0] == pytest.approx(0.1, rel=1e-12)
    assert m["coil_energy"][0] == pytest.approx(10.9 * 2 * 0.01 * 2.0, rel=1e-9)


def test_target_one_mirrors_target_two(small):
    """Swapping the pendulums (P -> -P, Delta -> -Delta, c1 <-> c2) and the target mirrors
    the law: the same localization time, on the other pendulum."""
    E0, P0, D0 = 30.0, 0.3, 2.2
    y2 = K.state_from_epd(jnp.array([E0]), jnp.array([P0]), jnp.array([D0]), 0.0, small.Omega)
    y1 = K.state_from_epd(jnp.array([E0]), jnp.array([-P0]), jnp.array([-D0]), D0, small.Omega)
    swapped = small._replace(zeta1=small.zeta2, zeta2=small.zeta1)
    g = K.Gains(i0=0.35)
    kw = dict(dt=1e-3, t_end=20.0)
    m2 = K.integrate_metrics(
        K.Spec(K.FULL, K.Controller("feedback", target=2), **kw), y2, K.Inputs(small, g)
    )
    m1 = K.integrate_metrics(
        K.Spec(K.FULL, K.Controller("feedback", target=1), **kw), y1, K.Inputs(swapped, g)
    )
    assert m2["success"][0] and m1["success"][0]
    assert m1["t_reach"][0] == pytest.approx(m2["t_reach"][0], rel=1e-3)
    assert m1["P_max"][0] == pytest.approx(-m2["P_min"][0], abs=1e-6)


def test_eigenfrequencies_5_are_the_linearized_full_model():
    """omega^2 of (5) are minus the eigenvalues of d(dv/dt)/dphi of (6)-(7) at rest, with
    constant currents, friction and damping off."""
    p = K.model_params(K.PRESETS["large"])._replace(zeta1=0.0, zeta2=0.0, alpha=0.0)
    for i1, i2 in [(0.0, 0.0), (0.5, -0.5), (1.0, 0.2), (-0.4, -0.8), (2.0, 2.5)]:
        Jm = jax.jacfwd(lambda y, i1=i1, i2=i2: K.full_rhs(0.0, y, p, i1, i2))(jnp.zeros(4))
        stiffness = -np.asarray(Jm)[np.ix_([1, 3], [0, 2])]
        expect = np.sort(np.linalg.eigvalsh(stiffness))
        got = np.array(K.eigenfrequencies_squared(p, i1, i2))
        np.testing.assert_allclose(got, expect, rtol=1e-10, atol=1e-9)


def test_equilibrium_classification_fig4():
    p = K.model_params(K.PRESETS["large"])
    assert int(K.classify_equilibrium(p, 0.0, 0.0)) == K.MINIMUM
    assert int(K.classify_equilibrium(p, -1.0, -1.0)) == K.MINIMUM  # attracting keeps a minimum
    assert int(K.classify_equilibrium(p, 1.0, -1.0)) == K.SADDLE
    assert int(K.classify_equilibrium(p, 1.0, 1.0)) == K.MAXIMUM
    # on the boundary omega_1^2 = 0 for equal currents: i = (Omega^2 (1+beta) - beta Omega^2)/(2k)
    i_crit = float(p.Omega) ** 2 / (2 * float(p.kmag))
    assert int(K.classify_equilibrium(p, 0.99 * i_crit, 0.99 * i_crit)) == K.MINIMUM
    assert int(K.classify_equilibrium(p, 1.01 * i_crit, 1.01 * i_crit)) == K.SADDLE


def test_tableau_invariants_are_checked():
    with pytest.raises(ValueError, match="sum"):
        K.ButcherTableau(a=((), (0.5,)), b=(0.5, 0.4), c=(0.0, 0.5), order=2)
    with pytest.raises(ValueError, match="row-sum"):
        K.ButcherTableau(a=((), (0.5,)), b=(0.5, 0.5), c=(0.0, 0.4), order=2)


def test_control_law_values(small):
    """(19), (22), (24) and the target mirror, evaluated at known inputs."""
    g = K.Gains(i0=0.35, eta=0.2, A=0.001, B=0.055, tk=40.0)
    obs = K.Observation(E=30.0, P=0.1, Q=-0.8)
    p = small
    i1, i2 = K.Controller("feedback").currents(1.0, obs, g, p)
    assert (float(i1), float(i2)) == pytest.approx((0.35 * 0.8, -0.35 * 0.8))
    i1, i2 = K.Controller("feedback_decay").currents(1.0, obs, g, p)
    decay = 1.0 - np.exp(-0.2 * 30.0)
    assert (float(i1), float(i2)) == pytest.approx((0.28 * decay, -0.28 * decay))
    c = 0.001 + 0.055 * np.sin(np.pi * 10.0 / 40.0) ** 2
    i1, i2 = K.Controller("open_loop", coils="opposite").currents(10.0, obs, g, p)
    assert (float(i1), float(i2)) == pytest.approx((c, -c))
    i1, i2 = K.Controller("open_loop", coils="first").currents(10.0, obs, g, p)
    assert (float(i1), float(i2)) == pytest.approx((c, 0.0))
    i1, i2 = K.Controller("open_loop", coils="first", target=1).currents(10.0, obs, g, p)
    assert (float(i1), float(i2)) == pytest.approx((0.0, c))
    i1, i2 = K.Controller("none").currents(10.0, obs, g, p)
    assert float(i1) == 0.0 and float(i2) == 0.0


def test_one_compiled_program_serves_every_step(caplog):
    """The step is a runtime argument of the compiled loop (a multi-fidelity sweep's
    coarse screen, its step check and the full pass share one program): integrating at
    other steps compiles nothing new, and each step gives its own trajectory."""
    import logging

    p = K.model_params(K.PRESETS["small"], 1e-3)
    n = 24
    y0 = K.state_from_epd(np.full(n, 20.0), np.zeros(n), np.linspace(0, 6, n), 0.0, p.Omega)
    inputs = K.Inputs(p, K.Gains(i0=0.35, eta=0.2))
    law = K.Controller("feedback_decay")
    out = {1e-3: K.integrate_metrics(K.Spec(K.FULL, law, dt=1e-3, t_end=2.0), y0, inputs)}
    jax.config.update("jax_log_compiles", True)
    try:
        with caplog.at_level(logging.WARNING):
            for dt in (4e-3, 2e-3):
                spec = K.Spec(K.FULL, law, dt=dt, t_end=2.0)
                out[dt] = K.integrate_metrics(spec, y0, inputs)
    finally:
        jax.config.update("jax_log_compiles", False)
    compiled = [r.getMessage() for r in caplog.records if "Compiling jit(_" in r.getMessage()]
    assert compiled == [], compiled
    assert not np.array_equal(out[1e-3]["P_min"], out[4e-3]["P_min"])
    # each step's own arithmetic: the 2 ms run lies between, closer to the 1 ms one (RK4)
    e4 = np.abs(out[4e-3]["P_end"] - out[1e-3]["P_end"]).max()
    e2 = np.abs(out[2e-3]["P_end"] - out[1e-3]["P_end"]).max()
    assert e2 < e4


def test_s_low_is_the_least_share_from_the_reach_on_along_the_saved_trajectory():
    """kernels.SCREEN_METRICS["s_low"] (the coarse screen's hold margin is s_low - s_hold):
    the minimum of s = -P (target 2) over every step from the first with s >= s_reach to
    t_stop, checked against the same trajectories saved at every step; NaN where s never
    reaches s_reach (the third lane's s_reach = 1.5). The hold is never lost and the energy
    never stops them (s_hold = -2, e_floor = 0), so both runs cover the same steps."""
    p = K.model_params(K.PRESETS["small"], 1e-3)
    E0, P0 = np.array([10.0, 20.0, 10.0]), np.array([0.0, 0.5, 0.0])
    y0 = K.state_from_epd(E0, P0, np.zeros(3), 0.0, p.Omega)
    law = K.Controller("feedback_decay")
    records = (*K.METRICS.values(), K.SCREEN_METRICS["s_low"])
    spec = K.Spec(K.FULL, law, dt=1e-3, t_end=4.0, metrics=records)
    s_reach = np.array([0.9, 0.9, 1.5])
    th = K.Thresholds(s_reach=jnp.asarray(s_reach), s_hold=-2.0, e_floor=0.0)
    inputs = K.Inputs(p, K.Gains(i0=0.35, eta=0.2))
    m = K.integrate_metrics(spec, y0, inputs._replace(thresholds=th))
    assert np.all(m["t_stop"] == 4.0)
    dipped = 0
    for j in range(3):
        traj = K.integrate_trajectory(spec, y0[:, j], inputs, save=K.SaveAt(dt=1e-3))
        s = -K.trajectory_series(spec, traj, inputs)["P"]
        at = np.flatnonzero(s >= s_reach[j])
        if at.size == 0:
            assert np.isnan(m["s_low"][j]) and np.isnan(m["t_reach"][j])
            continue
        assert m["s_low"][j] == pytest.approx(s[at[0] :].min(), rel=1e-9, abs=1e-12)
        dipped += s[at[0] :].min() < s[at[0]] - 0.05  # a running minimum, not s at the reach
    assert dipped >= 1
    assert np.isfinite(m["s_low"][:2]).all() and np.isnan(m["s_low"][2])
