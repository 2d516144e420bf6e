"""Figures that name their study and have no artefacts (issue 26), each read back from the
figure (title, legend entries, artists, text boxes, pixels) or the command's stderr and exit
code; the stores are built by hand on disk (SPEC section 6)."""

from __future__ import annotations

import math
import warnings
from itertools import combinations

import numpy as np
import pytest
import xarray as xr
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.text import Text

import kernels as K
from sweep.cli import build_parser
from sweep.config import ConfigError, config_from_dict, dim_attrs
from sweep.engine.lanes import AGGREGATES, wilson
from sweep.store.dataset import open_store, parse_sel
from sweep.views.cost import cost_figure, cost_table
from sweep.views.history import time_history_figure
from sweep.views.labels import axis_label, point_texts
from sweep.views.maps import basin_map, facet_maps, map_title
from sweep.views.plots import maps_figure
from tests.views.test_plots import make_store_dataset

SAMPLES = 16
UNCERTAIN = {
    "samples": SAMPLES,
    "params": {
        "J": {"dist": "normal", "rel": 0.1},
        "ke": {"dist": "normal", "rel": 0.1},
        "a": {"dist": "uniform", "rel": 0.05},
    },
}


def _coords(values: dict[str, list[float]]) -> dict:
    return {
        k: (k, np.asarray(v, np.float64), dict(zip(("units", "long_name"), dim_attrs()[k],
                                                   strict=True)))
        for k, v in values.items()
    }  # fmt: skip


def _write(ds: xr.Dataset, path) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # zarr v3: consolidated metadata is an extension
        ds.to_zarr(path, zarr_format=3)


def uncertain_dataset(i0=(0.1, 0.35), eta=(0.2,), law="feedback_decay") -> xr.Dataset:
    """An uncertain sweep's store: success_prob rising with E0 and i0, its Wilson interval
    of SAMPLES rigs, the config with its spreads and an encoder stage."""
    grid = {"E0": [5.0, 15.0, 25.0, 35.0], "P0": [-0.5, 0.5],
            "Delta0": [0.0, math.pi], "i0": list(i0), "eta": list(eta)}  # fmt: skip
    cfg = config_from_dict(
        {
            "control": {"law": law},
            "grid": grid,
            "uncertainty": UNCERTAIN,
            "realism": {"encoder_step": 0.36},
        }
    )
    coords = _coords(grid)
    base = xr.Dataset(coords=coords)
    p = (base.E0 / 40 + base.i0).clip(0, 1).broadcast_like(base).transpose(*grid)
    k = (p * SAMPLES).round()
    lo, hi = wilson(k.values, SAMPLES)
    values = {"success_prob": k / SAMPLES, "success_lo": k.copy(data=lo),
              "success_hi": k.copy(data=hi)}  # fmt: skip
    attrs = {v.name: v.attrs for v in AGGREGATES}
    data = {n: v.assign_attrs(attrs[n]) for n, v in values.items()}
    data["done"] = xr.DataArray(np.ones(p.shape, np.uint8), dims=tuple(grid))
    ds = xr.Dataset(data, coords=coords)
    ds.attrs.update(
        config=cfg.to_toml(), config_sha256=cfg.fingerprint(), model="full",
        control_law=law, magnets="small", samples=SAMPLES, product="uncertain",
    )  # fmt: skip
    return ds


@pytest.fixture(scope="module")
def stores(tmp_path_factory):
    d = tmp_path_factory.mktemp("study")
    out = {
        "half": d / "half.zarr",
        "one_gain": d / "one_gain.zarr",
        "two_gains": d / "two_gains.zarr",
    }
    _write(make_store_dataset(), out["half"])  # one (E0, P0) column not done
    _write(uncertain_dataset(), out["one_gain"])
    _write(uncertain_dataset(i0=(0.1, 0.35), eta=(0.2, 1.0)), out["two_gains"])
    return out


def _run(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    return args.handler(args)


def _boxes(fig, artists):
    """Window extents; of a text (an annotation too) its text alone, not a leader line."""
    renderer = fig.canvas.get_renderer()
    return [Text.get_window_extent(a, renderer) if isinstance(a, Text) else
            a.get_window_extent(renderer) for a in artists]  # fmt: skip


def _draw(fig):
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())


