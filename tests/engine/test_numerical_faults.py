"""Numerical faults end with their status codes and poison nothing: trajectories that blow up
(huge repelling currents), reach the (E, P, Delta) form's singular boundary, or start at
(almost) zero energy sit in the same chunks as ordinary ones; the ordinary ones keep their
values bit for bit, no metric is infinite, and the aggregates (`sweep status`, xarray means)
count each fault once, by its status."""

from __future__ import annotations

import numpy as np
import pytest
import xarray as xr

from sweep import cli
from sweep.config import load_config
from sweep.engine.batch import evaluate_points
from sweep.store import DONE, variables

BLOW_UP = """\
[model]
kind = "full"
[control]
law = "open_loop"
[integrator]
dt = 1e-3
t_end = 1.0
[grid]
E0 = [10.0, 30.0]
P0 = [0.0, 0.5]
Delta0 = [0.0, 1.0]
A = [0.0, 0.3, 1e30, 1e300]
[run]
chunk_points = 8
workers = 1
"""
FLOATS = [v for v, (dt, _) in variables().items() if dt == "float64"]


def _points(coords: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    mesh = np.meshgrid(*coords.values(), indexing="ij")
    return {d: m.reshape(-1) for d, m in zip(coords, mesh, strict=True)}


@pytest.fixture(scope="module")
def blown(tmp_path_factory):
    d = tmp_path_factory.mktemp("blowup")
    (d / "b.toml").write_text(BLOW_UP)
    rc = cli.main(["run", str(d / "b.toml"), "-o", str(d / "b.zarr"), "-q"])
    assert rc == 0
    return d


def test_blow_ups_end_with_their_status_and_leave_neighbours_alone(blown):
    ds = xr.open_zarr(blown / "b.zarr")
    raw = xr.open_zarr(blown / "b.zarr", mask_and_scale=False)  # fill values as stored
    assert ds.done.values.all()
    assert tuple(ds.dims) == ("E0", "P0", "Delta0", "A", "B", "tk")  # the open loop's gains
    status = ds.status
    assert np.all(status.isel(A=2).values == 2), "1e30 A leaves the model's validity at once"
    assert np.all(status.isel(A=3).values == 1), "1e300 A makes the state non-finite"
    assert ds.success.isel(A=slice(2, None)).values.sum() == 0
    # each chunk holds all four A values: the ordinary points are what they are alone
    cfg = load_config(blown / "b.toml")
    coords = cfg.grid_coords()
    coords["A"] = coords["A"][:2]
    alone = evaluate_points(cfg, _points(coords))
    shape = tuple(len(v) for v in coords.values())
    for name, (dtype, _) in variables().items():
        if name == DONE:
            continue
        want = np.asarray(alone[name]).astype(dtype).reshape(shape)
        got = raw[name].isel(A=slice(0, 2)).values
        np.testing.assert_array_equal(got, want, err_msg=name, strict=True)
    for name in FLOATS:  # nothing infinite anywhere: means are finite where defined
        values = ds[name].values
        assert not np.isinf(values).any(), name
        if np.isfinite(values).any():  # t_reach: NaN where never reached
            assert np.isfinite(float(ds[name].mean())), name


def test_status_counts_each_fault_once(blown, capsys):
    assert cli.main(["status", str(blown / "b.zarr")]) == 0
    text = capsys.readouterr().out
    ds = xr.open_zarr(blown / "b.zarr")
    assert f"success          {100 * ds.success.values.mean():.1f} % of done points" in text
    shares = {m: 100 * np.mean(ds.status.values == s) for s, m in enumerate(
        ds.status.attrs["flag_meanings"].split())}  # fmt: skip
    line = next(x for x in text.splitlines() if x.startswith("status "))
    for meaning in ("non_finite_state", "left_model_validity"):
        assert f"{meaning} {shares[meaning]:.1f} %" in line, line
    assert shares["non_finite_state"] == shares["left_model_validity"] == 25.0


def test_singular_boundary_and_zero_energy_in_the_epd_form(tmp_path):
    """The (E, P, Delta) form: trajectories that localize reach |P| = 1 within a step of the
    default averaged_dt and must end as status 3 (frozen at the singular boundary), not as
    non-finite; a trajectory at 1e-300 rad^2/s^2 (zero energy to the model) ends with a
    status and finite metrics; neither changes its neighbours."""
    (tmp_path / "e.toml").write_text(
        '[model]\nkind = "averaged"\naveraged_form = "epd"\n[integrator]\nt_end = 20.0\n'
    )
    cfg = load_config(tmp_path / "e.toml")
    n = 24
    P0 = np.linspace(-0.9, 0.9, n)
    ordinary = {
        "E0": np.full(n, 30.0), "P0": P0, "Delta0": np.full(n, 3.1),
        "i0": np.full(n, 0.35), "eta": np.full(n, 0.2),
    }  # fmt: skip
    zero = {k: np.concatenate([v[:2], v[:2]]) for k, v in ordinary.items()}
    zero["E0"] = np.array([1e-300, 5e-324, 1e-300, 5e-324])
    mixed = {k: np.concatenate([ordinary[k], zero[k]]) for k in ordinary}
    a = evaluate_points(cfg, ordinary)
    m = evaluate_points(cfg, mixed)
    for name in a:
        np.testing.assert_array_equal(m[name][:n], a[name], err_msg=name)
    reached = a["t_stop"] < cfg.integrator.t_end
    assert reached.sum() >= n // 2
    assert set(np.unique(a["status"][reached])) <= {0, 3}, a["status"]
    assert (a["status"] == 3).sum() >= n // 2, a["status"]
    for name in ("P_min", "P_max", "P_end", "E_end", "t_stop", "i_peak", "coil_energy"):
        assert np.isfinite(a[name]).all(), name
        assert not np.isinf(m[name]).any(), name
    tail = {k: v[n:] for k, v in m.items()}
    # 1e-300: frozen at once at the E = 0 singularity (status 3, the verdict of its state);
    # 5e-324 (a denormal): P = 0/0 already at t = 0 (status 1, non-finite start)
    np.testing.assert_array_equal(tail["status"], [3, 1, 3, 1])
    assert np.all(tail["t_stop"] == 0.0) and not tail["success"][[1, 3]].any()
