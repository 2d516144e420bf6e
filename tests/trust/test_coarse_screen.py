"""The coarse screen of a multi-fidelity sweep (the full model at screen_dt screens, at dt it
decides): values, labels, the trust rule's margins and step check, certified and unsettled
points, its config errors and the fingerprints of earlier stores.

The resume after a kill in either pass is tests/store/test_reliability.py section 7.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from sweep.config import ConfigError, load_config
from sweep.engine.execute import run_sweep
from sweep.store import Grid
from sweep.trust.basins import axes_of, dilate, periodic_dims
from sweep.trust.multifidelity import FULL, SCREEN
from sweep.trust.screen import MARGINS, MarginErrors, grid_E0, margins, pilot_mask
from tests._cli import sweep as sweep_cli
from tests._configs import small_sweep
from tests._contract import Case, StoreContract, values_of

#: a 480-point grid over 6 s; a pilot of 30 % and the 0.9 quantile give the rule enough
#: samples of each margin on so small a grid
CONFIG = small_sweep(
    "multifidelity",
    t_end=6.0,
    chunk_points=60,
    extra="[multifidelity]\npilot_fraction = 0.3\nmargin_quantile = 0.9\n",
)
#: the fingerprint of configs/default.toml as a multi-fidelity sweep with the averaged screen,
#: as every store before the coarse screen has it (its keys must not enter it)
AVERAGED_DEFAULT_SHA256 = "868ee5713b6a316caaa5efc4f725e637cebc29c06fa659e9918aaa584c3656fa"


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("coarse")
    (d / "mf.toml").write_text(CONFIG)
    return d


@pytest.fixture(scope="module")
def stores(work, client) -> dict[str, Path]:
    """The coarse-screen store, and full-model sweeps at dt, screen_dt and 2 x screen_dt."""
    cfg = load_config(work / "mf.toml")
    runs = {
        "mf": [],
        "dt": ["model.kind='full'"],
        "screen": ["model.kind='full'", f"integrator.dt={cfg.screen_dt}"],
        "check": ["model.kind='full'", f"integrator.dt={2 * cfg.screen_dt}"],
    }
    out = {}
    for name, sets in runs.items():
        store = work / f"{name}.zarr"
        run_sweep(load_config(work / "mf.toml", sets), store, client=client, quiet=True)
        out[name] = store
    return out


def test_each_point_holds_the_values_of_the_model_and_step_that_decided_it(stores):
    mf, dt, screen = values_of(stores["mf"]), values_of(stores["dt"]), values_of(stores["screen"])
    check = values_of(stores["check"])
    by_full = mf["decided_by"] == FULL
    assert np.all(mf["done"] == 1) and set(np.unique(mf["decided_by"])) == {SCREEN, FULL}
    assert 0 < by_full.mean() < 0.8
    for name in dt:
        if name == "done":
            continue
        np.testing.assert_array_equal(mf[name][by_full], dt[name][by_full], err_msg=name)
        np.testing.assert_array_equal(mf[name][~by_full], screen[name][~by_full], err_msg=name)
    np.testing.assert_array_equal(mf["success_screen"], screen["success"])
    np.testing.assert_array_equal(mf["success_check"], check["success"])
    # the labels: the full model's at every confirmed point, and on >= 99 % of all points
    np.testing.assert_array_equal(mf["success"][by_full], dt["success"][by_full])
    agree = np.mean(mf["success"] == dt["success"])
    assert agree >= 0.99, agree
    assert agree >= np.mean(screen["success"] == dt["success"])
    # the rule's seeds are confirmed: the pilot and every step-check difference
    cfg_pilot = pilot_mask(mf["success"].shape, 0.3)
    assert np.all(by_full[cfg_pilot])
    assert np.all(by_full[mf["success_check"] != mf["success_screen"]])


def test_certified_and_unsettled_points_and_status(stores, work):
    mf = values_of(stores["mf"])
    by_full = mf["decided_by"] == FULL
    changed = by_full & (mf["success"] != mf["success_screen"])
    # unsettled exactly where the two steps disagree; every other point is certified (the
    # screen's points were checked at 2 x screen_dt)
    np.testing.assert_array_equal(mf["step_certified"] == 0, changed)
    np.testing.assert_array_equal(mf["step_certified"] == 1, ~changed)
    r = sweep_cli("status", stores["mf"], cwd=work)
    assert r.returncode == 0, r.stderr
    n_cert, n_uns = int((mf["step_certified"] == 1).sum()), int(changed.sum())
    assert f"certified        {n_cert:,} points" in r.stdout, r.stdout
    assert f"{n_uns:,} unsettled" in r.stdout
    assert "screen pass" in r.stdout and "coarse screen" in r.stdout
    assert "trust rule       margin errors from the pilot (samples): reach" in r.stdout
    assert "sweep certify" not in r.stdout  # step_certified is the run's own, not certify's


def test_wide_margins_are_never_confirmed_by_the_rule_and_never_flip(stores, work):
    """Margins measured from the store: the pilot's errors at dt; a point
    whose every margin is wider than 3 x its error (and whose step check agrees) is no seed,
    is decided by the screen unless the flood reached it, and has the dt label."""
    cfg = load_config(work / "mf.toml")
    grid = Grid.from_config(cfg)
    mf, dt = values_of(stores["mf"]), values_of(stores["dt"])
    E0 = grid_E0(grid)
    screen_m = {k: mf[f"margin_{k}"] for k in MARGINS}
    pilot = pilot_mask(grid.shape, cfg.multifidelity.pilot_fraction)
    assert np.all(mf["decided_by"][pilot] == FULL)  # so its metrics there are the dt sweep's
    fine_m = margins(mf, E0, cfg)
    errors = MarginErrors.measure(
        {k: v[pilot] for k, v in screen_m.items()},
        {k: v[pilot] for k, v in fine_m.items()},
        cfg.multifidelity.margin_quantile,
    )
    assert all(math.isfinite(errors.error[k]) for k in ("hold", "floor", "time")), errors
    seeds = errors.untrusted(screen_m) | (mf["success_check"] != mf["success_screen"]) | pilot
    flood_axes = axes_of(grid.dims, ("E0", "P0", "Delta0"))
    periodic = axes_of(grid.dims, periodic_dims(grid.coords))
    by_full = mf["decided_by"] == FULL
    disagree = by_full & (mf["success"] != mf["success_screen"])
    flooded = dilate(disagree, flood_axes, periodic)
    # the store's full-model points are exactly the seeds and the flood's reach
    np.testing.assert_array_equal(by_full & ~seeds, by_full & ~seeds & flooded)
    wide = ~pilot & (mf["success_check"] == mf["success_screen"])
    wide &= np.ones(grid.shape, bool)
    for k in MARGINS:
        with np.errstate(invalid="ignore"):
            wide &= ~(np.abs(screen_m[k]) <= 3 * errors.error[k])
    assert wide.mean() > 0.3, wide.mean()  # not vacuous
    assert not np.any(wide & seeds)
    assert np.all(mf["decided_by"][wide & ~flooded] == SCREEN)
    np.testing.assert_array_equal(mf["success_screen"][wide], dt["success"][wide])


def test_margin_errors_rule():
    """The rule on made-up margins: the quantile of the errors, a changed verdict counts as
    an infinite error, too few samples cannot judge, and an unjudged point is untrusted."""
    n = 200
    rng = np.random.default_rng(1)
    screen = {k: rng.uniform(-1, 1, n) for k in MARGINS}
    fine = {k: v + rng.normal(0, 0.01, n) for k, v in screen.items()}
    screen["reach"][10:] = np.nan  # 10 samples: fewer than the 100 the 0.99 quantile needs
    fine["hold"][:5] = np.nan  # 5 verdicts changed: inf errors
    e = MarginErrors.measure(screen, fine, 0.99)
    assert math.isinf(e.error["reach"]) and e.samples["reach"] == 10
    d = np.abs(screen["floor"] - fine["floor"])
    assert e.error["floor"] == np.quantile(d, 0.99, method="higher")
    assert math.isinf(e.error["hold"])  # 5 of 200 changed: above the 1 % the quantile allows
    e90 = MarginErrors.measure(screen, fine, 0.9)
    assert math.isfinite(e90.error["hold"]) and math.isfinite(e90.error["reach"])
    m = {k: np.array([np.nan, 0.5, 0.001, np.nan]) for k in MARGINS}
    m["reach"] = np.array([np.nan, np.nan, np.nan, 0.5])
    m["hold"] = np.array([np.nan, 0.5, np.nan, np.nan])
    m["floor"] = np.array([np.nan, np.nan, 0.5, np.nan])
    m["time"] = np.array([np.nan, 0.5, 0.001, np.nan])
    out = e90.untrusted(m)
    # point 0 has no margin (a status stop); 2 lies within the time error
    assert out.tolist() == [True, False, True, False]


def test_pilot_is_the_same_for_any_grid_cut():
    a = pilot_mask((4, 3, 10, 2, 2), 0.25)
    b = pilot_mask((480,), 0.25).reshape(4, 3, 10, 2, 2)
    np.testing.assert_array_equal(a, b)
    assert 0.15 < a.mean() < 0.35
    assert pilot_mask((3,), 1e-9).sum() == 1  # never empty


def test_screen_config_errors_and_fingerprints(work):
    base = ["model.kind='multifidelity'"]
    with pytest.raises(ConfigError, match=r"multifidelity.screen_dt = 0.0025 s: must be a whole"):
        load_config(work / "mf.toml", ["multifidelity.screen_dt=0.0025"])
    with pytest.raises(ConfigError, match=r"t_end = 6.004 s must be a whole multiple of 2 x"):
        load_config(work / "mf.toml", ["multifidelity.screen_dt=0.004", "integrator.t_end=6.004"])
    r = sweep_cli("run", work / "mf.toml", "--set", "multifidelity.screen='coarser'", cwd=work)
    assert r.returncode == 2 and "multifidelity.screen" in r.stderr and "coarse" in r.stderr
    cfg = load_config(work / "mf.toml")
    assert cfg.model.kinds == ("full", "full") and cfg.screen_dt == 4 * cfg.integrator.dt
    # the averaged screen: the coarse screen's keys act not, and every earlier store keeps
    # its config_sha256
    avg = load_config("configs/default.toml", [*base, "multifidelity.screen='averaged'"])
    assert avg.fingerprint() == AVERAGED_DEFAULT_SHA256
    tuned = load_config(
        "configs/default.toml",
        [*base, "multifidelity.screen='averaged'", "multifidelity.pilot_fraction=0.5"],
    )
    assert tuned.fingerprint() == AVERAGED_DEFAULT_SHA256
    coarse = load_config("configs/default.toml", base)
    other = load_config("configs/default.toml", [*base, "multifidelity.pilot_fraction=0.5"])
    assert len({coarse.fingerprint(), other.fingerprint(), AVERAGED_DEFAULT_SHA256}) == 3


def test_maps_hatch_the_cells_that_hold_an_uncertified_point(stores):
    """`sweep plot` of a coarse-screen store hatches every cell with a point whose label
    changed between its two steps, and only those."""
    from matplotlib.patches import Rectangle

    from sweep.store import open_store
    from sweep.views.maps import basin_map
    from sweep.views.plots import basin_map_figure

    ds = open_store(stores["mf"])
    cert = ds["step_certified"].values
    m = basin_map(ds, x="E0", y="Delta0")
    expected = (cert != 1).any(axis=(1, 3, 4)).T  # (Delta0, E0): any point of P0, i0, eta
    np.testing.assert_array_equal(m.uncertified.values, expected)
    assert expected.any() or not (cert == 0).any()
    fig = basin_map_figure(ds, m)
    hatched = [
        p for ax in fig.axes for p in ax.patches if isinstance(p, Rectangle) and p.get_hatch()
    ]
    assert len(hatched) == int(expected.sum())
    labels = [t.get_text() for leg in fig.legends for t in leg.get_texts()]
    labels += [
        t.get_text() for ax in fig.axes if ax.get_legend() for t in ax.get_legend().get_texts()
    ]
    assert ("not certified" in labels) == bool(expected.any())
    m2 = basin_map(ds, var="step_certified", x="E0", y="Delta0")
    assert m2.uncertified is None  # the variable itself is not hatched over


def test_certify_recomputes_each_point_at_half_the_step_that_decided_it(stores, tmp_path, client):
    """`sweep certify` of a coarse-screen store: the screen's points at screen_dt / 2, the
    full model's at dt / 2; its `certified` annotation sits beside the run's step_certified."""
    import shutil

    from sweep.trust.certify import run_certify

    store = tmp_path / "mf.zarr"
    shutil.copytree(stores["mf"], store)
    report = run_certify(store, fraction=0.25, seed=2, client=client)
    assert report.steps["coarse screen dt/2"] == "dt = 0.002 s"
    assert report.steps["full dt/2"] == "dt = 0.0005 s"
    ds = xr.open_zarr(store, mask_and_scale=False)
    assert int((ds["certified"].values != 255).sum()) == report.checked
    np.testing.assert_array_equal(
        ds["step_certified"].values, values_of(stores["mf"])["step_certified"]
    )
    assert report.agreement() >= 0.97


class TestCoarseScreenContract(StoreContract):
    """The store contract (tests/_contract.py) for the coarse screen's store: a cut and a
    misplaced chunk of the screen's own ``margin_hold`` are found and repaired (the chunk's
    screen pass again, then the full model decides its points again, its pilot points
    among them) to the undisturbed store."""

    #: a kill in either pass and the resume: tests/store/test_reliability.py section 7
    test_a_killed_run_resumes_to_the_undisturbed_store = None

    @pytest.fixture
    def case(self, work, stores) -> Case:
        n = Grid.from_config(load_config(work / "mf.toml")).n_chunks
        return Case(
            work, ("run", "mf.toml"), stores["mf"], n, "success_screen", damaged="margin_hold"
        )


def test_the_stored_margins_are_the_screens_distances_to_its_verdicts_thresholds(stores, work):
    """The screen pass's margins restated from the screen's own sweep (the full model at
    screen_dt): s = -P (target 2); not reached: s_reach - max s > 0; success: the least s
    from t_reach on minus s_hold, >= 0; reached and lost: ln(E(t_stop) / (e_floor E0));
    reached: t_end - t_reach in [0, t_end]; NaN wherever the verdict has no such margin."""
    cfg = load_config(work / "mf.toml")
    grid = Grid.from_config(cfg)
    mf, sc = values_of(stores["mf"]), values_of(stores["screen"])
    th = cfg.success
    reached = np.isfinite(sc["t_reach"])
    ok = sc["status"] == 0
    success = sc["success"] == 1
    lost = reached & ok & (sc["held"] == 0)
    assert success.any() and lost.any() and (~reached & ok).any()
    E0 = grid_E0(grid)
    want = {
        "reach": np.where(~reached & ok, th.s_reach + sc["P_min"], np.nan),
        "floor": np.where(lost, np.log(sc["E_end"] / (th.e_floor * E0)), np.nan),
        "time": np.where(reached & ok, cfg.integrator.t_end - sc["t_reach"], np.nan),
    }
    for k, v in want.items():
        np.testing.assert_allclose(mf[f"margin_{k}"], v, rtol=1e-12, equal_nan=True, err_msg=k)
    hold = mf["margin_hold"]
    np.testing.assert_array_equal(np.isfinite(hold), success)
    assert np.all(hold[success] >= 0) and np.all(mf["margin_reach"][~reached & ok] > 0)
    t = mf["margin_time"][reached & ok]
    assert np.all((t >= 0) & (t <= cfg.integrator.t_end))
