"""Issue 8 item 5: `sweep plot` figures that do not mislead, through the real CLI on the
SPEC section 6 store of tests/views/test_plots.py (success where E0 > 10 and Delta0 < 10 i0; one
(E0, P0) column not done; eta has one value).

What a map averages over is in its title and printed as a warning (gains named); an axis with
one value is refused; the value a nearest --sel took is printed and in the title; fixed
values carry their units; a 0/1 map gets a yes/no legend (a fraction keeps its colour bar);
units are typeset; angle axes are ticked in multiples of pi; --title and --dpi work.
"""

from __future__ import annotations

import warnings

import matplotlib.image
import numpy as np
import pytest
import xarray as xr

from sweep.views.maps import basin_map, map_notes
from sweep.views.plots import basin_map_figure
from tests._cli import sweep as run_sweep
from tests._cli import tree
from tests.views.test_plots import make_store_dataset


def _title(fig) -> str:
    """What a map figure says it shows (its suptitle, for one panel or several)."""
    return fig._suptitle.get_text()


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    path = tmp_path_factory.mktemp("honest") / "basin.zarr"
    ds = make_store_dataset()
    ds.attrs["magnets"] = "small"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ds.to_zarr(path, zarr_format=3)
    return path


@pytest.fixture(scope="module")
def ds(store):
    return xr.open_zarr(store)


def _plot(store, tmp_path, *args):
    return run_sweep("plot", store, *args, cwd=tmp_path)


def test_averaging_is_in_the_title_and_warned_naming_the_gains(store, ds, tmp_path):
    proc = _plot(store, tmp_path, "-o", tmp_path / "avg.png")
    assert proc.returncode == 0, proc.stderr
    warning = [ln for ln in proc.stderr.splitlines() if "warning:" in ln]
    assert len(warning) == 1, proc.stderr
    assert "Delta0 (5 values), i0 (2 values)" in warning[0]
    assert "i0 is a control gain: the map mixes different controllers" in warning[0]
    assert "--sel Delta0=VALUE" in warning[0]
    title = _title(basin_map_figure(ds, basin_map(ds)))
    assert title.splitlines()[0] == "success fraction over Delta0 (5 values), i0 (2 values)"
    # nothing averaged: no warning
    m = basin_map(ds, x="E0", y="Delta0", sel=["P0=0", "i0=0.35"])
    assert not [n for n in map_notes(ds, m) if n.startswith("warning")]
    assert "over" not in _title(basin_map_figure(ds, m)).splitlines()[0]


def test_an_axis_with_one_value_is_refused(store, tmp_path):
    before = tree(tmp_path)
    for flag in ("--x", "--y"):
        proc = _plot(store, tmp_path, flag, "eta", "-o", tmp_path / "blank.png")
        assert proc.returncode == 2, proc.stderr
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and f"{flag} 'eta': eta has one value" in lines[0], lines
        assert "E0 (4)" in lines[0]  # the dimensions that can be axes
    assert tree(tmp_path) == before


def test_a_nearest_selection_says_which_value_it_took(store, ds, tmp_path):
    proc = _plot(store, tmp_path, "--sel", "i0=0.3", "-o", tmp_path / "near.png")
    assert proc.returncode == 0, proc.stderr
    assert "note: --sel i0=0.3 took i0 = 0.35 A, the nearest of 0.1, 0.35" in proc.stderr
    m = basin_map(ds, sel=["i0=0.3"])
    title = _title(basin_map_figure(ds, m))
    assert "i0 = 0.35 A (nearest to 0.3)" in title
    exact = _title(basin_map_figure(ds, basin_map(ds, sel=["i0=0.35"])))
    assert "i0 = 0.35 A" in exact and "nearest" not in exact


def test_fixed_values_with_units_model_and_magnets_in_the_title(ds):
    m = basin_map(ds, x="E0", y="Delta0", sel=["P0=0.5", "i0=0.1"])
    lines = _title(basin_map_figure(ds, m)).splitlines()
    assert lines[1] == "at P0 = 0.5, i0 = 0.1 A, eta = 0.2 s$^2$ rad$^{-2}$"
    assert lines[2] == "full model, law feedback_decay, small magnets"
    assert lines[3] == "(5 points not done yet)"  # E0 = 5, P0 = 0.5 at i0 = 0.1


def test_a_binary_map_gets_a_yes_no_legend_and_a_fraction_its_colour_bar(ds):
    binary = basin_map_figure(ds, basin_map(ds, x="E0", y="Delta0", sel=["P0=0", "i0=0.35"]))
    assert len(binary.axes) == 1  # no colour bar
    labels = [t.get_text() for t in binary.legends[0].get_texts()]
    assert labels == ["success: yes", "success: no"]
    frac = basin_map_figure(ds, basin_map(ds))  # averaged over Delta0 and i0: a fraction
    assert len(frac.axes) == 2 and "fraction" in frac.axes[1].get_ylabel()
    # held: yes/no as well
    held = basin_map_figure(
        ds, basin_map(ds, x="E0", y="Delta0", sel=["P0=0", "i0=0.1"], var="held")
    )
    labels = [t.get_text() for t in held.legends[0].get_texts()]
    assert labels == ["held: yes", "held: no"]


def test_units_typeset_and_angle_axes_in_multiples_of_pi(ds):
    fig = basin_map_figure(ds, basin_map(ds, x="Delta0", y="E0", sel=["P0=0", "i0=0.35"]))
    ax = fig.axes[0]
    fig.canvas.draw()
    lo, hi = ax.get_xlim()
    ticks = [t.get_text() for t in ax.get_xticklabels() if lo <= t.get_position()[0] <= hi]
    assert ticks == ["0", r"$\pi/2$", r"$\pi$", r"$3\pi/2$"], ticks
    assert ax.get_ylabel().endswith("[rad$^2$ s$^{-2}$]")
    assert ax.get_xlabel().endswith("[rad]")


def test_title_and_dpi(store, ds, tmp_path):
    out = tmp_path / "d50.png"
    proc = _plot(store, tmp_path, "--dpi", "50", "--title", "My map", "-o", out)
    assert proc.returncode == 0, proc.stderr
    img = matplotlib.image.imread(out)
    fig = basin_map_figure(ds, basin_map(ds), title="My map")
    w, h = fig.get_size_inches()
    assert img.shape[:2] == (round(50 * h), round(50 * w))  # the figure's inches at 50 dpi
    assert img[..., :3].std() > 0.05
    heading, *said = _title(fig).splitlines()
    assert heading == "My map"
    assert said[0].startswith("success fraction over")  # what the map shows is still said
    proc = _plot(store, tmp_path, "--dpi", "0", "-o", tmp_path / "zero.png")
    assert proc.returncode == 2 and "--dpi 0" in proc.stderr
    assert not (tmp_path / "zero.png").exists()


def test_the_map_values_are_unchanged(ds):
    """The honest figure draws the same numbers as before: the fraction over done points."""
    m = basin_map(ds)
    expect = make_store_dataset()
    frac = expect.success.where(expect.done == 1).mean(["Delta0", "i0", "eta"])
    np.testing.assert_allclose(m.data.values, frac.transpose("P0", "E0").values)
