"""The realistic loop's startup as docs/ROBUSTNESS.md states it: the first command is the
law's at t = 0, held to the first update at t = update_period; the coil starts settled at it
(i(0) = i_cmd(0)); the velocity estimator starts settled (no transient at the release)."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

from sweep.config import config_from_dict
from sweep.views.simulate import simulate

CASE = """\
[model]
kind = "full"
magnets = "small"
[control]
law = "feedback_decay"
i0 = 0.35
eta = 0.2
[integrator]
dt = 1e-3
t_end = 0.12
[simulate]
E0 = 20.0
P0 = 0.2
Delta0 = 1.0
save_dt = 0.001
"""


def _currents(realism: str = ""):
    text = CASE + (f"[realism]\n{realism}\n" if realism else "")
    ds = simulate(config_from_dict(tomllib.loads(text)))
    return ds.t.values, ds.i1.values


@pytest.fixture(scope="module")
def ideal():
    return _currents()


def test_the_first_command_is_the_laws_at_t0_held_to_the_first_update_by_a_settled_coil(ideal):
    """With a hold and the coil: the coil current starts at the first command (no inrush)
    and, the command being held from t = 0, stays at it exactly up to the first update at t
    = update_period; the first command is the law's at t = 0 (on the estimator's settled view
    of a near-exact encoder)."""
    t, i_ideal = ideal
    _, i = _currents("update_period = 0.05\ncoil_dynamics = true\nencoder_step = 1e-6")
    assert i[0] == pytest.approx(i_ideal[0], rel=1e-6) and abs(i[0]) > 1e-3
    first = t < 0.05 - 1e-9
    np.testing.assert_array_equal(i[first], i[0])  # held from t = 0, coil settled at it
    k = int(np.argmin(np.abs(t - 0.05)))
    assert i[k + 1] != i[k]  # the first update, at t = update_period, moves the coil


def test_the_velocity_estimator_starts_settled(ideal):
    """A near-exact encoder, no low-pass: the commands follow the ideal controller's from the
    first ms (an estimator started at rest would be off by the whole command at first)."""
    _, i_ideal = ideal
    _, i = _currents("encoder_step = 1e-6\nvelocity_filter = 0.0")
    scale = np.max(np.abs(i_ideal))
    assert i[0] == pytest.approx(i_ideal[0], rel=1e-6)
    assert np.max(np.abs(i[:30] - i_ideal[:30])) < 0.05 * scale
