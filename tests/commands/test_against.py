"""`sweep status A --against B` and `sweep plot A --against B`: the paired difference of two
real stores on their common grid (and of two values of a swept setting of one store), the
refusals that name what does not align, and the figure's title naming both sides."""

from __future__ import annotations

import contextlib
import io
import tomllib

import numpy as np
import pytest

from sweep.config import ConfigError, config_from_dict
from sweep.engine.execute import run_sweep
from sweep.store.dataset import open_store
from sweep.trust.against import comparisons
from sweep.trust.paired import paired_difference
from tests._cli import sweep
from tests._configs import small_sweep

#: 24 points; the P0 = -0.9 row starts on s_reach = 0.9 (the threshold warning's case)
GRID = {
    "E0": "[8.0, 24.0]",
    "P0": "[-0.9, 0.0, 0.6]",
    "Delta0": "{start = 0.0, stop = 6.283185307179586, num = 4, endpoint = false}",
    "i0": "[0.35]",
    "eta": "[0.2]",
}


def _cfg(grid=None, extra=""):
    text = small_sweep(t_end=1.5, chunk_points=12, grid={**GRID, **(grid or {})}, extra=extra)
    return config_from_dict(tomllib.loads(text))


@pytest.fixture(scope="module")
def stores(tmp_path_factory, client):
    """B: the nominal continuous controller; A: the same grid with angle noise and
    update_period 0.001 and 0.2 s; U: 4 sampled rigs per point (a robustness store); C:
    another P0 and s_reach."""
    work = tmp_path_factory.mktemp("against")
    cfgs = {
        "B": _cfg(),
        "A": _cfg({"update_period": "[0.001, 0.2]"}, extra="\n[realism]\nnoise_std = 1.0\n"),
        "U": _cfg(
            extra="\n[uncertainty]\nsamples = 4\nseed = 1\n[uncertainty.params]\n"
            'ke = {dist = "normal", rel = 0.2}\n'
        ),
        "C": _cfg({"P0": "[-0.9, 0.0, 0.5]"}, extra="\n[success]\ns_reach = 0.8\n"),
    }
    err = {}
    for name, cfg in cfgs.items():
        buf = io.StringIO()
        with contextlib.redirect_stderr(buf):
            run_sweep(cfg, work / f"{name}.zarr", client=client, quiet=True, name=name)
        err[name] = buf.getvalue()
    return work, err


def _success(ds, **sel):
    v = ds.success.astype(float).where(ds.done == 1)
    return np.asarray(v.sel(sel).values if sel else v.values, float).reshape(-1)


def test_status_against_a_store_gives_shares_interval_lost_and_gained(stores):
    work, _ = stores
    r = sweep("status", "A.zarr", "--against", "B.zarr", cwd=work)
    assert r.returncode == 0, r.stderr
    a, b = open_store(work / "A.zarr"), open_store(work / "B.zarr")
    rows = [line for line in r.stdout.splitlines() if line.startswith("update_period = ")]
    assert len(rows) == 2, r.stdout
    for row, T in zip(rows, (0.001, 0.2), strict=True):
        want = paired_difference(_success(a, update_period=T), 1, _success(b), 1)
        fields = row.split()
        assert fields[3] == "24" and int(fields[-2]) == want.lost and int(fields[-1]) == want.gained
        assert f"[{100 * want.lo:+.1f}, {100 * want.hi:+.1f}]" in row
    assert "Newcombe's paired score interval (method 10)" in r.stdout
    assert "B: B.zarr" in r.stdout and "A: A.zarr" in r.stdout


def test_status_against_a_value_of_a_swept_setting(stores):
    from sweep.trust.against import against_table

    work, _ = stores
    comps = comparisons(str(work / "A.zarr"), "update_period=0.001", [])
    text = against_table(comps)
    rows = [line for line in text.splitlines() if line.startswith("update_period = ")]
    assert [row.split()[2] for row in rows] == ["0.2"], text
    assert "B: A.zarr at update_period = 0.001" in text
    a = open_store(work / "A.zarr")
    want = paired_difference(_success(a, update_period=0.2), 1, _success(a, update_period=0.001), 1)
    assert (comps[0].result.lost, comps[0].result.gained) == (want.lost, want.gained)


