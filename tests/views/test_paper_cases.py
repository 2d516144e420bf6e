"""Physics statements of the paper, checked on the paper-case configs (full model (6)-(7)).

s = -P (target pendulum 2); "localized" means s >= s_reach = 0.9, i.e. P <= -0.9.

Every time is asserted against the value this code measures at the configs' settings
(dt = 1e-3 s, friction_eps = 1e-3 rad/s) within a tolerance that catches a 5 % change: 1 % for
localization times (they move by < 0.3 ms, i.e. < 1e-4 relative, when dt and friction_eps are
both halved: the tolerance is physics, not numerics), 1 % for energy-floor stop times (they
move by <= 1 ms). Where the paper states a time (Fig. 5: "about 12 s") the measured value is
also checked against the paper's reading. The numbers were measured with
`sweep simulate CONFIG` (halved: `--set integrator.dt=5e-4 --set model.friction_eps=5e-4`).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import kernels as K
from sweep.config import load_config
from sweep.views.simulate import simulate, simulate_metrics
from tests._cli import CONFIGS

#: relative tolerance of a measured time: catches a 5 % change, 30x the numerical change
TIME = 0.01


def cfg(name: str, *overrides: str):
    return load_config(CONFIGS / f"{name}.toml", list(overrides))


def metrics(name: str, *overrides: str) -> dict[str, float]:
    return {k: float(v) for k, v in simulate_metrics(cfg(name, *overrides)).items()}


def never_localized(name: str, t_end: float | None = None) -> dict[str, float]:
    """Metrics of a run to t_end without the energy-floor stop: t_reach is NaN exactly when
    P > -0.9 at every step up to t_end."""
    over = ["success.e_floor=0.0"] + ([f"integrator.t_end={t_end}"] if t_end else [])
    return metrics(name, *over)


def test_fig05_localizes_on_pendulum_2_at_about_12_s():
    """Sec. 4.4: 'At about t = 12 sec, the energy distribution takes the lower boundary value
    P = -1', with Q < 0 during the process. Measured: P <= -0.9 first at t_reach = 11.913 s
    (11.913 s with dt, friction_eps halved), P <= -0.99 at 12.46 s on the 0.01 s saves, 22.7 %
    of the excitation left then (E_reach). The paper's 'about 12 s' is read off a 40 s axis."""
    ds = simulate(cfg("fig05_open_loop"))
    t, P, Q = ds.t.values, ds.P.values, ds.Q.values
    t_reach = float(ds.t_reach)
    assert t_reach == pytest.approx(11.913, rel=TIME)
    assert abs(t_reach - 12.0) <= 0.5  # the paper's reading
    assert float(ds.E_reach) == pytest.approx(0.2266, rel=0.01)
    assert t[P <= -0.9][0] == pytest.approx(t_reach, abs=0.01)  # the saved series agrees
    assert t[P <= -0.99][0] == pytest.approx(12.46, rel=TIME)  # "P = -1" to a line's width
    assert P.min() < -0.99
    assert bool(ds.success)
    assert Q[t <= 15.0].max() < 0.0  # predominantly antiphase throughout the transfer


def test_fig05_free_system_does_not_localize():
    """Free vibration from the same state: P stays > -0.9 up to 15 s; its minimum there is
    -0.0613 (-0.0609 halved); 2 % (0.0012) catches a 5 % change."""
    m = never_localized("fig05_free", t_end=15.0)
    assert math.isnan(m["t_reach"]) and m["P_min"] == pytest.approx(-0.0613, rel=0.02)
    assert not m["success"]


@pytest.mark.parametrize(
    ("case", "tk", "t_reach", "free_p_min"),
    [("fig08", 10.31, 4.7488, -0.5768), ("fig10", 11.236, 5.0699, -0.1225)],
    ids=["fig08", "fig10"],
)
def test_open_loop_localizes_within_its_window_and_the_free_system_does_not(
    case, tk, t_reach, free_p_min
):
    """Figs 8 and 10: the currents move the energy to pendulum 2 before t = tk (measured
    t_reach 4.7488 s and 5.0699 s; halved 4.7488, 5.0700); the free runs stay above P = -0.9
    (min P -0.5768 and -0.1225; halved -0.5769, -0.1228)."""
    m = metrics(f"{case}_open_loop")
    assert m["t_reach"] == pytest.approx(t_reach, rel=TIME) and m["t_reach"] <= tk
    assert m["P_min"] <= -0.9 and m["status"] == 0
    free = never_localized(f"{case}_free")
    assert math.isnan(free["t_reach"]) and free["P_min"] == pytest.approx(free_p_min, rel=0.02)