# -- item 3: titles name the study; a robustness figure does not mix controllers -----------


def test_the_title_names_the_spreads_rigs_and_realism(stores):
    ds = open_store(stores["one_gain"])
    m = basin_map(ds, x="E0", y="P0", sel=["i0=0.35"], var="success_prob")
    title = map_title(ds, m)
    assert "spreads: a uniform ±5 %; ke, J normal ±10 % (16 rigs per point)" in title
    assert "realism: encoder 0.36 degree" in title
    assert "full model, law feedback_decay" in title and "i0 = 0.35 A" in title


def test_float_noise_in_a_title_prints_as_zero():
    state, _ = point_texts({"initial_E0": 30.0, "initial_P0": -1.11e-16})
    assert state == "E0 = 30 rad$^2$ s$^{-2}$, P0 = 0"


def test_the_default_robustness_figure_facets_its_swept_gain(stores, tmp_path, capsys):
    out = tmp_path / "default.png"
    assert _run(["plot", str(stores["one_gain"]), "-o", str(out)]) == 0
    err = capsys.readouterr().err
    assert "one panel per i0 value" in err and "mixes different controllers" not in err
    img = _draw_png(out)
    assert img.shape[1] > img.shape[0]  # two panels side by side
    maps = facet_maps(open_store(stores["one_gain"]), "i0", var="success_prob")
    assert [m.label for m in maps] == ["i0 = 0.1 A", "i0 = 0.35 A"]


def test_a_robustness_figure_over_two_swept_gains_is_refused_with_the_sel(stores, tmp_path):
    with pytest.raises(ConfigError) as err:
        _run(["plot", str(stores["two_gains"]), "-o", str(tmp_path / "x.png")])
    msg = str(err.value)
    assert "\n" not in msg and "mixing different controllers" in msg
    assert "--sel i0=0.35 --sel eta=1" in msg
    assert not (tmp_path / "x.png").exists()
    assert _run(["plot", str(stores["two_gains"]), "--sel", "i0=0.35", "--sel", "eta=1",
                 "-o", str(tmp_path / "x.png")]) == 0  # fmt: skip


def _draw_png(path):
    import matplotlib.image

    return matplotlib.image.imread(path)


# -- item 3: labels within the axes; one legend entry per series; one-line y label ----------


def test_a_wrapped_label_leaves_no_fragment_alone_and_fits_the_axes(stores):
    ds = open_store(stores["half"])
    label = axis_label(ds, "P0", 45)
    lines = label.splitlines()
    assert "(13)" not in lines and all(len(ln) >= 12 for ln in lines), lines
    fig = maps_figure(ds, [basin_map(ds, x="E0", y="P0")])
    _draw(fig)
    ax = fig.axes[0]
    (xlab, ylab), (frame,) = _boxes(fig, [ax.xaxis.label, ax.yaxis.label]), _boxes(fig, [ax])
    assert xlab.width <= frame.width and ylab.height <= frame.height


def test_the_facet_legend_has_one_entry_per_series_and_the_y_label_one_line(stores):
    ds = open_store(stores["one_gain"])
    maps = facet_maps(ds, "i0", x="E0", y="none", var="success_prob")
    fig = maps_figure(ds, maps)
    _draw(fig)
    ax = fig.axes[0]
    entries = [t.get_text() for t in ax.get_legend().get_texts()]
    assert entries == ["i0 = 0.1 A", "i0 = 0.35 A"]
    assert "Wilson" in ax.get_legend().get_title().get_text()
    assert "\n" not in ax.get_ylabel() and ax.get_ylabel().startswith("success_prob")


# -- item 5: a half-done store warns ----------------------------------------------------------


def test_plot_of_a_half_done_store_warns_on_stderr(stores, tmp_path, capsys):
    assert _run(["plot", str(stores["half"]), "-o", str(tmp_path / "h.png")]) == 0
    err = capsys.readouterr().err.splitlines()
    partial = [ln for ln in err if "partial store" in ln]
    assert len(partial) == 1 and partial[0].startswith("sweep plot: partial store:"), err
    assert "110 of 120 points done (91.7 %)" in partial[0]