@pytest.mark.parametrize(
    "store, against, sel, names",
    [
        ("B", "C.zarr", [], ["P0", "0.6", "0.5"]),
        ("B", "C.zarr", ["P0=0"], ["success.s_reach", "0.9", "0.8"]),
        ("A", "update_period=0.05", [], ["update_period", "0.001, 0.2"]),
        ("A", "nothing=1", [], ["'nothing'", "DIM=VALUE"]),
        ("A", "B.zarr", [], ["--sel update_period=VALUE"]),  # one=True: a figure
    ],
)
def test_against_refuses_what_does_not_align_naming_it(stores, store, against, sel, names):
    work, _ = stores
    other = str(work / against) if against.endswith(".zarr") else against
    with pytest.raises(ConfigError) as err:
        comparisons(str(work / f"{store}.zarr"), other, sel, one=True)
    line = str(err.value)
    assert "\n" not in line and all(n in line for n in names), line


def test_plot_against_exits_2_naming_the_difference_and_draws_an_uncertain_store(stores):
    work, _ = stores
    r = sweep("plot", "B.zarr", "--against", "C.zarr", "-o", "d.png", cwd=work)
    assert r.returncode == 2 and "\n" not in r.stderr.strip() and "P0" in r.stderr, r.stderr
    assert not (work / "d.png").exists()
    r = sweep("plot", "U.zarr", "--against", "B.zarr", "-o", "u.png", "--dpi", "60", cwd=work)
    assert r.returncode == 0, r.stderr
    assert (work / "u.png").stat().st_size > 0


def test_difference_figure_title_names_both_sides_and_the_paired_interval(stores):
    from sweep.views.against import difference_figure

    work, _ = stores
    (comp,) = comparisons(
        str(work / "A.zarr"), str(work / "B.zarr"), ["update_period=0.2"], one=True
    )
    r = comp.result
    title = difference_figure(comp).axes[0].get_title(loc="left").replace("\n", " ")
    assert "success of A.zarr at update_period = 0.2" in title
    assert "minus success of B.zarr" in title
    assert f"[{100 * r.lo:+.1f}, {100 * r.hi:+.1f}]" in title
    assert f"lost {r.lost}, gained {r.gained}" in title
    (unc,) = comparisons(str(work / "U.zarr"), str(work / "B.zarr"), [], one=True)
    assert unc.a.var == "success_prob" and unc.a.samples == 4
    assert unc.result.method.startswith("per-point bootstrap")
    fig = difference_figure(unc)
    assert "uncertainty: 4 samples per point" in fig.axes[0].get_title(loc="left").replace(
        "\n", " "
    )


def test_run_warns_about_grid_rows_on_the_reach_threshold(stores):
    _, err = stores
    for name, per_row in (("A", 16), ("B", 8), ("U", 8)):
        want = f"warning: grid.P0 = -0.9 (1 of 3 rows, {per_row} points each)"
        assert want in err[name] and "success.s_reach = 0.9" in err[name], err[name]
    assert "s_reach" not in err["C"]  # s_reach = 0.8: no row on it


def test_certify_of_a_realism_store_recomputes_each_point_with_its_own_noise_at_dt_2(
    stores, client
):
    """`sweep certify` of a [realism] store: dt/2 with the sensor still at daq_period = 1 ms
    and each point's noise keyed by its grid index, so what it recomputes is the store's own
    points at dt/2: the same labels as evaluating them directly (index = lanes.draw_index)."""
    from sweep.engine.batch import evaluate_points
    from sweep.engine.lanes import draw_index
    from sweep.store import Grid
    from sweep.trust.certify import run_certify

    work, _ = stores
    report = run_certify(work / "A.zarr", client=client)
    cfg = config_from_dict(tomllib.loads(open_store(work / "A.zarr").attrs["config"]))
    half = cfg.with_model("full", **{"integrator.dt": 5e-4})
    grid = Grid.from_config(cfg, 1)
    direct, other_keys = np.empty(grid.shape, np.uint8), np.empty(grid.shape, np.uint8)
    for c in range(grid.n_chunks):  # each chunk's points in C order, keyed as the run keyed them
        region = grid.region(c)
        shape = tuple(r.stop - r.start for r in region)
        out = evaluate_points(half, grid.points(c), index=draw_index(grid, c))["success"]
        direct[region] = out.reshape(shape)
        other_keys[region] = evaluate_points(half, grid.points(c))["success"].reshape(shape)
    assert np.any(other_keys != direct)  # the noise decides labels: the keys matter
    stored = _success(open_store(work / "A.zarr")).astype(np.uint8)
    flipped = np.zeros(stored.size, bool)
    flipped[report.index] = report.flipped["dt/2"]
    assert report.checked == stored.size == 48
    np.testing.assert_array_equal(flipped, direct.reshape(-1) != stored)
