"""`sweep plot`: basin maps from a store that follows SPEC section 6 (built here by hand)."""

from __future__ import annotations

import warnings

import matplotlib.image
import numpy as np
import pytest
import xarray as xr

import kernels as K
from sweep.cli import build_parser
from sweep.config import ConfigError, config_from_dict, dim_attrs
from sweep.views.maps import basin_map
from sweep.views.plots import basin_map_figure
from tests._cli import sweep as run_sweep
from tests._cli import tree

COORDS = {
    "E0": np.array([5.0, 15.0, 25.0, 35.0]),
    "P0": np.array([-0.5, 0.0, 0.5]),
    "Delta0": np.linspace(0.0, 2 * np.pi, 5, endpoint=False),
    "i0": np.array([0.1, 0.35]),
    "eta": np.array([0.2]),
}


def make_store_dataset() -> xr.Dataset:
    """A small sweep store by SPEC section 6: success where E0 > 10 and Delta0 < i0 * 10,
    one (E0, P0) column not done at all, t_reach = E0 / 10 where successful."""
    cfg = config_from_dict({"grid": {k: v.tolist() for k, v in COORDS.items()}})
    grid = xr.Dataset(
        coords={
            k: (k, v, dict(zip(("units", "long_name"), dim_attrs()[k], strict=True)))
            for k, v in COORDS.items()
        }
    )
    E0, Delta0, i0 = (grid[k] for k in ("E0", "Delta0", "i0"))
    success = ((E0 > 10) & (Delta0 < i0 * 10)).broadcast_like(grid).transpose(*COORDS)
    t_reach = (E0 / 10).where(success)
    shape = success.shape
    values = {
        "t_reach": t_reach,
        "held": success,
        "success": success,
        "E_reach": t_reach * 0 + 0.5,
        "P_min": xr.full_like(t_reach, -0.95),
        "P_max": xr.full_like(t_reach, 0.5),
        "P_end": xr.full_like(t_reach, -0.9),
        "E_end": xr.full_like(t_reach, 0.2),
        "i_peak": i0.broadcast_like(t_reach),
        "coil_energy": xr.full_like(t_reach, 1.0),
        "t_stop": xr.full_like(t_reach, 20.0),
        "status": xr.DataArray(np.zeros(shape, np.uint8), dims=tuple(COORDS)),
    }
    data = {}
    for k, m in K.METRICS.items():  # with the records' CF attributes, as the engine writes
        v = values[k]
        v = v.fillna(np.nan) if v.dtype.kind == "f" else v.astype(m.dtype)
        data[k] = v.transpose(*COORDS).assign_attrs(m.attrs)
    done = np.ones(shape, np.uint8)
    done[0, 2, :, :, :] = 0  # E0 = 5, P0 = 0.5 never computed
    data["done"] = xr.DataArray(done, dims=tuple(COORDS), attrs={"long_name": "point computed"})
    ds = xr.Dataset(data, coords=grid.coords)
    ds.attrs.update(
        config=cfg.to_toml(),
        config_sha256=cfg.fingerprint(),
        software_version="test",
        model="full",
        control_law="feedback_decay",
    )
    return ds


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    path = tmp_path_factory.mktemp("store") / "basin.zarr"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # zarr v3 notes that consolidated metadata is an extension
        make_store_dataset().to_zarr(path, zarr_format=3)
    return path


@pytest.fixture(scope="module")
def ds(store):
    return xr.open_zarr(store)


