"""realism.daq_period: the sensor's sampling period, independent of the integrator's step.

At the default (1 ms = dt) every realism sweep computes what it computed before, bit for bit;
halving dt at a fixed DAQ period (what `sweep certify` does) changes the numerics only: the
sensor samples at the same instants with the same noise draws, so the controller's commands
agree to the integration error; a period that is not a whole number of steps is refused with
the nearest valid values."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

from sweep.config import ConfigError, config_from_dict
from sweep.engine.batch import evaluate_points, rig_params
from sweep.engine.lanes import realism_inputs
from sweep.store import Grid
from tests._configs import TINY_GRID, small_sweep

#: config_sha256 of _cfg(grid={**TINY_GRID, "update_period": "[0.001, 0.02]"}) before
#: daq_period existed (on the base commit)
BASE_SHA256 = "7cbd410024cc9dd01c8f8c4f6d1a33b97d6be9fe83a3710f3d705aae4654a5b8"

REALISM = "\n[realism]\nencoder_step = 0.36\nnoise_std = 0.05\n{more}"


def _cfg(more: str = "", dt: float = 1e-3, grid=None, t_end: float = 2.0, model: str = ""):
    text = small_sweep(t_end=t_end, chunk_points=480, grid=grid, extra=REALISM.format(more=more))
    text = text.replace("dt = 1e-3", f"dt = {dt!r}")
    text = text.replace('magnets = "small"', f'magnets = "small"\n{model}')
    return config_from_dict(tomllib.loads(text))


def test_the_default_daq_period_computes_every_realism_sweep_bit_for_bit_as_before():
    grid = {**TINY_GRID, "update_period": "[0.001, 0.02]"}
    implicit, explicit = _cfg(grid=grid), _cfg("daq_period = 0.001", grid=grid)
    # an unset daq_period leaves the fingerprint of every earlier realism store as it was
    # (this config's config_sha256 on the base commit, before daq_period existed)
    assert implicit.fingerprint() == BASE_SHA256
    assert "daq_period" not in implicit.to_toml()
    points = Grid.from_config(implicit, 1).points(0)
    a = evaluate_points(implicit, points)
    b = evaluate_points(explicit, points)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    assert np.any(np.isfinite(a["t_reach"]))


def test_a_half_step_keeps_the_sensor_samples_and_changes_only_the_numerics():
    """dt/2 at a fixed 1 ms DAQ period: the same sample instants and noise draws (the held
    commands at every ms agree to the integration error; a sensor tied to the step, as before
    daq_period, drew other noise at other instants)."""
    from sweep.views.simulate import simulate

    sim = "\n[simulate]\nE0 = 20.0\nP0 = 0.2\nDelta0 = 1.0\nsave_dt = 0.001\n"

    def currents(dt, more=""):  # a smooth friction: RK4 converges, the step is numerics only
        cfg = _cfg(more + sim, dt=dt, t_end=0.4, model="friction_eps = 0.05")
        ds = simulate(cfg)
        return np.stack([ds.i1.values, ds.i2.values]), ds.phi1.values

    ref, phi_ref = currents(1e-3)
    half, phi_half = currents(5e-4, "daq_period = 0.001\n")
    numerics = np.max(np.abs(phi_half - phi_ref))
    assert numerics < 1e-6  # RK4 at 1 ms against 0.5 ms
    assert np.max(np.abs(ref)) > 0.05  # the law commands currents
    # the same samples: the commands differ by the numerics' share of a quantization
    # step's worth of noise, not by other noise draws (those change them by ~1e-2 A)
    assert np.max(np.abs(half - ref)) < 1e-4

    cfg = _cfg(dt=5e-4)
    key = np.zeros(1, np.uint32)
    rz, _ = realism_inputs(cfg, {}, key, key, rig_params(cfg))
    assert int(rz.daq_every) == 2  # certify's dt/2 samples every second step


@pytest.mark.parametrize(
    "more, dt, names",
    [
        ("daq_period = 0.0015", 1e-3, ["realism.daq_period = 0.0015", "0.001, 0.002"]),
        ("", 4e-4, ["realism.daq_period = 0.001 (the default)", "0.0008, 0.0012"]),
        ("update_period = 0.0025\ndaq_period = 0.001", 5e-4, ["update_period", "0.002, 0.003"]),
    ],
)
def test_a_daq_period_off_the_step_is_refused_with_the_nearest_valid_values(more, dt, names):
    with pytest.raises(ConfigError) as err:
        _cfg(more, dt=dt)
    line = str(err.value)
    assert "\n" not in line and all(n in line for n in names), line


def test_a_daq_period_without_a_sensor_is_refused():
    text = small_sweep(extra="\n[realism]\nupdate_period = 0.01\ndaq_period = 0.002\n")
    with pytest.raises(ConfigError, match=r"realism\.daq_period = 0\.002 .* needs realism"):
        config_from_dict(tomllib.loads(text))
