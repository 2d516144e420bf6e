"""`sweep simulate`: the trajectory dataset, its metrics, the figure and --set overrides."""

from __future__ import annotations

import math
import shutil

import jax.numpy as jnp
import matplotlib.image
import numpy as np
import pytest
import xarray as xr

import kernels as K
from sweep.cli import build_parser
from sweep.config import ConfigError, load_config
from sweep.engine.batch import Problem, gains, rig_params, thresholds
from sweep.views.simulate import simulate, write_dataset
from tests._cli import CONFIGS
from tests._cli import sweep as run_sweep

SHORT = ["--set", "integrator.t_end=5.0"]
SERIES = ("phi1", "v1", "phi2", "v2", "E", "P", "Q", "Delta", "i1", "i2")
UNITS = {"t": "s", "phi1": "rad", "v1": "rad s-1", "E": "rad2 s-2", "i1": "A", "i2": "A"}


@pytest.fixture(scope="module")
def antiphase(tmp_path_factory):
    """`sweep simulate` of Fig. 13a, shortened to 5 s, to explicit paths."""
    tmp = tmp_path_factory.mktemp("sim")
    proc = run_sweep(
        "simulate",
        CONFIGS / "fig13_antiphase.toml",
        "-o",
        tmp / "a" / "traj.nc",
        "--png",
        tmp / "b" / "traj.png",
        *SHORT,
        cwd=tmp,
    )
    assert proc.returncode == 0, proc.stderr
    return proc, tmp / "a" / "traj.nc", tmp / "b" / "traj.png"


def test_dataset_schema(antiphase):
    proc, nc, _ = antiphase
    with xr.open_dataset(nc, engine="scipy") as ds:
        assert dict(ds.sizes) == {"t": 501}
        np.testing.assert_allclose(ds.t.values, np.arange(501) * 0.01, atol=1e-12)
        for v in SERIES:
            assert ds[v].dims == ("t",) and ds[v].attrs["units"] and ds[v].attrs["long_name"]
        for k, u in UNITS.items():
            assert ds[k].attrs["units"] == u
        for k, m in K.METRICS.items():
            assert ds[k].dims == ()
            assert ds[k].attrs["units"] == m.units and ds[k].attrs["long_name"] == m.long_name
        flags = ds.status.attrs
        assert list(flags["flag_values"]) == [int(s) for s in K.STATUS_MEANINGS]
        assert flags["flag_meanings"].split() == list(K.STATUS_MEANINGS.values())
        cfg = load_config(CONFIGS / "fig13_antiphase.toml", ["integrator.t_end=5.0"])
        assert ds.attrs["config"] == cfg.to_toml()
        assert ds.attrs["config_sha256"] == cfg.fingerprint()
        assert ds.attrs["model"] == "full" and ds.attrs["control_law"] == "feedback"
        assert ds.attrs["software_version"]
        # the series are consistent with each other: E, P from the angles, currents from Q
        Omega = float(K.model_params(K.PRESETS["small"]).Omega)
        y = jnp.asarray(np.stack([ds[k].values for k in ("phi1", "v1", "phi2", "v2")]))
        E, P, Q = K.epq_from_state(y, Omega)
        np.testing.assert_allclose(ds.E.values, E, rtol=1e-12)
        np.testing.assert_allclose(ds.P.values, P, atol=1e-12)
        np.testing.assert_allclose(ds.i1.values, -0.35 * np.asarray(Q), atol=1e-12)
        np.testing.assert_allclose(ds.i2.values, -ds.i1.values, atol=1e-15)
        assert ds.E.values[0] == pytest.approx(30.0, rel=1e-12)
    # the metrics are printed as a table and the written paths are named
    assert "t_reach" in proc.stdout and "success" in proc.stdout
    assert f"wrote {nc}" in proc.stdout


def test_metrics_equal_integrate_metrics(antiphase):
    _, nc, _ = antiphase
    cfg = load_config(CONFIGS / "fig13_antiphase.toml", ["integrator.t_end=5.0"])
    prob = Problem.from_config(cfg)
    p = K.model_params(rig_params(cfg), cfg.model.friction_eps)
    y0 = K.state_from_epd(30.0, 0.02, math.pi - 0.001, 0.0, p.Omega)[:, None]
    ref = K.integrate_metrics(
        K.Spec(prob.model, prob.controller, dt=1e-3, t_end=5.0),
        y0,
        K.Inputs(p, gains(cfg), thresholds(cfg)),
    )
    with xr.open_dataset(nc, engine="scipy") as ds:
        for k, m in K.METRICS.items():  # as read from a store: a declared fill value is NaN
            np.testing.assert_array_equal(ds[k].values, m.decoded(ref[k][0]), err_msg=k)
        assert bool(ds.success) and 2.5 < float(ds.t_reach) < 3.5  # Fig. 13a: localized


def test_png_is_a_real_figure(antiphase):
    _, _, png = antiphase
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    img = matplotlib.image.imread(png)
    assert img.shape[0] > 400 and img.shape[1] > 400
    assert img[..., :3].std() > 0.05  # not a blank canvas