def test_cli_plot_writes_a_png(store, tmp_path):
    out = tmp_path / "figs" / "map.png"
    proc = run_sweep("plot", store, "--sel", "i0=0.3", "-o", out, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert f"wrote {out}" in proc.stdout
    img = matplotlib.image.imread(out)
    assert img.shape[0] > 300 and img[..., :3].std() > 0.05


def test_cli_plot_bad_x_exits_2_naming_it(store, tmp_path):
    before = tree(tmp_path)
    proc = run_sweep("plot", store, "--x", "E00", "-o", tmp_path / "m.png", cwd=tmp_path)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "--x" in lines[0] and "E00" in lines[0], proc.stderr
    assert "Delta0" in lines[0]  # the allowed dimensions are listed
    assert tree(tmp_path) == before


def test_default_map_is_e0_by_p0_reduced_over_the_rest(ds):
    m = basin_map(ds)
    assert (m.x, m.y, m.reduced) == ("E0", "P0", ("Delta0", "i0"))
    assert m.data.dims == ("P0", "E0")
    expect = make_store_dataset()
    frac = expect.success.where(expect.done == 1).mean(["Delta0", "i0", "eta"])
    np.testing.assert_allclose(m.data.values, frac.transpose("P0", "E0").values)
    assert np.isnan(m.data.sel(E0=5.0, P0=0.5))  # not done: masked, not counted as failure
    assert m.data.sel(E0=5.0, P0=0.0) == 0.0
    # Delta0 < 1 (i0 = 0.1) hits 1 of 5 phases, Delta0 < 3.5 (i0 = 0.35) hits 3 of 5
    assert m.data.sel(E0=25.0, P0=0.0) == pytest.approx((1 / 5 + 3 / 5) / 2)
    assert m.n_missing == 5 * 2


def test_sel_takes_the_nearest_value(ds):
    m = basin_map(ds, x="Delta0", y="E0", sel=["i0=0.3", "P0=0.1"], var="t_reach")
    assert m.selected == {"i0": 0.35, "P0": 0.0}
    assert m.reduced == () and m.data.dims == ("E0", "Delta0")
    assert m.data.sel(E0=35.0, Delta0=0.0) == pytest.approx(3.5)
    assert np.isnan(m.data.sel(E0=35.0).values[-1])  # Delta0 = 5.03 > 3.5: never reached


def test_one_free_dimension_gives_a_profile(ds):
    m = basin_map(ds, sel=["P0=0", "Delta0=0", "i0=0.1"])
    assert (m.x, m.y) == ("E0", None) and m.data.dims == ("E0",)
    np.testing.assert_array_equal(m.data.values, [0.0, 1.0, 1.0, 1.0])


@pytest.mark.parametrize(
    ("kw", "arg"),
    [
        ({"x": "E00"}, "--x"),
        ({"y": "nope"}, "--y"),
        ({"x": "E0", "y": "E0"}, "--y"),
        ({"x": "i0", "sel": ["i0=0.1"]}, "--x"),
        ({"sel": ["foo=1"]}, "--sel"),
        ({"sel": ["E0"]}, "--sel"),
        ({"sel": ["E0=abc"]}, "--sel"),
        ({"sel": ["E0=100"]}, "--sel"),
        ({"sel": ["E0=5", "E0=15"]}, "--sel"),
        ({"var": "succes"}, "--var"),
        ({"var": "done"}, "--var"),
    ],
)
def test_bad_arguments_name_the_argument(ds, kw, arg):
    with pytest.raises(ConfigError) as err:
        basin_map(ds, **kw)
    msg = str(err.value)
    assert msg.startswith(arg) and "\n" not in msg
    value = kw.get("x") if arg == "--x" else kw.get("y") if arg == "--y" else None
    value = value or (kw["sel"][-1] if arg == "--sel" else kw.get("var"))
    assert value in msg


def _plot(args) -> int:
    return args.handler(args)


def test_default_output_next_to_the_store_and_other_variables(store, ds, tmp_path):
    args = build_parser().parse_args(["plot", str(store), "--var", "status"])
    assert args.handler(args) == 0
    out = store.with_name("basin.status.E0-P0.png")
    assert out.is_file()
    out.unlink()
    with pytest.raises(ConfigError, match="-o"):
        _plot(build_parser().parse_args(["plot", str(store), "-o", str(tmp_path / "m.xyz")]))
    with pytest.raises(ConfigError, match="does not exist"):
        _plot(build_parser().parse_args(["plot", str(tmp_path / "none.zarr")]))
    with pytest.raises(ConfigError, match=r"control\.bogus"):
        _plot(build_parser().parse_args(["plot", str(store), "--set", "control.bogus=1"]))
    assert not list(tmp_path.iterdir())
    fig = basin_map_figure(ds, basin_map(ds, x="E0", y="Delta0", var="t_reach"))
    ax = fig.axes[0]
    label = ax.get_xlabel()
    assert label.startswith("E0: initial excitation") and "[rad$^2$ s$^{-2}$]" in label
    head = fig._suptitle.get_text()
    assert "mean t_reach of successful points over P0 (3 values), i0 (2 values)" in head
