"""E0 beyond the model's validity is refused at config time (issue 22, B14): an initial state
whose angle amplitude sqrt(E0 (1 + |P0|)) / Omega exceeds model.phi_max starts outside the
cubic gravity approximation of every model; the one-line error names the key and states the
largest allowed E0, which is accepted as printed."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

import kernels as K
from sweep import cli
from sweep.config import ConfigError, config_from_dict

KINDS = [
    {"kind": "full"},
    {"kind": "averaged", "averaged_form": "envelope"},
    {"kind": "averaged", "averaged_form": "epd"},
    {"kind": "multifidelity"},
]
SMALL = K.PRESETS["small"]


def config(model: dict, grid: dict, **sections):
    return config_from_dict(
        {"model": model, "integrator": {"t_end": 3.0}, "grid": grid, **sections}
    )


def largest(message: str) -> float:
    m = re.search(r"allowed: E0 <= (\S+) rad2 s-2", message)
    assert m, message
    return float(m[1])


@pytest.mark.parametrize("model", KINDS, ids=lambda m: "-".join(m.values()))
@pytest.mark.parametrize(
    "E0",
    [1e308, [10.0, 1e308], {"start": 10.0, "stop": 1e308, "num": 3, "spacing": "log"}, 70.0],
    ids=["number", "list", "range", "just-beyond"],
)
def test_e0_beyond_phi_max_is_refused_with_the_largest_allowed_e0(model, E0):
    grid = {"E0": E0, "P0": [-0.9, 0.0, 0.9], "Delta0": [0.0, 3.0]}
    with pytest.raises(ConfigError) as err:
        config(model, grid)
    message = str(err.value)
    assert message.startswith("grid.E0 = ") and len(message.splitlines()) == 1, message
    assert "model.phi_max = 1.2 rad" in message, message
    e_max = largest(message)
    omega2 = SMALL.mgs / SMALL.J
    assert e_max == pytest.approx(1.2**2 * omega2 / 1.9, rel=1e-5)
    assert e_max <= 1.2**2 * omega2 / 1.9
    ok = config(model, {**grid, "E0": [10.0, e_max]})  # the bound itself is allowed
    coords = ok.grid_coords()
    amplitude = np.sqrt(coords["E0"].max() * (1 + np.abs(coords["P0"]).max()) / omega2)
    assert amplitude <= 1.2
    with pytest.raises(ConfigError):
        config(model, {**grid, "E0": [10.0, e_max * (1 + 1e-5)]})


def test_the_bound_follows_p0_phi_max_and_the_rig_the_grid_sweeps():
    base = {"E0": 40.0, "P0": [-1.0, 0.5], "Delta0": 0.0}
    with pytest.raises(ConfigError) as err:  # |P0| = 1: (1.2 Omega)^2 / 2 = 63.7
        config({"kind": "full", "magnets": "small"}, {**base, "E0": 64.0})
    assert largest(str(err.value)) == pytest.approx(1.44 * SMALL.mgs / SMALL.J / 2, rel=1e-5)
    assert config({"kind": "full"}, {**base, "E0": 63.0}).grid_coords()["E0"][0] == 63.0
    with pytest.raises(ConfigError) as err:  # a smaller phi_max
        config({"kind": "full", "phi_max": 0.5}, base)
    assert "model.phi_max = 0.5 rad" in str(err.value)
    assert largest(str(err.value)) == pytest.approx(0.25 * SMALL.mgs / SMALL.J / 2, rel=1e-5)
    large = K.PRESETS["large"]
    with pytest.raises(ConfigError) as err:  # the large magnets' rig
        config({"kind": "full", "magnets": "large"}, {**base, "E0": 63.0})
    assert largest(str(err.value)) == pytest.approx(1.44 * large.mgs / large.J / 2, rel=1e-5)
    # a swept rig: the smallest mgs and the largest J give the smallest Omega
    with pytest.raises(ConfigError) as err:
        config({"kind": "full"}, {**base, "mgs": [0.03, 0.05], "J": [5e-4, 6e-4]})
    assert largest(str(err.value)) == pytest.approx(1.44 * 0.03 / 6e-4 / 2, rel=1e-5)
    assert "mgs = 0.03 N m, J = 0.0006 kg m2" in str(err.value)
    with pytest.raises(ConfigError) as err:  # [model.params]
        config({"kind": "full", "params": {"mgs": 0.02}}, base)
    assert largest(str(err.value)) == pytest.approx(1.44 * 0.02 / SMALL.J / 2, rel=1e-5)


def test_simulate_e0_is_checked_where_the_grid_takes_it():
    with pytest.raises(ConfigError) as err:
        config({"kind": "full"}, {"P0": [0.0], "Delta0": 0.0}, simulate={"E0": 1e308, "P0": 0.0})
    assert str(err.value).startswith("simulate.E0 = 1e+308"), err.value
    e_max = largest(str(err.value))
    assert e_max == pytest.approx(1.44 * SMALL.mgs / SMALL.J, rel=1e-5)
    # a grid with its own E0 does not use [simulate]'s
    config({"kind": "full"}, {"E0": 10.0, "P0": 0.0}, simulate={"E0": 1e308, "P0": 0.0})


def test_sweep_run_refuses_the_issues_e0_and_writes_nothing(tmp_path, capsys):
    (tmp_path / "c.toml").write_text(
        "[integrator]\nt_end = 3.0\n[grid]\nE0 = [10.0, 1e308]\nP0 = [0.0, 0.5]\nDelta0 = 0.0\n"
    )
    rc = cli.main(["run", str(tmp_path / "c.toml"), "-o", str(tmp_path / "s.zarr"), "-q"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and "grid.E0 = 1e+308" in err, err
    assert f"E0 <= {math.floor(1.44 * SMALL.mgs / SMALL.J / 1.5 * 1e4) / 1e4:g}" in err, err
    assert not (tmp_path / "s.zarr").exists()


@pytest.mark.parametrize("P0", [-0.9, 0.9])
def test_the_largest_allowed_e0_swings_the_kernels_state_to_phi_max(P0):
    """The bound against the kernels' own map (15), not a restatement of its formula: the
    state of (largest E0, P0, any Delta0) reaches |phi_j| = phi_max, to the 6 digits the
    message gives, at its fast phase delta of largest swing; a larger E0 swings beyond."""
    with pytest.raises(ConfigError) as err:
        config({"kind": "full"}, {"E0": [1e308], "P0": [P0], "Delta0": [0.0, 3.0]})
    e_max = largest(str(err.value))
    omega = math.sqrt(SMALL.mgs / SMALL.J)
    delta = np.linspace(0.0, 2.0 * np.pi, 4097)
    for Delta0 in (0.0, 3.0):
        y = np.asarray(K.state_from_epd(e_max, P0, Delta0, delta, omega))
        swing = max(np.abs(y[0]).max(), np.abs(y[2]).max())
        assert swing == pytest.approx(1.2, rel=1e-5) and swing <= 1.2 * (1 + 1e-12), swing
        y = np.asarray(K.state_from_epd(e_max * 1.001, P0, Delta0, delta, omega))
        assert max(np.abs(y[0]).max(), np.abs(y[2]).max()) > 1.2