# -- item 6: the cost view's labels do not overlap -------------------------------------------


def test_cost_labels_never_overlap_and_stay_inside_the_axes(tmp_path):
    i0 = [0.0, 0.01, 0.015, 0.02, 0.025, 0.03, 0.35]
    eta = [0.1, 0.2, 0.3]
    coords = _coords({"E0": [10.0, 20.0], "P0": [0.0], "Delta0": [0.0, 1.0, 2.0, 3.0],
                      "i0": i0, "eta": eta})  # fmt: skip
    base = xr.Dataset(coords=coords)
    order = tuple(coords)
    # a low-cost cluster: nearly the same energy and success for the small currents
    success = ((base.Delta0 < 1.5 + 0 * base.E0) | (base.i0 > 0.1)).broadcast_like(base)
    energy = (base.i0**2 * (1 + 0.01 * base.eta) + 0 * base.E0).broadcast_like(base)
    ds = xr.Dataset(
        {"success": success.transpose(*order).astype(np.uint8),
         "coil_energy": energy.transpose(*order),
         "done": xr.ones_like(success.transpose(*order), dtype=np.uint8)},
        coords=coords, attrs={"control_law": "feedback_decay", "model": "full"},
    )  # fmt: skip
    fig = cost_figure(ds, cost_table(ds))
    fig.savefig(tmp_path / "cost.png", dpi=120)
    _draw(fig)  # measured at the figure's own dpi
    ax = fig.axes[0]
    assert len(ax.texts) == 18  # every setting but the free one
    boxes = _boxes(fig, ax.texts)
    (frame,) = _boxes(fig, [ax])
    for a, b in combinations(boxes, 2):
        assert not a.overlaps(b), (a, b)
    for b in boxes:
        assert frame.x0 <= b.x0 and b.x1 <= frame.x1 and frame.y0 <= b.y0 and b.y1 <= frame.y1


# -- item 7: trajectory figures ---------------------------------------------------------------


def _trajectory(model: str, t_stop: float, t_reach: float, status: int) -> xr.Dataset:
    t = np.round(np.arange(0.0, 10.0 + 1e-9, 0.05), 10)
    series = {
        "phi1": 0.3 * np.cos(9 * t), "phi2": 0.2 * np.sin(9 * t), "v1": np.zeros_like(t),
        "v2": np.zeros_like(t), "E": 30 - t, "P": np.where(t < 8, -0.5 * t / 8, 1.0),
        "Q": np.cos(t), "i1": 0.1 * np.cos(t), "i2": -0.1 * np.cos(t),
    }  # fmt: skip
    data = {k: ("t", v) for k, v in series.items()}
    metrics = {"t_stop": t_stop, "t_reach": t_reach, "status": status, "success": 0}
    data |= {k: ((), float(v)) for k, v in metrics.items()}
    cfg = config_from_dict({})
    ds = xr.Dataset(data, coords={"t": t})
    ds["status"].attrs["flag_meanings"] = " ".join(K.STATUS_MEANINGS.values())
    ds.attrs.update(config=cfg.to_toml(), model=model, title="case", target=2, s_reach=0.9)
    return ds


def test_a_trajectory_is_drawn_up_to_t_stop_only_in_every_panel(tmp_path):
    full = _trajectory("full", 6.0, 2.0, 2)  # left the model's validity at 6 s
    avg = _trajectory("envelope", 7.0, 2.5, 2)
    fig = time_history_figure(full, compare=avg)
    fig.savefig(tmp_path / "traj.png", dpi=60)
    t = full["t"].values
    panels = fig.axes[:6]  # (a)-(f) against time; (g), (h) follow
    timed = [ln for ax in panels for ln in ax.lines if len(ln.get_xdata()) == len(t)]
    assert len(timed) >= 10
    for ln in timed:
        x = np.asarray(ln.get_xdata(), np.float64)
        y = np.asarray(ln.get_ydata(), np.float64)
        stop = 6.0 if ln.get_linestyle() == "-" else 7.0  # dashed: the averaged model's
        assert not np.isfinite(y[x > stop + 1e-9]).any(), ln.get_label()
        assert np.isfinite(y[x <= stop - 1e-9]).all(), ln.get_label()
    pq = fig.axes[-1]  # (h) P against Q: the jump to P = +1 after 8 s is not drawn
    for ln in pq.lines:
        assert not np.any(np.asarray(ln.get_ydata(), np.float64) > 0.9)


