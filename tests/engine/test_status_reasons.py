"""`sweep status` explains its verdict (issue 26): per gain setting, the shares that never
reached, lost the hold, hit the energy floor or faulted (by status code), read from a store
on disk whose points were made to fail for each reason."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import xarray as xr

import kernels as K
from sweep.config import config_from_dict, dim_attrs
from sweep.engine.status import status_text

COORDS = {
    "E0": np.array([10.0, 20.0]),
    "P0": np.array([0.0]),
    "Delta0": np.array([0.0, 1.0, 2.0]),
    "i0": np.array([0.1, 0.35]),
    "eta": np.array([0.2]),
}
T_END, DT = 3.0, 1e-3
#: (success, held, status, t_stop) of the six points of one i0 (E0 x Delta0, C order)
CASES = {
    "success": (1, 1, 0, 1.5),
    "never_reached": (0, 255, 0, T_END),
    "energy_floor": (0, 255, 0, 1.2),
    "lost_hold": (0, 0, 0, 2.0),
    "fault_non_finite_state": (0, 1, 1, 0.7),
    "fault_left_model_validity": (0, 255, 2, 0.4),
}


def _dataset(uncertain: bool = False) -> xr.Dataset:
    cfg = config_from_dict(
        {"integrator": {"t_end": T_END}, "grid": {k: v.tolist() for k, v in COORDS.items()}}
    )
    shape = tuple(v.size for v in COORDS.values())
    cols = {n: np.zeros(shape) for n in ("success", "held", "status", "t_stop")}
    low = list(CASES.values())  # i0 = 0.1: one point of each kind
    high = [CASES["success"]] * 5 + [CASES["never_reached"]]  # i0 = 0.35
    for j, cases in enumerate((low, high)):
        for k, case in enumerate(cases):
            e, d = divmod(k, 3)
            for name, v in zip(cols, case, strict=True):
                cols[name][e, 0, d, j, 0] = v
    values = {
        "t_reach": np.where(cols["held"] != 255, 1.0, np.nan),
        "E_reach": np.full(shape, 0.5),
        "P_min": np.full(shape, -0.9),
        "P_max": np.full(shape, 0.5),
        "P_end": np.full(shape, -0.9),
        "E_end": np.full(shape, 0.2),
        "i_peak": np.full(shape, 0.1),
        "coil_energy": np.full(shape, 1.0),
        **cols,
    }
    dims = tuple(COORDS)
    data = {
        k: xr.DataArray(values[k].astype(m.dtype), dims=dims, attrs=m.attrs)
        for k, m in K.METRICS.items()
    }
    if uncertain:  # an uncertain store of before the reason shares
        data = {"success_prob": xr.DataArray(cols["success"], dims=dims, attrs={"units": "1"})}
    data["done"] = xr.DataArray(np.ones(shape, np.uint8), dims=dims)
    coords = {k: (k, v, dict(zip(("units", "long_name"), dim_attrs()[k], strict=True)))
              for k, v in COORDS.items()}  # fmt: skip
    ds = xr.Dataset(data, coords=coords)
    ds.attrs.update(
        config=cfg.to_toml(), config_sha256=cfg.fingerprint(), model="full",
        control_law="feedback_decay", t_end=T_END, dt=DT, samples=4,
    )  # fmt: skip
    if uncertain:
        ds.attrs["product"] = "uncertain"
    return ds


@pytest.fixture(scope="module")
def stores(tmp_path_factory):
    d = tmp_path_factory.mktemp("reasons")
    out = {}
    for name, uncertain in (("nominal", False), ("old_uncertain", True)):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # zarr v3: consolidated metadata is an extension
            _dataset(uncertain).to_zarr(d / f"{name}.zarr", zarr_format=3)
        out[name] = d / f"{name}.zarr"
    return out


def test_classify_gives_each_failure_exactly_one_reason():
    from sweep.engine.reasons import REASONS, classify

    cases = list(CASES.values())
    names = ("success", "held", "status", "t_stop")
    values = {n: np.array([c[i] for c in cases]) for i, n in enumerate(names)}
    got = classify(values, T_END, DT)
    assert tuple(got) == REASONS
    stacked = np.stack([got[r] for r in REASONS])
    assert stacked.sum(axis=0).tolist() == [0, 1, 1, 1, 1, 1]  # success has none
    for k, name in enumerate(CASES):
        if name != "success":
            assert got[name][k], name


def test_status_breaks_the_failures_down_by_gain_setting(stores):
    text = status_text(stores["nominal"])
    lines = text.splitlines()
    why = next(ln for ln in lines if ln.startswith("failed, why"))
    # of 12 done points: 2 never reached, 1 each of the others
    assert "never reached 16.7 %" in why and "lost hold 8.3 %" in why
    assert "energy floor 8.3 %" in why
    assert "fault 1 (non_finite_state) 8.3 %" in why
    assert "fault 2 (left_model_validity) 8.3 %" in why
    head = lines.index(next(ln for ln in lines if ln.startswith("success and why the rest")))
    assert "by (i0, eta)" in lines[head]
    columns = lines[head + 1].split()
    assert columns[:3] == ["i0", "eta", "success"]
    low = lines[head + 2].split()
    high = lines[head + 3].split()
    assert low[:2] == ["0.1", "0.2"] and high[:2] == ["0.35", "0.2"]
    assert [float(v) for v in low[2:]] == [16.7] * 6
    assert [float(v) for v in high[2:]] == [83.3, 16.7, 0.0, 0.0, 0.0, 0.0]
    assert "fault 1 = status 1 (non_finite_state)" in lines[head + 4]


def test_a_store_without_the_reasons_says_so(stores):
    text = status_text(stores["old_uncertain"])
    assert "reasons          not recorded" in text and "fail_*" in text
