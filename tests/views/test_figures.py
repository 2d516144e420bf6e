"""Every figure kind rendered to PNG from small real runs, its content checked through the
matplotlib objects: faceted maps on one colour scale, t_reach shaded inside the success
region, nearest matches stated, the free-vs-controlled panels, the control-cost view, the
phase portrait, the stability diagram and the time history with --compare."""

from __future__ import annotations

import math
import warnings

import matplotlib.image
import numpy as np
import pytest
import xarray as xr
from matplotlib.collections import QuadMesh

import kernels as K
from sweep.cli import build_parser
from sweep.config import ConfigError, config_from_dict, units_tex
from sweep.engine.execute import run_sweep as engine_run
from sweep.store import open_store
from sweep.views.cost import cost_figure, cost_table, pareto_front
from sweep.views.history import time_history_figure
from sweep.views.maps import basin_map, compare_maps, facet_maps
from sweep.views.plots import compare_figure, maps_figure
from tests._cli import CONFIGS, tree
from tests._cli import sweep as run_sweep

#: a real sweep of the averaged model: 4 x 4 x 6 x 3 x 2 = 576 points, i0 = 0 the free row
GRID = {
    "E0": [10.0, 20.0, 30.0, 40.0],
    "P0": [-0.6, -0.2, 0.2, 0.6],
    "Delta0": {"start": 0.0, "stop": 2 * math.pi, "num": 6, "endpoint": False},
    "i0": [0.0, 0.1, 0.35],
    "eta": [0.05, 1.0],
}


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    cfg = config_from_dict(
        {
            "model": {"kind": "averaged", "magnets": "small"},
            "control": {"law": "feedback_decay"},
            "integrator": {"t_end": 12.0},
            "grid": GRID,
            "run": {"chunk_points": 96, "workers": 1},
        }
    )
    path = tmp_path_factory.mktemp("figs") / "tiny.zarr"
    engine_run(cfg, path, workers=1, quiet=True, name="tiny.toml")
    return path


@pytest.fixture(scope="module")
def ds(store):
    return open_store(store)


def _map_axes(fig):
    """The panels of a map figure (not its colour bars)."""
    return [ax for ax in fig.axes if ax.collections and isinstance(ax.collections[0], QuadMesh)]


def _mesh(ax) -> np.ma.MaskedArray:
    return ax.collections[0].get_array()


def _colour_bars(fig):
    return [ax for ax in fig.axes if ax.get_label() == "<colorbar>"]


def _png(fig, path) -> np.ndarray:
    fig.savefig(path, dpi=60)
    img = matplotlib.image.imread(path)
    assert img[..., :3].std() > 0.05  # not a blank canvas
    return img


