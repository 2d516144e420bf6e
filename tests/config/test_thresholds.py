"""Grid rows that start on a verdict threshold are warned about; the tie rule (reached means s
>= s_reach, decided at t = 0 from the integrator's initial state) is the same on every path;
a float key never takes a boolean."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

from sweep.config import ConfigError, apply_overrides, config_from_dict, threshold_warnings
from tests._cli import CONFIGS
from tests._configs import small_sweep

OLD_DEFAULT_P0 = "grid.P0={start = -0.9, stop = 0.9, num = 11}"


def _default(overrides=()):
    data = tomllib.loads((CONFIGS / "default.toml").read_text())
    return config_from_dict(apply_overrides(data, list(overrides)))


def test_the_warning_fires_on_the_old_default_grid_and_not_on_the_new_one():
    (line,) = threshold_warnings(_default([OLD_DEFAULT_P0]))
    assert line.startswith("warning: grid.P0 = -0.9 (1 of 11 rows, 6912 points each)"), line
    assert "success.s_reach = 0.9" in line and "move P0 off the threshold" in line
    assert threshold_warnings(_default()) == []


def test_the_warning_names_hold_and_floor_thresholds_and_target_1():
    (line,) = threshold_warnings(_default(["grid.P0=[-0.5, 0.2]"]))
    assert "grid.P0 = -0.5" in line and "success.s_hold = 0.5" in line
    # target 1: s = +P, so P0 = +0.9 is on s_reach
    lines = threshold_warnings(_default(["control.target=1", "grid.P0=[-0.9, 0.9]"]))
    assert len(lines) == 1 and "grid.P0 = 0.9 " in lines[0] and "s = +P" in lines[0]
    # within a relative 1e-9, not beyond
    assert threshold_warnings(_default(["grid.P0=[-0.9000000001]"]))
    assert not threshold_warnings(_default(["grid.P0=[-0.900001]"]))


def test_the_tie_rule_is_the_same_on_every_path():
    """At t = 0 a trajectory has reached iff s = -P0 >= s_reach, from the grid's exact P0
    (not from the rounded initial state, which decides some of these lanes otherwise):
    t_reach = 0 exactly there, on the full model's ideal and realistic loops and on the
    averaged model."""
    grid = {
        "E0": "[8.0, 16.0, 24.0, 32.0]",
        "P0": "[-0.9000000001, -0.9, -0.8999999999]",
        "Delta0": "{start = 0.0, stop = 6.283185307179586, num = 8, endpoint = false}",
        "i0": "[0.35]",
        "eta": "[0.2]",
    }
    from sweep.engine.batch import evaluate_points
    from sweep.store import Grid

    for kind, extra in (
        ("full", ""),
        ("full", "\n[realism]\nupdate_period = 0.002\n"),
        ("averaged", ""),
    ):
        cfg = config_from_dict(
            tomllib.loads(small_sweep(kind, t_end=0.4, chunk_points=96, grid=grid, extra=extra))
        )
        pts = Grid.from_config(cfg, 1).points(0)
        out = evaluate_points(cfg, pts)
        want = -pts["P0"] >= cfg.success.s_reach
        assert want.sum() == 64
        np.testing.assert_array_equal(out["t_reach"] == 0.0, want, err_msg=kind + extra)
        assert np.all(np.isnan(out["t_reach"][~want]) | (out["t_reach"][~want] > 0))


@pytest.mark.parametrize(
    "override, key",
    [
        ("realism.encoder_step=true", "realism.encoder_step"),
        ("realism.encoder_step=false", "realism.encoder_step"),
        ("realism.update_period=true", "realism.update_period"),
        ("control.i0=true", "control.i0"),
        ("model.params.ke=true", "model.params.ke"),
        ("grid.encoder_step=[true, 0.36]", "grid.encoder_step"),
    ],
)
def test_a_float_key_never_takes_a_boolean(override, key):
    data = tomllib.loads(small_sweep())
    with pytest.raises(ConfigError) as err:
        config_from_dict(apply_overrides(data, [override]))
    line = str(err.value)
    assert "\n" not in line and key in line, line