def test_fig07_localizes_and_its_free_run_does_not():
    """Fig. 7 (first coil only, B = 0.08 A): measured t_reach 11.482 s (halved 11.482 s),
    held to the energy floor (success, stopped at 27.28 s). The free run stays above P = -0.9
    while E > 1 % E(0): the floor stops it at 21.368 s (halved 21.367 s)."""
    m = metrics("fig07_open_loop")
    assert m["t_reach"] == pytest.approx(11.482, rel=TIME) and m["success"]
    assert m["t_stop"] == pytest.approx(27.28, rel=TIME)
    free = metrics("fig07_free")
    assert math.isnan(free["t_reach"]) and not free["success"]
    assert free["t_stop"] == pytest.approx(21.368, rel=TIME)


#: measured t_reach (s) and E_reach of the Fig. 13 starts (dt, friction_eps halved: 3.0609,
#: 4.7226, 4.4548, 3.0509 s; E_reach within 2e-4 of these)
FIG13 = {
    "fig13_antiphase": (3.0610, 0.6907),
    "fig13_rotating": (4.7223, 0.4634),
    "fig13_rotating_i0_0.5": (4.4547, 0.4786),
    "fig13_inphase": (3.0508, 0.6358),
}


@pytest.mark.parametrize("case", list(FIG13))
def test_fig13_feedback_localizes_every_initial_mode(case):
    """Sec. 7, (22): from antiphase, rotating and inphase starts the energy goes to pendulum 2
    and stays (all succeed), at the measured times of ``FIG13``."""
    t_reach, E_reach = FIG13[case]
    m = metrics(case)
    assert m["success"] and m["status"] == 0 and m["held"] == 1
    assert m["t_reach"] == pytest.approx(t_reach, rel=TIME)
    assert m["E_reach"] == pytest.approx(E_reach, rel=0.01)
    assert m["P_min"] < -0.99


def test_fig13_free_system_does_not_localize():
    """Without currents P stays > -0.9 while E > 1 % E(0): the floor stops it at 13.946 s
    (halved 13.945 s; min P -0.0753). Later, at under 1 % of the energy, dry friction stops
    pendulum 1 first and P dips below -0.9 at 15.57 s: that is the energy floor's business,
    not localization."""
    free = metrics("fig13_free")
    assert math.isnan(free["t_reach"]) and free["P_min"] > -0.9 and not free["success"]
    assert free["t_stop"] == pytest.approx(13.946, rel=TIME)  # stopped by the energy floor
    assert free["held"] == K.METRICS["held"].fill_value  # never reached: held has no value
    late = never_localized("fig13_free")
    assert late["t_reach"] == pytest.approx(15.574, rel=TIME) and late["E_reach"] < 1e-4


def test_fig13_stronger_current_holds_the_rotating_case_closer_to_p_minus_1():
    """Sec. 7: the fluctuation of the rotating case 'can be reduced by increasing i0'.
    Measured: max P over 6-14 s is -0.8577 at i0 = 0.35 A and -0.9615 at i0 = 0.5 A (halved
    -0.8573, -0.9656)."""
    p35 = simulate(cfg("fig13_rotating"))
    p50 = simulate(cfg("fig13_rotating_i0_0.5"))
    after = slice(6.0, 14.0)  # localized and above the energy floor in both runs
    top35, top50 = (float(np.max(ds.P.sel(t=after).values)) for ds in (p35, p50))
    assert top50 < top35
    assert top35 == pytest.approx(-0.8577, abs=0.005)
    assert top50 == pytest.approx(-0.9615, abs=0.006)