def test_default_plot_is_free_vs_controlled_with_what_control_adds(store, ds, tmp_path):
    """`sweep plot STORE` with no options: success over (E0, P0), the free system (i0 = 0)
    beside the controlled one and their difference; each panel's values are the store's."""
    proc = run_sweep("plot", store, "-o", tmp_path / "default.png", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "free vs controlled" in proc.stdout
    matplotlib.image.imread(tmp_path / "default.png")

    free, ctrl = compare_maps(ds)
    fig = compare_figure(ds, free, ctrl)
    _png(fig, tmp_path / "api.png")
    panels = _map_axes(fig)
    assert [ax.get_title() for ax in panels] == [
        "free system (i0 = 0 A)",
        "controlled (mean over i0 = 0.1, 0.35 A)",
        "control adds: controlled - free",
    ]
    assert len(_colour_bars(fig)) == 2  # the shared [0, 1] scale and the difference's
    done = ds.done.values.astype(bool)
    assert done.all()
    s = ds.success.astype(float)
    expect_free = s.sel(i0=0.0).mean(["Delta0", "eta"]).transpose("P0", "E0").values
    expect_ctrl = s.sel(i0=[0.1, 0.35]).mean(["Delta0", "i0", "eta"]).transpose("P0", "E0").values
    np.testing.assert_allclose(_mesh(panels[0]).reshape(4, 4), expect_free)
    np.testing.assert_allclose(_mesh(panels[1]).reshape(4, 4), expect_ctrl)
    np.testing.assert_allclose(_mesh(panels[2]).reshape(4, 4), expect_ctrl - expect_free)
    assert expect_ctrl.mean() > expect_free.mean()  # control adds success on this grid
    for ax in panels[:2]:
        assert ax.collections[0].norm.vmin == 0.0 and ax.collections[0].norm.vmax == 1.0
        assert ax.get_xlabel().endswith("[rad$^2$ s$^{-2}$]")
    assert panels[2].collections[0].norm.vmin == -1.0
    head = fig._suptitle.get_text()
    assert head.startswith("success fraction over Delta0 (6 values), eta (2 values)")
    assert "i0 =" not in head


def test_compare_at_a_selected_gain(ds, tmp_path):
    """--sel i0=0.3 (nearest 0.35) --sel eta=1: the free system beside i0 = 0.35 A at eta = 1,
    the nearest match stated on the controlled panel; i0 = 0 selected draws one map."""
    free, ctrl = compare_maps(ds, sel=["i0=0.3", "eta=1"])
    fig = compare_figure(ds, free, ctrl)
    _png(fig, tmp_path / "sel.png")
    panels = _map_axes(fig)
    assert panels[0].get_title() == "free system (i0 = 0 A)"
    assert panels[1].get_title() == "controlled (i0 = 0.35 A (nearest to 0.3))"
    s = ds.success.astype(float)
    np.testing.assert_allclose(
        _mesh(panels[1]).reshape(4, 4),
        s.sel(i0=0.35, eta=1.0).mean("Delta0").transpose("P0", "E0").values,
    )
    np.testing.assert_allclose(
        _mesh(panels[0]).reshape(4, 4),
        s.sel(i0=0.0, eta=1.0).mean("Delta0").transpose("P0", "E0").values,
    )
    head = fig._suptitle.get_text()
    assert "eta = 1 s$^2$ rad$^{-2}$" in head and "i0" not in head.splitlines()[0]
    from sweep.views.maps import can_compare

    assert not can_compare(ds, basin_map(ds, sel=["i0=0"]))
    assert not can_compare(ds, basin_map(ds, x="i0", y="E0"))


def test_facet_panels_share_one_colour_scale(ds, tmp_path):
    """--facet eta with --var t_reach: one panel per eta value, one colour bar, one norm
    spanning both panels' values; t_reach is the mean over successful points only and the
    cells without one are masked (legend 'no successful point')."""
    maps = facet_maps(ds, "eta", sel=["i0=0.3"], var="t_reach")
    fig = maps_figure(ds, maps)
    _png(fig, tmp_path / "facet.png")
    panels = _map_axes(fig)
    assert len(panels) == 2 and len(_colour_bars(fig)) == 1
    assert [ax.get_title() for ax in panels] == [
        f"eta = 0.05 {units_tex('s2 rad-2')}",
        f"eta = 1 {units_tex('s2 rad-2')}",
    ]
    norms = {(ax.collections[0].norm.vmin, ax.collections[0].norm.vmax) for ax in panels}
    assert len(norms) == 1
    arrays = [_mesh(ax) for ax in panels]
    joint = np.ma.concatenate([a.compressed() for a in arrays])
    assert norms.pop() == (pytest.approx(joint.min()), pytest.approx(joint.max()))
    sub = ds.sel(i0=0.35)
    for arr, eta in zip(arrays, (0.05, 1.0), strict=True):
        one = sub.sel(eta=eta)
        ok = one.success.values.astype(bool)
        t = np.where(ok, one.t_reach.values, np.nan)  # (E0, P0, Delta0)
        with warnings.catch_warnings():  # an all-NaN cell is a cell without success
            warnings.simplefilter("ignore", RuntimeWarning)
            expect = np.nanmean(t, axis=2).T  # (P0, E0)
        np.testing.assert_allclose(arr.filled(np.nan).reshape(4, 4), expect, equal_nan=True)
        np.testing.assert_array_equal(arr.mask.reshape(4, 4), ~ok.any(axis=2).T)
    head = fig._suptitle.get_text()
    assert "mean t_reach of successful points over Delta0" in head
    assert "i0 = 0.35 A (nearest to 0.3)" in head and "eta =" not in head
    legend = fig.legends[0]
    assert [t.get_text() for t in legend.get_texts()] == ["no successful point"]
    cb = _colour_bars(fig)[0]
    assert cb.get_ylabel().endswith("[s]")


def _handle(*argv: str):
    args = build_parser().parse_args([str(a) for a in argv])
    return args.handler(args)


def test_facet_cli_and_its_refusals(store, tmp_path):
    proc = run_sweep("plot", store, "--facet", "i0", "-o", tmp_path / "f.png", cwd=tmp_path)
    assert proc.returncode == 0 and "3 panels" in proc.stdout, proc.stderr
    proc = run_sweep("plot", store, "--facet", "E00", "-o", tmp_path / "bad.png", cwd=tmp_path)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1 and "--facet 'E00'" in lines[0], proc.stderr
    before = tree(tmp_path)
    for args, named in (
        (("--facet", "E0", "--x", "E0"), "--facet 'E0'"),
        (("--facet", "i0", "--sel", "i0=0.1"), "--facet 'i0'"),
        (("--cost", "--x", "E0"), "--x 'E0'"),
        (("--cost", "--sel", "E0=99"), "--sel 'E0=99'"),
    ):
        with pytest.raises(ConfigError) as err:
            _handle("plot", store, *args, "-o", tmp_path / "bad.png")
        assert str(err.value).startswith(named) and "\n" not in str(err.value)
    assert tree(tmp_path) == before
    one = xr.Dataset(coords={"eta": ("eta", [0.2]), "E0": ("E0", [1.0, 2.0])})
    one["success"] = xr.DataArray(np.zeros((1, 2)), dims=("eta", "E0"))
    with pytest.raises(ConfigError, match=r"--facet 'eta': eta has one value"):
        facet_maps(one, "eta")


def test_nearest_selection_is_stated_in_the_title(ds, tmp_path):
    m = basin_map(ds, x="Delta0", y="E0", sel=["i0=0.3", "P0=0.25", "eta=1"])
    fig = maps_figure(ds, [m])
    _png(fig, tmp_path / "sel.png")
    head = fig._suptitle.get_text()
    assert "i0 = 0.35 A (nearest to 0.3)" in head
    assert "P0 = 0.2 (nearest to 0.25)" in head
    assert "eta = 1 s$^2$ rad$^{-2}$" in head and "(nearest to 1)" not in head
    ax = _map_axes(fig)[0]
    lo, hi = ax.get_xlim()
    ticks = [t.get_text() for t in ax.get_xticklabels() if lo <= t.get_position()[0] <= hi]
    assert ticks[:3] == ["0", r"$\pi/2$", r"$\pi$"]
    assert ax.get_xlabel().endswith("[rad]")


def test_cost_view_per_gain_setting(store, ds, tmp_path):
    """--cost: per (i0, eta), success rate and the mean coil Joule energy of the successful
    points (checked with numpy on the store), one labelled marker per setting that has a
    success, the free row as a reference line."""
    proc = run_sweep("plot", store, "--cost", "-o", tmp_path / "cost.png", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    table = cost_table(ds)
    assert table.success_rate.dims == ("i0", "eta")
    ok = ds.success.values.astype(bool)
    energy = ds.coil_energy.values
    for a, i0 in enumerate(ds.i0.values):
        for b, eta in enumerate(ds.eta.values):
            s = ok[:, :, :, a, b]
            assert float(table.success_rate.sel(i0=i0, eta=eta)) == pytest.approx(s.mean())
            e = energy[:, :, :, a, b][s]
            got = float(table.coil_energy.sel(i0=i0, eta=eta))
            assert got == pytest.approx(e.mean()) if e.size else math.isnan(got)
    assert float(table.coil_energy.sel(i0=0.0).max()) == 0.0  # no current, no heat
    fig = cost_figure(ds, table)
    _png(fig, tmp_path / "api.png")
    ax = fig.axes[0]
    assert ax.get_xlabel() == "mean coil Joule energy of the successful points [J]"
    labels = [t.get_text() for t in ax.texts]
    with_success = [
        (i0, eta)
        for i0 in (0.1, 0.35)
        for eta in (0.05, 1.0)
        if float(table.n_success.sel(i0=i0, eta=eta)) > 0
    ]
    assert len(labels) == len(with_success) >= 3
    assert f"i0 = 0.35 A, eta = 1 {units_tex('s2 rad-2')}" in labels
    markers = [ln for ln in ax.lines if ln.get_marker() == "o"]
    assert len(markers) == len(with_success)
    free_rate = float(table.success_rate.sel(i0=0.0, eta=0.05))
    assert any(ln.get_linestyle() == "--" and ln.get_ydata()[0] == free_rate for ln in ax.lines)
    legend = [t.get_text() for t in fig.legends[0].get_texts()]
    assert f"free system (i0 = 0 A, no current): {free_rate:.3f}" in legend


def test_pareto_front():
    s = np.array([0.2, 0.5, 0.4, 0.9, np.nan])
    e = np.array([1.0, 2.0, 3.0, 10.0, 0.5])
    assert pareto_front(s, e).tolist() == [0, 1, 3]  # 2 costs more than 1 for less success


def test_portrait_cli_and_figure_of_a_known_portrait(tmp_path):
    """`sweep portrait` of Fig. 6 (b)'s situation (large magnets, E = 20, i1 = 0.1 A): four
    stationary points, one saddle, drawn with their types and listed beside the streamlines."""
    out = tmp_path / "portrait.png"
    proc = run_sweep(
        "portrait",
        CONFIGS / "fig05_open_loop.toml",
        "--E",
        "20",
        "--i1",
        "0.1",
        "-o",
        out,
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr
    assert "large magnets: 4 stationary points" in proc.stdout
    assert proc.stdout.count("saddle") == 1
    matplotlib.image.imread(out)
    from sweep.views.figures import Portrait, portrait_figure

    p = K.model_params(K.PRESETS["large"], 1e-3)
    pt = Portrait.compute(20.0, p, 0.1, 0.0)
    fig = portrait_figure(pt, magnets="large")
    _png(fig, tmp_path / "api.png")
    ax = fig.axes[0]
    points = [ln for ln in ax.lines if ln.get_linestyle() == "None"]
    assert len(points) == 4
    assert (
        ax.get_xlabel() == "Delta: phase shift [rad]"
        and ax.get_ylabel() == "P: energy distribution"
    )
    assert r"$\pi$" in [t.get_text() for t in ax.get_xticklabels()]
    head = fig._suptitle.get_text()
    assert "E = 20 rad$^2$ s$^{-2}$, i1 = 0.1 A, i2 = 0 A" in head and "4 stationary points" in head
    legend = [t.get_text() for t in fig.axes[1].get_legend().get_texts()]
    assert sorted(legend) == ["saddle (1)", "stable focus (1)", "unstable focus (2)"]
    assert ax.collections  # the streamlines


def test_portrait_refuses_bad_values(tmp_path):
    case = CONFIGS / "fig05_open_loop.toml"
    proc = run_sweep("portrait", case, "--E", "-1", cwd=tmp_path)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1 and "--E -1.0" in lines[0], proc.stderr
    for args, named in ((("--i1", "nan"), "--i1"), (("-o", "x.txt"), "-o")):
        with pytest.raises(ConfigError, match=f"^{named}"):
            _handle("portrait", case, *args)
    with pytest.raises(ConfigError, match=r"^--i-max"):
        _handle("stability", case, "--i-max", "0")
    assert not list(tmp_path.iterdir())


def test_stability_figure_is_the_classification_of_5(tmp_path, capsys):
    out = tmp_path / "stab.png"
    assert _handle("stability", CONFIGS / "fig05_open_loop.toml", "-o", out) == 0
    assert "diagonal_saddle   0.11195" in capsys.readouterr().out
    matplotlib.image.imread(out)
    from sweep.views.figures import stability_figure

    p = K.model_params(K.PRESETS["large"], 1e-3)
    fig = stability_figure(p, i_max=0.3, n=61, magnets="large")
    _png(fig, tmp_path / "api.png")
    ax = fig.axes[0]
    mesh = ax.collections[0]
    i = np.linspace(-0.3, 0.3, 61)
    I1, I2 = np.meshgrid(i, i)
    np.testing.assert_array_equal(
        np.asarray(mesh.get_array()).reshape(61, 61), np.asarray(K.classify_equilibrium(p, I1, I2))
    )
    assert set(np.unique(mesh.get_array())) == {0, 1, 2}
    assert ax.get_xlabel().endswith("[A]") and ax.get_ylabel().endswith("[A]")
    legend = [t.get_text() for t in fig.legends[0].get_texts()]
    assert legend[:3] == [
        "minimum (both omega$^2$ > 0)",
        "saddle (one omega$^2$ < 0)",
        "maximum (both < 0)",
    ]
    assert "on the diagonal: 0.1120 A, 0.1273 A" in legend
    assert "(large magnets)" in ax.get_title()


def test_time_history_with_compare(tmp_path, capsys):
    """`sweep simulate --png --compare`: currents, torques, angles, E, P, Q against time, the
    configuration plane and P against Q; the averaged model overlaid on the slow panels; the
    torque panel is i_j M_mag(phi_j) of the saved series."""
    png = tmp_path / "traj.png"
    case = CONFIGS / "fig13_antiphase.toml"
    argv = ["simulate", case, "--compare", "--set", "integrator.t_end=4.0"]
    assert _handle(*argv, "-o", tmp_path / "traj.nc", "--png", png) == 0
    assert "compared with fig13_antiphase: envelope model" in capsys.readouterr().out
    matplotlib.image.imread(png)
    from sweep.config import load_config
    from sweep.views.simulate import other_model_overrides, simulate

    cfg = load_config(CONFIGS / "fig13_antiphase.toml", ["integrator.t_end=4.0"])
    full = xr.load_dataset(tmp_path / "traj.nc", engine="scipy")
    over = ["integrator.t_end=4.0", *other_model_overrides(cfg)]
    avg = simulate(load_config(CONFIGS / "fig13_antiphase.toml", over))
    fig = time_history_figure(full, compare=avg)
    _png(fig, tmp_path / "api.png")
    axes = fig.axes
    assert len(axes) == 8
    ylabels = [ax.get_ylabel() for ax in axes]
    assert ylabels[:4] == [
        "(a) current [A]",
        "(b) magnetic torque [N m]",
        "(c) angle [rad]",
        "(d) E [rad$^2$ s$^{-2}$]",
    ]
    assert axes[5].get_xlabel() == "t [s]"
    assert axes[6].get_title() == "(g) configuration plane" and axes[6].get_xlabel() == "phi1 [rad]"
    tau = axes[1].lines[0].get_ydata()
    M = np.asarray(K.magnetic_torque(full.phi1.values, K.PRESETS["small"].a, K.PRESETS["small"].b))
    np.testing.assert_allclose(tau, full.i1.values * M, rtol=1e-12, atol=1e-15)
    labels_P = [ln.get_label() for ln in axes[4].lines]
    assert "P, averaged model" in labels_P and "P, full model" in labels_P
    dashed = next(ln for ln in axes[4].lines if ln.get_label() == "P, averaged model")
    np.testing.assert_allclose(dashed.get_ydata(), avg.P.values)
    assert "dashed: averaged model, success" in fig._suptitle.get_text()


def test_simulate_compare_refuses_nothing_it_can_run_and_writes_only_the_config_model(tmp_path):
    """Fig. 10's t_end = 11.236 s is no whole number of the averaged step 0.1 s: --compare
    takes the largest step below it that divides t_end."""
    from sweep.config import load_config
    from sweep.views.simulate import other_model_overrides

    cfg = load_config(CONFIGS / "fig10_open_loop.toml")
    over = other_model_overrides(cfg)
    other = load_config(CONFIGS / "fig10_open_loop.toml", over)
    assert other.model.kind == "averaged"
    assert other.integrator.averaged_dt == pytest.approx(11.236 / 113)
    assert other.simulate.save_dt == other.integrator.averaged_dt
    case = str(CONFIGS / "fig10_open_loop.toml")
    argv = ["simulate", case, "--compare", "--set", "integrator.t_end=2.0"]
    argv += ["-o", str(tmp_path / "t.nc"), "--png", str(tmp_path / "t.png")]
    args = build_parser().parse_args(argv)
    assert args.handler(args) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["t.nc", "t.png"]
    with xr.open_dataset(tmp_path / "t.nc", engine="scipy") as back:
        assert back.attrs["model"] == "full"


def test_a_profile_stays_a_profile_beside_the_free_system_and_in_facets(store, ds, tmp_path):
    """--y none: the free-vs-controlled view and the facets are 1-D profiles along --x (one
    line per panel or per facet), not maps over a default y."""
    assert _handle("plot", store, "--x", "E0", "--y", "none", "-o", tmp_path / "p.png") == 0
    free, ctrl = compare_maps(ds, x="E0", y="none")
    assert free.y is None and ctrl.y is None and free.data.dims == ("E0",)
    mean = ds.success.sel(i0=0.0).astype(float).mean(["P0", "Delta0", "eta"])
    np.testing.assert_allclose(free.data.values, mean.values, rtol=1e-12)
    maps = facet_maps(ds, "i0", x="P0", y="none")
    assert [m.y for m in maps] == [None] * 3 and all(m.data.dims == ("P0",) for m in maps)
    fig = maps_figure(ds, maps)
    assert not _map_axes(fig) and len(fig.axes[0].lines) == 3  # three profiles, one panel


def test_log_axes_draw_every_cell_around_its_value(ds):
    """A coordinate over two decades (update periods 0.001 ... 1 s) is a log axis, and its
    cell edges are the geometric midpoints: the first cell is drawn, not cut at a negative
    edge."""
    from sweep.views.plots import _cell_edges, _is_log

    v = np.array([0.001, 0.01, 0.1, 0.3])
    assert _is_log(v) and not _is_log(np.array([1.0, 2.0, 3.0]))
    edges = _cell_edges(v)
    assert np.all(edges > 0) and np.all(np.diff(edges) > 0)
    np.testing.assert_allclose(edges[1:-1], np.sqrt(v[1:] * v[:-1]))  # geometric midpoints
    assert np.all((edges[:-1] < v) & (v < edges[1:]))
    np.testing.assert_allclose([edges[0] * edges[1], edges[-2] * edges[-1]], v[[0, -1]] ** 2)
    np.testing.assert_allclose(_cell_edges(np.array([1.0, 2.0, 3.0, 5.0])), [0.5, 1.5, 2.5, 4, 6])
