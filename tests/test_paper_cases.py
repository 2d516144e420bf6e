"""Physics statements of the paper, checked on the paper-case configs (full model (6)-(7)).

s = -P (target pendulum 2); "localized" means s >= s_reach = 0.9, i.e. P <= -0.9.
Measured with dt = 1e-3 s, friction_eps = 1e-3 rad/s (numbers in the comments are this
code's; they move by < 2e-3 s when dt or friction_eps is halved).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from _sweep_cli import CONFIGS

from sweep.config import load_config
from sweep.simulate import simulate, simulate_metrics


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
    P = -1', with Q < 0 during the process. Measured: P <= -0.9 first at 11.91 s,
    P <= -0.99 at 12.46 s (the averaged model: 11.72 s). The window 11-13 s is the paper's
    'about 12 s' read off a 40 s axis (+-1 s); it is tight enough to catch a wrong factor in
    the magnetic torque, loose enough for the paper's figure reading."""
    ds = simulate(cfg("fig05_open_loop"))
    t, P, Q = ds.t.values, ds.P.values, ds.Q.values
    t_reach = float(ds.t_reach)
    assert 11.0 <= t_reach <= 13.0
    assert 11.0 <= t[P <= -0.9][0] <= 13.0  # the saved series agrees with the metric
    assert 11.5 <= t[P <= -0.99][0] <= 13.0  # "P = -1" to the width of a line
    assert P.min() < -0.99
    assert bool(ds.success)
    assert Q[t <= 15.0].max() < 0.0  # predominantly antiphase throughout the transfer


def test_fig05_free_system_does_not_localize():
    """Free vibration from the same state: P stays > -0.9 up to 15 s (min P is -0.06 there)."""
    m = never_localized("fig05_free", t_end=15.0)
    assert math.isnan(m["t_reach"]) and m["P_min"] > -0.9
    assert not m["success"]


@pytest.mark.parametrize(
    ("case", "tk"), [("fig08", 10.31), ("fig10", 11.236)], ids=["fig08", "fig10"]
)
def test_open_loop_localizes_within_its_window_and_the_free_system_does_not(case, tk):
    """Figs 8 and 10: the currents move the energy to pendulum 2 before t = tk (measured
    t_reach 4.75 s and 5.07 s); the free runs stay above P = -0.9 (min P -0.58 and -0.12)."""
    m = metrics(f"{case}_open_loop")
    assert m["t_reach"] <= tk and m["P_min"] <= -0.9 and m["status"] == 0
    free = never_localized(f"{case}_free")
    assert math.isnan(free["t_reach"]) and free["P_min"] > -0.9


def test_fig07_localizes_and_its_free_run_does_not():
    """Fig. 7 (first coil only, B = 0.08 A): measured t_reach 11.48 s, held to the energy
    floor (success). The free run stays above P = -0.9 while E > 1 % E(0) (to 21.4 s)."""
    m = metrics("fig07_open_loop")
    assert m["t_reach"] <= 38.6 and m["success"]
    free = metrics("fig07_free")
    assert math.isnan(free["t_reach"]) and not free["success"]


@pytest.mark.parametrize(
    "case", ["fig13_antiphase", "fig13_rotating", "fig13_rotating_i0_0.5", "fig13_inphase"]
)
def test_fig13_feedback_localizes_every_initial_mode(case):
    """Sec. 7, (22): from antiphase, rotating and inphase starts the energy goes to pendulum 2
    and stays (measured t_reach 3.06, 4.72, 4.45 (i0 = 0.5), 3.05 s; all succeed)."""
    m = metrics(case)
    assert m["success"] and m["status"] == 0
    assert m["t_reach"] <= 20.0 and m["P_min"] < -0.99


def test_fig13_free_system_does_not_localize():
    """Without currents P stays > -0.9 while E > 1 % E(0) (to 13.9 s; min P -0.08). Later, at
    under 1 % of the energy, dry friction stops pendulum 1 first and P dips to -0.92 at 15.6 s:
    that is the energy floor's business, not localization."""
    free = metrics("fig13_free")
    assert math.isnan(free["t_reach"]) and free["P_min"] > -0.9 and not free["success"]
    assert free["t_stop"] < 20.0  # stopped by the energy floor


def test_fig13_stronger_current_holds_the_rotating_case_closer_to_p_minus_1():
    """Sec. 7: the fluctuation of the rotating case 'can be reduced by increasing i0'.
    Measured: max P over 6-14 s is -0.858 at i0 = 0.35 A and -0.961 at i0 = 0.5 A."""
    p35 = simulate(cfg("fig13_rotating"))
    p50 = simulate(cfg("fig13_rotating_i0_0.5"))
    after = slice(6.0, 14.0)  # localized and above the energy floor in both runs
    assert np.max(p50.P.sel(t=after).values) < np.max(p35.P.sel(t=after).values)