def test_defaults_and_set_override(tmp_path, antiphase):
    """No -o/--png: outputs/<stem>.traj.nc and .png; --set control.i0=0.5 scales the currents."""
    shutil.copy(CONFIGS / "fig13_antiphase.toml", tmp_path / "case.toml")
    proc = run_sweep("simulate", "case.toml", *SHORT, "--set", "control.i0=0.5", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert sorted(p.name for p in (tmp_path / "outputs").iterdir()) == [
        "case.traj.nc",
        "case.traj.png",
    ]
    with (
        xr.open_dataset(tmp_path / "outputs" / "case.traj.nc", engine="scipy") as ds5,
        xr.open_dataset(antiphase[1], engine="scipy") as ds35,
    ):
        # antiphase start: Q(0) = cos(pi - 0.001) ~ -1, so i1(0) = i0
        assert ds35.i1.values[0] == pytest.approx(0.35, rel=1e-5)
        assert ds5.i1.values[0] == pytest.approx(0.5, rel=1e-5)
        assert float(ds5.i_peak) == pytest.approx(0.5, rel=1e-5)
        assert "i0 = 0.5" in ds5.attrs["config"]
        assert ds5.attrs["config_sha256"] != ds35.attrs["config_sha256"]


@pytest.mark.parametrize("suffix", [".nc", ".zarr"])
def test_write_round_trip(tmp_path, suffix):
    cfg = load_config(CONFIGS / "fig13_inphase.toml", ["integrator.t_end=1.0"])
    ds = simulate(cfg, name="fig13_inphase")
    out = tmp_path / f"traj{suffix}"
    write_dataset(ds, out)
    write_dataset(ds, out)  # replacing an existing output works and leaves no temporaries
    assert sorted(p.name for p in tmp_path.iterdir()) == [out.name]
    back = xr.open_zarr(out) if suffix == ".zarr" else xr.open_dataset(out, engine="scipy")
    with back:
        xr.testing.assert_identical(back.load(), ds)


def test_averaged_model_follows_the_full_model():
    """Fig. 5 in the envelope and (E, P, Delta) forms: same variables, angles reconstructed
    with the right amplitude, localization within 0.5 s of the full model (11.9 s)."""
    base = load_config(CONFIGS / "fig05_open_loop.toml", ["integrator.t_end=16.0"])
    full = simulate(base)
    for form in ("envelope", "epd"):
        over = [
            "model.kind='averaged'",
            f"model.averaged_form='{form}'",
            "integrator.averaged_dt=0.01",
        ]
        cfg = load_config(CONFIGS / "fig05_open_loop.toml", ["integrator.t_end=16.0", *over])
        avg = simulate(cfg)
        assert avg.attrs["model"] == form
        assert set(full.data_vars) == set(avg.data_vars)
        assert abs(float(avg.t_reach) - float(full.t_reach)) < 0.5
        # the amplitude of phi2 over the first second matches the full model's within 3 %
        amp_full = np.abs(full.phi2.sel(t=slice(0, 1))).max()
        amp_avg = np.abs(avg.phi2.sel(t=slice(0, 1))).max()
        assert float(amp_avg) == pytest.approx(float(amp_full), rel=0.03)
        assert avg.P.values[0] == pytest.approx(full.P.values[0], abs=1e-9)


def test_refuses_to_replace_a_folder_that_is_not_a_trajectory(tmp_path):
    store = tmp_path / "basin.zarr"
    store.mkdir()
    (store / "zarr.json").write_text("{}")
    cfg = str(CONFIGS / "fig13_free.toml")
    args = build_parser().parse_args(["simulate", cfg, "-o", str(store), "--png", "x.png"])
    with pytest.raises(ConfigError, match="not a `sweep simulate` output"):
        args.handler(args)
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["basin.zarr", "zarr.json"]


def test_default_save_dt_follows_a_coarser_model_step(tmp_path):
    """save_dt left at its default (0.01 s) becomes the averaged model's step; given
    explicitly, a value that is not a whole number of steps is refused naming the key."""
    from sweep.views.simulate import check_simulate, save_dt_of

    path = tmp_path / "case.toml"
    path.write_text("[simulate]\nE0 = 30.0\nP0 = 0.02\nDelta0 = 3.14\n")
    full = load_config(path)
    averaged = load_config(path, ["model.kind='averaged'"])
    assert save_dt_of(full) == 0.01
    assert save_dt_of(averaged) == averaged.integrator.averaged_dt == 0.1
    check_simulate(averaged)
    ds = simulate(averaged)
    np.testing.assert_allclose(np.diff(ds.t.values), 0.1)
    assert ds.attrs["save_dt"] == 0.1
    with pytest.raises(ConfigError, match=r"simulate\.save_dt"):
        check_simulate(load_config(path, ["model.kind='averaged'", "simulate.save_dt=0.01"]))
