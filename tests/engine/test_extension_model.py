"""A model added in this file alone (one record, ``kernels.register_model``), selected by
``model.kind`` and swept end to end through ``run_sweep`` on fresh Dask worker processes
(which never import this module): the record travels with the tasks as laws and metrics do.

The toy model is the linearized rig without friction and without magnets: two harmonic
oscillators of frequency Omega coupled by beta (the linear part of (6)-(7)), whose energy
sloshes between the pendulums with the beat period 2 pi / (beta / Omega) and never localizes
for good. Its observation is the full model's (the descriptors (9), (13) of the angles).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest
import xarray as xr

import kernels as K
from sweep.config import ConfigError, config_from_dict
from sweep.engine.batch import evaluate_points
from sweep.engine.status import status_text
from tests._cli import sweep_on_fresh_workers


def linear_rhs(t, y, p, i1, i2):
    """phi_j'' = -Omega^2 phi_j - beta (phi_j - phi_k): (6) without friction and magnets."""
    phi1, v1, phi2, v2 = y[0], y[1], y[2], y[3]
    w2 = p.Omega * p.Omega
    return jnp.stack(
        [v1, -w2 * phi1 - p.beta * (phi1 - phi2), v2, -w2 * phi2 - p.beta * (phi2 - phi1)]
    )


def linear_observe(y, p):
    return K.epq_from_state(y, p.Omega)


def linear_amplitude(y, p):
    return jnp.maximum(jnp.abs(y[0]), jnp.abs(y[2]))


def linear_from_epd(E, P, Delta, p):
    return K.state_from_epd(E, P, Delta, 0.0, p.Omega)


def linear_series(t, y, p, i1, i2):
    return {"phi1": y[0], "v1": y[1], "phi2": y[2], "v2": y[3], "Delta": K.phase_shift(y, p.Omega)}


TOY_MODEL = K.Model(
    "toy_linear",
    K.ANGLES,
    linear_rhs,
    linear_observe,
    linear_amplitude,
    from_epd=linear_from_epd,
    from_angles=lambda x, p: x,
    series=linear_series,
    label="toy linear (no friction, no magnets)",
)

CONFIG = {
    "model": {"kind": "toy_linear"},
    "control": {"law": "feedback", "i0": 0.35},
    "integrator": {"dt": 2e-3, "t_end": 2.0},
    "grid": {"E0": [10.0, 30.0], "P0": [-0.95, 0.0, 0.95], "Delta0": [0.5, 2.0], "i0": [0.0, 0.3]},
    "run": {"chunk_points": 6},
}


@pytest.fixture(scope="module")
def toy_model():
    K.register_model(TOY_MODEL)
    try:
        yield TOY_MODEL
    finally:
        K.MODELS.unregister("toy_linear")


@pytest.fixture(scope="module")
def swept(toy_model, tmp_path_factory):
    """The toy config swept on two fresh worker processes (a LocalCluster of its own)."""
    cfg = config_from_dict(CONFIG)
    store = tmp_path_factory.mktemp("toy_model") / "toy.zarr"
    report, imported = sweep_on_fresh_workers(cfg, store, "toy")
    assert report.chunks_computed == report.n_chunks > 1 and report.points_computed == 24
    assert len(imported) == 2 and all(v == [] for v in imported.values()), imported
    return cfg, store


def test_an_unregistered_model_is_an_error_listing_the_registered_ones():
    """(first in the file: the module's fixture registers the toy model for the tests after)"""
    with pytest.raises(
        ConfigError, match="model\\.kind = \"toy_linear\": allowed: 'full', 'averaged'"
    ):
        config_from_dict({"model": {"kind": "toy_linear"}})


def test_the_config_offers_the_registered_model(toy_model):
    cfg = config_from_dict(CONFIG)
    assert cfg.model.form == "toy_linear" and cfg.model_dt_key == "dt"
    assert cfg.model.model_record() is TOY_MODEL
    with pytest.raises(ConfigError, match=r'model\.kind = "toy_linaer".*did you mean .toy_linear.'):
        config_from_dict({**CONFIG, "model": {"kind": "toy_linaer"}})
    # a full-model option is refused for a kind whose forms lack it
    with pytest.raises(ConfigError, match="friction_smoothing"):
        config_from_dict(
            {**CONFIG, "model": {"kind": "toy_linear", "friction_smoothing": "algebraic"}}
        )


def test_toy_model_swept_end_to_end_on_real_workers(swept):
    cfg, store = swept
    ds = xr.open_zarr(store)
    assert tuple(ds.dims) == ("E0", "P0", "Delta0", "i0")  # the law's gain, after the state
    assert ds.attrs["model"] == "toy_linear"
    assert ds.attrs["model_form"] == "toy linear (no friction, no magnets)"
    assert np.all(ds.done.values == 1)
    # the workers computed what this process computes, value for value
    coords = cfg.grid_coords()
    mesh = np.meshgrid(*coords.values(), indexing="ij")
    points = {d: m.reshape(-1) for d, m in zip(coords, mesh, strict=True)}
    shape = tuple(len(v) for v in coords.values())
    here = evaluate_points(cfg, points)
    raw = xr.open_zarr(store, mask_and_scale=False)
    for m in K.METRICS.values():
        want = np.asarray(here[m.name]).astype(m.dtype).reshape(shape)
        np.testing.assert_array_equal(raw[m.name].values, want, err_msg=m.name, strict=True)
    # ... with the toy's physics: no friction, no magnet, so the energy is kept (RK4 at this
    # step loses a few parts in 1e6 over 2 s) and the feedback's currents change nothing
    np.testing.assert_allclose(
        ds.E_end.values, np.broadcast_to(ds.E0.values[:, None, None, None], shape), rtol=1e-4
    )
    free, ctrl = ds.P_end.sel(i0=0.0).values, ds.P_end.sel(i0=0.3).values
    np.testing.assert_array_equal(free, ctrl)
    assert "toy linear (no friction, no magnets)" in status_text(store)


def test_the_toy_energy_beats_between_the_pendulums_at_the_linear_beat_period(toy_model):
    """From P0 = 0.95 (in phase), half a beat period pi Omega / beta later the energy is on
    the other pendulum: the slow exchange of two oscillators coupled by beta."""
    cfg = config_from_dict({**CONFIG, "grid": {}, "control": {"law": "none"}})
    p = K.model_params(K.PRESETS[cfg.model.magnets], cfg.model.friction_eps)
    beat = 2 * np.pi * float(p.Omega) / float(p.beta)
    y0 = TOY_MODEL.from_epd(20.0, 0.95, 0.0, p)
    half = round(beat / 2, 3)
    spec = K.Spec(TOY_MODEL, K.Controller("none"), dt=1e-3, t_end=half)
    ys = K.integrate_trajectory(spec, y0, K.Inputs(p), save=K.SaveAt(half)).y
    P_half = float(K.epq_from_state(ys[-1], p.Omega)[1])
    assert P_half < -0.8  # half a beat: the energy is on the other pendulum