def test_the_averaged_e_curve_and_the_t_reach_marker_differ_in_style():
    full = _trajectory("full", 10.0, 2.0, 0)
    avg = _trajectory("envelope", 10.0, 2.5, 0)
    fig = time_history_figure(full, compare=avg)
    ax_e = next(ax for ax in fig.axes if ax.get_ylabel().startswith("(d) E"))
    curve = next(ln for ln in ax_e.lines if ln.get_label() == "averaged model")
    marks = [ln for ln in ax_e.lines if len(set(ln.get_xdata())) == 1]
    assert marks  # the t_reach marker
    style = (curve.get_color(), curve.get_linestyle())
    for mk in marks:
        assert (mk.get_color(), mk.get_linestyle()) != style
        assert mk.get_color() != curve.get_color()


def test_the_stability_maximum_region_is_not_white():
    from sweep.views.figures import stability_figure

    p = K.model_params(K.PRESETS["large"], 1e-3)
    fig = stability_figure(p, i_max=0.3, n=61, insets=False, magnets="large")
    img = _draw(fig)
    ax = fig.axes[0]
    i = 0.27  # beyond the diagonal maximum current (0.127 A): both frequencies imaginary
    assert int(np.asarray(K.classify_equilibrium(p, i, i))) == 2
    x, y = ax.transData.transform((i, i))
    rgb = img[img.shape[0] - round(float(y)), round(float(x)), :3].astype(int)
    assert not np.all(rgb > 235), rgb  # not white
    legend = fig.legends[0]
    patch = next(h for h, t in zip(legend.legend_handles, legend.get_texts(), strict=True)
                 if t.get_text().startswith("maximum"))  # fmt: skip
    assert patch.get_facecolor()[:3] != (1.0, 1.0, 1.0)


# -- item 8: labels and messages --------------------------------------------------------------


def test_a_map_of_a_law_without_eta_does_not_name_eta(tmp_path):
    ds = make_store_dataset()
    ds.attrs["control_law"] = "feedback"  # eta is no gain of it (one value in the grid)
    m = basin_map(ds, x="E0", y="Delta0", sel=["i0=0.35"])
    title = map_title(ds, m)
    assert "eta" not in title and "i0 = 0.35 A" in title


def test_sel_with_a_wrong_case_gets_a_did_you_mean():
    ds = make_store_dataset()
    with pytest.raises(ConfigError) as err:
        parse_sel(["I0=0.3"], ds)
    assert "did you mean 'i0'?" in str(err.value)


def test_repeated_grid_values_are_named():
    with pytest.raises(ConfigError) as err:
        config_from_dict({"grid": {"eta": [0.1, 0.2, 0.2, 0.5, 0.5]}})
    assert "grid.eta has repeated values (0.2, 0.5)" in str(err.value)


# -- item 4: `sweep config` marks only what the user left out as default ---------------------


def test_config_does_not_mark_a_spread_the_user_set_as_default(tmp_path, capsys):
    cfg = tmp_path / "c.toml"
    cfg.write_text('[uncertainty.params]\nke = {dist = "normal", rel = 0.15}\n')
    for argv in (
        ["config", str(cfg)],
        ["config", str(tmp_path / "none.toml"), "--set",
         'uncertainty.params.ke={dist = "normal", rel = 0.15}'],
    ):  # fmt: skip
        if argv[1].endswith("none.toml"):
            (tmp_path / "none.toml").write_text("")
        assert _run(argv) == 0
        out = capsys.readouterr().out
        line = next(ln for ln in out.splitlines() if ln.startswith("ke = "))
        assert "default" not in line, line
        samples = next(ln for ln in out.splitlines() if ln.startswith("samples = "))
        assert samples.rstrip().endswith("# default"), samples
