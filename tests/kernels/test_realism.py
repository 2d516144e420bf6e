"""Sensor and actuator realism ([realism], kernels._realism): every switch off is the ideal
loop bit for bit, a current limit above the law's peak changes nothing, and each imperfection
converges to the ideal result as it vanishes (finer encoder, shorter update period, smaller
coil inductance); the zero-order hold and the coil lag as they are meant, seeded noise, grid
dimensions per lane, and the refusals."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import kernels as K
from sweep.config import ConfigError, config_from_dict
from sweep.engine.batch import evaluate_points

BASE = {
    "control": {"law": "feedback_decay", "i0": 0.35, "eta": 0.2},
    "integrator": {"t_end": 8.0},
}


def _points(n=16, seed=5):
    """Initial states that localize (ideal t_reach 0.9-5.4 s): t_reach is a smooth
    function of every imperfection there."""
    rng = np.random.default_rng(seed)
    return {
        "E0": rng.uniform(10, 35, n),
        "P0": rng.uniform(-0.5, 0.8, n),
        "Delta0": rng.uniform(0, 2 * np.pi, n),
        "i0": np.full(n, 0.35),
        "eta": np.full(n, 0.2),
    }


PTS = _points()


def _cfg(realism=None, **sections):
    data = {k: dict(v) for k, v in BASE.items()}
    for k, v in sections.items():
        data[k] = {**data.get(k, {}), **v}
    if realism is not None:
        data["realism"] = realism
    return config_from_dict(data)


def _run(realism=None, pts=PTS, **sections):
    return evaluate_points(_cfg(realism, **sections), pts)


def _same(a, b):
    for k in b:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k, strict=True)


@pytest.fixture(scope="module")
def ideal():
    out = _run()
    assert out["success"].all() and np.isfinite(out["t_reach"]).all()
    return out


def _t_err(out, ref) -> float:
    return float(np.max(np.abs(out["t_reach"] - ref["t_reach"])))


# -- off is off, limits above the peak -----------------------------------------------------------


@pytest.mark.parametrize("kind", ["full", "averaged"])
def test_every_realism_switch_off_is_the_ideal_loop_exactly(kind):
    model = {"kind": kind}
    ideal = _run(model=model)
    _same(_run({}, model=model), ideal)
    _same(_run({"coil_dynamics": False}, model=model), ideal)
    cfg = _cfg({}, model=model)
    assert cfg.to_toml().count("[realism]") == 1


@pytest.mark.parametrize(
    "stages",
    [{}, {"update_period": 0.02}, {"encoder_step": 0.36}, {"coil_dynamics": True}],
    ids=["ideal", "hold", "encoder", "coil"],
)
def test_a_current_limit_above_the_laws_peak_changes_nothing(stages):
    """feedback_decay's |i| <= i0 (1 - exp(-eta E)) |Q| < i0: i_max = i0 never binds, and
    every bit stays; a lower limit binds and caps i_peak."""
    base = _run(stages or None)
    _same(_run({**stages, "i_max": 0.35}), base)
    _same(_run({**stages, "i_max": 10.0}), base)
    capped = _run({**stages, "i_max": 0.2})
    assert capped["i_peak"].max() <= 0.2 + 1e-15
    assert not np.array_equal(capped["coil_energy"], base["coil_energy"])


def test_averaged_model_takes_the_hold_and_the_limit():
    model = {"kind": "averaged"}
    ideal = _run(model=model)
    _same(_run({"i_max": 0.35}, model=model), ideal)
    held = _run({"update_period": 0.5}, model=model)
    assert _t_err(held, ideal) > 0.05
    assert _t_err(_run({"update_period": 0.1}, model=model), ideal) < _t_err(held, ideal)


def test_a_limit_the_law_cannot_reach_is_dropped_and_one_it_can_reach_is_kept():
    """Controller.limit: no clip in the program for a limit at or above the law's peak (on
    every lane), a clip where one lane can bind."""
    fb = K.Controller("feedback_decay")
    g = fb.gains_of({"i0": np.array([0.2, 0.35]), "eta": 0.2, K.I_MAX: 0.35})
    assert K.I_MAX not in fb.limit(g)
    g = fb.gains_of({"i0": np.array([0.2, 0.35]), K.I_MAX: np.array([0.5, 0.3])})
    assert list(fb.limit(g)[K.I_MAX]) == [0.5, 0.3]  # lane 2 can bind: kept for both
    assert K.I_MAX not in fb.limit(fb.gains_of({}))
    ol = K.Controller("open_loop")
    g = ol.gains_of({"A": -0.1, "B": 0.3, K.I_MAX: 0.2})  # c(t) in [-0.1, 0.2]
    assert K.I_MAX not in ol.limit(g)
    assert ol.limit({**g, K.I_MAX: 0.19})[K.I_MAX] == 0.19
    # the same metrics as without the limit, and a limit that binds changes them
    free = _run({"i_max": 0.35})
    _same(free, _run())
    assert not np.array_equal(_run({"i_max": 0.3})["i_peak"], free["i_peak"])


def test_the_supply_voltage_limit_caps_the_coil_current_at_v_max_over_r():
    out = _run({"coil_dynamics": True, "v_max": 2.0})
    R = K.PRESETS["small"].R
    assert out["i_peak"].max() <= 2.0 / R + 1e-15
    assert out["i_peak"].max() > 0.99 * 2.0 / R  # it binds


# -- convergence to the ideal ------------------------------------------------------------------


def test_finer_encoder_steps_converge_to_the_ideal_result(ideal):
    """A finer encoder with the lighter velocity filter it allows (the estimate's noise goes
    as q / sqrt(tau): tau shrinks with q) approaches the ideal t_reach monotonically."""
    pairs = [(0.36, 0.01), (0.12, 0.01 / 3), (0.04, 0.01 / 9), (0.04 / 3, 0.01 / 27),
             (0.04 / 9, 0.01 / 81), (0.04 / 27, 0.01 / 243)]  # fmt: skip
    errs = [_t_err(_run({"encoder_step": q, "velocity_filter": tau}), ideal) for q, tau in pairs]
    assert errs[0] > 0.05  # the rig's encoder and a 10 ms filter move t_reach noticeably
    assert all(b < a for a, b in itertools.pairwise(errs)), errs
    assert errs[-1] < 2e-3, errs


def test_shorter_update_periods_converge_to_the_ideal_result_at_first_order(ideal):
    periods = [0.04, 0.02, 0.01, 0.005, 0.002, 0.001]
    errs = [_t_err(_run({"update_period": T}), ideal) for T in periods]
    assert all(b < a for a, b in itertools.pairwise(errs)), errs
    # a zero-order hold delays the command by about half a period
    assert all(0.2 * T < e < 1.5 * T for T, e in zip(periods, errs, strict=True)), errs
    assert errs[-1] < 2e-3


def test_smaller_coil_inductance_converges_to_the_ideal_result(ideal):
    """The coil's lag L/R (2 ms at Table 1's 22 mH) shifts t_reach in proportion; a finer
    step lets L go below what dt = 1 ms allows (dt <= L/R)."""
    fine = {"integrator": {"t_end": 8.0, "dt": 2.5e-4}}
    ref = _run(**fine)
    Ls = [22e-3, 11e-3, 5.5e-3, 2.75e-3]
    errs = [_t_err(_run({"coil_dynamics": True}, model={"params": {"L": L}}, **fine), ref)
            for L in Ls]  # fmt: skip
    assert all(1.6 < a / b < 2.4 for a, b in itertools.pairwise(errs)), errs
    assert errs[-1] < 1e-3 and errs[0] > 1e-3, errs


# -- the stages as they are meant ---------------------------------------------------------------


def test_zero_order_hold_holds_the_command_between_updates(small):
    ctrl = K.Controller("feedback")
    y0 = K.FULL.from_epd(30.0, 0.02, 3.1, small)
    m = 37
    cur = K.integrate_trajectory(
        K.Spec(K.FULL, ctrl, dt=1e-3, t_end=2.0), y0, K.Inputs(small, {"i0": 0.35}),
        save=K.SaveAt(dt=1e-3), loop=K.Loop(realism=K.Realism(update_every=m)),
    ).currents  # fmt: skip
    jumps = np.flatnonzero(np.any(np.diff(cur, axis=0) != 0, axis=1)) + 1
    assert len(jumps) > 20 and np.all(jumps % m == 0)
    assert np.all(np.abs(cur[:, 0] + cur[:, 1]) == 0)  # i2 = -i1 as the law says


def test_coil_current_follows_the_first_order_lag(small):
    """Open loop i_cmd(t) = A + B sin^2(pi t / tk) through L di/dt = R (i_cmd - i), i(0) =
    i_cmd(0): the integrated coil current against an independent solution (DOP853)."""
    A, B, tk = 0.1, 0.3, 0.25
    L, R = 22e-3, float(small.R)
    ctrl = K.Controller("open_loop", coils="first")
    y0 = K.FULL.from_epd(20.0, 0.0, 1.0, small)
    t, _, cur = K.integrate_trajectory(
        K.Spec(K.FULL, ctrl, dt=2.5e-4, t_end=0.5), y0, K.Inputs(small, {"A": A, "B": B, "tk": tk}),
        save=K.SaveAt(dt=2.5e-4), loop=K.Loop(realism=K.Realism(coil_L=L)),
    )  # fmt: skip

    def rate(tt, i):
        return R / L * (A + B * np.sin(np.pi * tt / tk) ** 2 - i)

    ref = solve_ivp(rate, (0, 0.5), [A], t_eval=t, method="DOP853", rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(cur[:, 0], ref.y[0], atol=1e-7)
    command = A + B * np.sin(np.pi * t / tk) ** 2
    # the lag is there: a first-order lag trails a ramp by tau = L/R times its slope
    lag = np.max(np.abs(cur[:, 0] - command))
    tau_slope = L / R * B * np.pi / tk
    assert 0.8 * tau_slope < lag < 1.05 * tau_slope, (lag, tau_slope)
    np.testing.assert_array_equal(cur[:, 1], 0.0)


def test_noise_is_seeded_per_point_and_vanishes_with_its_std(ideal):
    noisy = {"noise_std": 0.1}
    a = _run(noisy)
    _same(_run(noisy), a)
    other_seed = evaluate_points(
        _cfg(noisy, uncertainty={"samples": 1, "seed": 2}), PTS
    )  # one sample per point: another noise realization
    assert not np.array_equal(other_seed["t_reach"][:, 0], a["t_reach"])
    # keyed by the point's index, not by its batch: points 3..9 alone give the same values
    part = {k: v[3:10] for k, v in PTS.items()}
    alone = evaluate_points(_cfg(noisy), part, index=np.arange(3, 10))
    for k in ("t_reach", "coil_energy", "P_end"):
        np.testing.assert_array_equal(alone[k], a[k][3:10])
    exact = _run({"noise_std": 0.0})
    tiny = _run({"noise_std": 1e-7})
    assert _t_err(tiny, exact) < 1e-5 < _t_err(a, exact)


def test_swept_realism_values_per_lane_equal_their_uniform_runs():
    pts = {k: np.concatenate([v, v]) for k, v in PTS.items()}
    pts["update_period"] = np.repeat([0.001, 0.05], 16)
    pts["encoder_step"] = np.repeat([0.36, 0.09], 16)
    grid = {"update_period": [0.001, 0.05], "encoder_step": [0.36, 0.09]}
    both = evaluate_points(_cfg(grid=grid), pts)
    for j, (T, q) in enumerate([(0.001, 0.36), (0.05, 0.09)]):
        one = _run({"update_period": T, "encoder_step": q})
        for k in one:
            np.testing.assert_array_equal(both[k][16 * j : 16 * (j + 1)], one[k], err_msg=k)


def test_simulate_shows_the_held_currents():
    from sweep.views.simulate import simulate

    cfg = _cfg({"update_period": 0.1}, integrator={"t_end": 2.0}, simulate={"save_dt": 0.01})
    ds = simulate(cfg)
    i1 = ds.i1.values
    blocks = i1[:-1].reshape(-1, 10)  # 10 saves per update period
    assert np.all(blocks == blocks[:, :1]) and len(np.unique(blocks[:, 0])) > 5
    assert "update_period 0.1 s" in ds.attrs["realism"]


# -- refusals ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "data,key",
    [
        ({"model": {"kind": "averaged"}, "realism": {"encoder_step": 0.36}}, "encoder_step"),
        ({"model": {"kind": "averaged"}, "realism": {"noise_std": 0.1}}, "noise_std"),
        ({"model": {"kind": "averaged"}, "realism": {"coil_dynamics": True}}, "coil_dynamics"),
        ({"model": {"kind": "averaged"}, "grid": {"encoder_step": [0.1, 0.36]}}, "encoder_step"),
        ({"model": {"kind": "averaged"}, "realism": {"update_period": 0.25}}, "update_period"),
        ({"realism": {"update_period": 0.0025}}, "realism.update_period"),
        ({"grid": {"update_period": [0.001, 0.0015]}}, "grid.update_period"),
        ({"realism": {"velocity_filter": 0.01}}, "realism.velocity_filter"),
        ({"realism": {"v_max": 5.0}}, "realism.v_max"),
        ({"realism": {"coil_dynamics": True}, "integrator": {"dt": 0.004}}, "integrator.dt"),
        (
            {
                "realism": {"coil_dynamics": True},
                "uncertainty": {"params": {"L": {"dist": "normal", "rel": 0.1}}},
            },
            "uncertainty.params.L",
        ),
        ({"realism": {"encoder_step": -1.0}}, "realism.encoder_step"),
        ({"realism": {"i_max": 0.0}}, "realism.i_max"),
        ({"grid": {"i_max": [0.0, 0.2]}}, "grid.i_max"),
        ({"realism": {"encoder_stepp": 0.36}}, "realism.encoder_stepp"),
    ],
)
def test_bad_realism_is_refused_naming_the_key(data, key):
    with pytest.raises(ConfigError) as err:
        config_from_dict(data)
    msg = str(err.value)
    assert key in msg and "\n" not in msg, msg


def test_cli_refuses_encoder_on_the_averaged_model_with_exit_2_and_writes_nothing(tmp_path):
    from tests._cli import sweep as run_sweep
    from tests._cli import tree

    (tmp_path / "bad.toml").write_text(
        '[model]\nkind = "averaged"\n[realism]\nencoder_step = 0.36\n'
    )
    before = tree(tmp_path)
    r = run_sweep("run", "bad.toml", "-o", "out/bad.zarr", cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    line = r.stderr.strip()
    assert "\n" not in line and "realism.encoder_step" in line and "averaged" in line, line
    assert tree(tmp_path) == before


def test_the_encoder_rounds_to_its_step_and_the_velocity_estimate_is_exact_on_a_quadratic():
    """The sensor stages' formulas themselves (kernels._realism): phi_m = q round(phi / q),
    within q / 2 of the angle; the three-point backward difference (3 phi_n - 4 phi_(n-1) +
    phi_(n-2)) / (2 dt) is exact for a quadratic in t; the low-pass moves the estimate by
    dt / (tau + dt) of the gap (tau = 0: the raw difference)."""
    from kernels._realism import Realism, estimate, measure

    q = np.deg2rad(0.36)
    phi = np.linspace(-1.1, 1.1, 2001)
    m1, m2 = measure(phi, -phi, Realism(encoder_step=q), 0)
    m1, m2 = np.asarray(m1), np.asarray(m2)
    np.testing.assert_allclose(m1 / q, np.round(m1 / q), atol=1e-9)  # whole steps
    assert np.max(np.abs(m1 - phi)) <= 0.5 * q * (1 + 1e-12)
    np.testing.assert_array_equal(m2, -m1)  # symmetric about 0
    assert len(np.unique(m1)) == len(np.unique(np.round(phi / q)))

    dt, a, b, c = 1e-3, 0.3, -1.7, 4.2
    t = np.array([0.5, 1.0, 2.0])  # t_n, the estimate's time
    ph = [a + b * s + c * s * s for s in (t, t - dt, t - 2 * dt)]
    exact = b + 2 * c * t
    v = estimate(*ph, np.zeros(3), Realism(velocity_filter=0.0), dt)
    np.testing.assert_allclose(np.asarray(v), exact, rtol=1e-9)
    tau, v_old = 0.005, np.array([1.0, -2.0, 0.5])
    v = estimate(*ph, v_old, Realism(velocity_filter=tau), dt)
    np.testing.assert_allclose(np.asarray(v), v_old + dt / (tau + dt) * (exact - v_old), rtol=1e-9)
