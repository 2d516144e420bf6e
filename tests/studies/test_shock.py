"""The minimal fatal shock (`sweep shock`, sweep.studies.shock): the kick inside the
integrator, the linear check against a closed form, the search's own properties (directions
independent of chunking, the bracket re-simulated, more directions never a larger minimum),
the composition with the averaged model and [uncertainty], and the store contract."""

from __future__ import annotations

import tomllib
import warnings
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

import kernels as K
from sweep.config import config_from_dict
from sweep.engine.batch import evaluate_points
from sweep.engine.lanes import draw_index
from sweep.store import Grid
from sweep.studies.shock import BROKEN, FRAGILE, search_points
from sweep.studies.shock_search import bisect, directions, kick_steps
from tests._configs import tiny_sweep
from tests._contract import Case, StoreContract

#: the linear check: no law, no coupling (ke = ce = 0), no friction (c1 = c2 = 0), all the energy
#: on pendulum 2 (P0 = -1): s = 1 from t = 0, and the energies E11, E22 stay put (to the
#: cubic gravity term: swings of a few 0.01 rad make it far smaller than the bisection's
#: tolerance), so a kick at t_k is fatal exactly when it brings s = (E22 - E11) / E below
#: s_hold at once
LINEAR = """\
[model]
kind = "full"
magnets = "small"

[model.params]
ke = 0.0
ce = 0.0
c1 = 0.0
c2 = 0.0

[control]
law = "none"

[integrator]
dt = 1e-3
t_end = 1.0

[grid]
E0 = [0.01, 0.02]
P0 = [-1.0]
Delta0 = [0.0, 1.0]

[shock]
at = 0.5
max = 0.01
min = 1e-4
directions = 24
bisections = 10
"""

#: the tiny sweep with a small, fast search (4 directions, 5 bisections)
SHOCK = """
[shock]
at = "t_reach + 0.5"
max = 6.0
directions = 4
bisections = 5
"""


def _cfg(text: str, **sets):
    data = tomllib.loads(text)
    for key, value in sets.items():
        section, name = key.split(".")
        data.setdefault(section, {})[name] = value
    return config_from_dict(data)


def _all_points(cfg):
    grid = Grid.from_config(cfg)
    chunks = list(grid.chunk_ids())
    pts = [grid.points(c) for c in chunks]
    points = {k: np.concatenate([p[k] for p in pts]) for k in pts[0]}
    index = np.concatenate([draw_index(grid, c) for c in chunks])
    return grid, points, index


# -- the kick in the kernels ------------------------------------------------------------------


def test_the_envelope_kick_moves_the_reconstructed_angles_by_the_kick(small):
    """Every model's kick changes the angles and velocities it reports by du (energy
    coordinates), at any time: the full model exactly, the envelope through exp(i Omega t)."""
    y = np.array([0.05, -0.2, -0.03, 0.4])
    du = np.array([0.01, -0.02, 0.03, 0.015])
    t = 1.2345
    dx = du / np.array([small.Omega, 1.0, small.Omega, 1.0])
    full = np.asarray(K.FULL.kick(t, y, du, small))
    np.testing.assert_allclose(full, y + dx, rtol=1e-14)
    zero = np.zeros(1)
    w = K.ENVELOPE.from_angles(y, small)  # the envelope of y at t = 0, turned to time t
    c, s = np.cos(small.Omega * t), np.sin(small.Omega * t)
    w = np.stack(
        [w[0] * c - w[1] * s, w[0] * s + w[1] * c, w[2] * c - w[3] * s, w[2] * s + w[3] * c]
    )
    before = K.ENVELOPE.series(np.full(1, t), np.asarray(w)[:, None], small, zero, zero)
    after = K.ENVELOPE.series(
        np.full(1, t), np.asarray(K.ENVELOPE.kick(t, w, du, small))[:, None], small, zero, zero
    )
    np.testing.assert_allclose([before[k][0] for k in K.ANGLES], y, atol=1e-12)
    np.testing.assert_allclose(
        [after[k][0] - before[k][0] for k in K.ANGLES], dx, rtol=1e-9, atol=1e-12
    )


def test_a_kick_past_the_horizon_or_of_nothing_changes_no_bit(tiny):
    cfg, _, points, index, _ = tiny
    n = len(points["E0"])
    plain = evaluate_points(cfg, points, index=index, pad_to=WIDTH)
    late = evaluate_points(
        cfg, points, index=index, pad_to=WIDTH, kick=K.Kick(np.full(n, 10**6), np.ones((4, n)))
    )
    for k in plain:
        np.testing.assert_array_equal(plain[k], late[k], err_msg=k)


def test_the_realistic_loop_takes_the_same_kick(small):
    """A kick in the realistic step (an observer that assumes the plant's own rig: the
    realistic code path) gives the ideal step's verdicts and times."""
    spec = K.Spec(K.FULL, K.Controller("feedback_decay"), dt=1e-3, t_end=2.5)
    B = 16
    rng = np.random.default_rng(3)
    y0 = K.FULL.from_epd(np.full(B, 20.0), np.zeros(B), rng.uniform(0, 6.28, B), small)
    du = np.sqrt(2 * rng.uniform(0.0, 2.0, B)) * directions(1, np.arange(B), 1)[:, :, 0]
    inputs = K.Inputs(small, {"i0": 0.35, "eta": 1.0}, None, K.Kick(np.full(B, 1500), du))
    ideal = K.integrate_metrics(spec, y0, inputs)
    real = K.integrate_metrics(spec, y0, inputs, loop=K.Loop(observer=small))
    plain = K.integrate_metrics(spec, y0, inputs._replace(kick=K.Kick(np.full(B, 1500), 0 * du)))
    np.testing.assert_array_equal(real["success"], ideal["success"])
    np.testing.assert_allclose(real["t_stop"], ideal["t_stop"])
    assert (ideal["success"] != plain["success"]).any()  # the kicks matter


# -- the linear check -------------------------------------------------------------------------


def _closed_form(z, u, h):
    """The smallest magnitude m (energy) with s(z + sqrt(m) u) < h, per direction: the first
    positive root q of (1 - h) |z2 + q u2|^2 - (1 + h) |z1 + q u1|^2 (energy coordinates),
    m = q^2; inf where the quadratic stays positive."""
    z1, z2 = z[:2, :, None], z[2:, :, None]
    u1, u2 = u[:2], u[2:]
    A = (1 - h) * (u2 * u2).sum(0) - (1 + h) * (u1 * u1).sum(0)
    B = 2 * ((1 - h) * (z2 * u2).sum(0) - (1 + h) * (z1 * u1).sum(0))
    C = (1 - h) * (z2 * z2).sum(0) - (1 + h) * (z1 * z1).sum(0)
    disc = B * B - 4 * A * C
    with np.errstate(invalid="ignore", divide="ignore"):
        roots = np.stack([(-B - np.sqrt(disc)) / (2 * A), (-B + np.sqrt(disc)) / (2 * A)])
    roots = np.where((disc >= 0) & (roots > 0), roots, np.inf)
    return roots.min(0) ** 2


def test_linear_check_the_search_finds_the_closed_form_within_its_tolerance(small):
    cfg = _cfg(LINEAR)
    sh = cfg.shock
    _, points, index = _all_points(cfg)
    n = len(points["E0"])
    base = evaluate_points(cfg, points, index=index)
    assert base["success"].all() and (base["t_reach"] == 0).all()
    step = kick_steps(cfg, base["t_reach"])
    assert (step == 500).all()
    units = directions(sh.seed, index, sh.directions, sh.norm)
    br = bisect(cfg, points, index, step, units, live=np.ones(n, bool))
    # the unkicked state at t_k, each point's own (an independent integration)
    p = K.model_params(K.PRESETS["small"]._replace(ke=0.0, ce=0.0, c1=0.0, c2=0.0), 1e-3)
    spec = K.Spec(K.FULL, K.Controller("none"), dt=1e-3, t_end=0.5)
    z = []
    for i in range(n):
        y0 = K.FULL.from_epd(points["E0"][i], points["P0"][i], points["Delta0"][i], p)
        y = K.integrate_trajectory(spec, y0, K.Inputs(p), save=K.SaveAt(0.5)).y[-1]
        z.append(y * np.array([p.Omega, 1.0, p.Omega, 1.0]))
    want = _closed_form(np.stack(z, 1), units, cfg.success.s_hold)
    broken = want <= sh.max
    assert broken.any() and (~broken).any()  # both kinds of direction are checked
    assert (want > sh.min).all()
    np.testing.assert_array_equal(br.broken, broken)
    assert (br.lo[broken] <= want[broken] * (1 + 1e-9)).all()
    assert (br.hi[broken] >= want[broken] * (1 - 1e-9)).all()
    assert (br.hi[broken] <= br.lo[broken] * sh.ratio * (1 + 1e-12)).all()
    assert sh.ratio < 1.005
    # the minimum over every direction: E (1 - s_hold) / 2 (the optimal kick), never below it
    E = points["E0"]
    m_min = np.nanmin(np.where(br.broken, br.hi, np.nan), axis=1)
    assert (m_min >= E * (1 - cfg.success.s_hold) / 2 * (1 - 1e-9)).all()


# -- the search's own properties --------------------------------------------------------------


#: the lanes of every in-process batch of the tiny search (8 points x 4 directions), so the
#: tests share one compiled program
WIDTH = 32


@pytest.fixture(scope="module")
def tiny():
    cfg = _cfg(tiny_sweep(extra=SHOCK))
    grid, points, index = _all_points(cfg)
    return cfg, grid, points, index, search_points(cfg, points, index, pad_to=WIDTH // 4)


def test_directions_are_keyed_by_the_point_alone():
    index = np.array([5, 17, 2, 40000], np.uint32)
    whole = directions(7, index, 10)
    np.testing.assert_allclose(0.5 * (whole**2).sum(0), 1.0, rtol=1e-14)
    parts = np.concatenate([directions(7, index[:1], 10), directions(7, index[1:], 10)], axis=1)
    np.testing.assert_array_equal(parts, whole)
    np.testing.assert_array_equal(directions(7, index, 4), whole[:, :, :4])
    v = directions(7, index, 10, "velocity")
    assert (v[0] == 0).all() and (v[2] == 0).all()
    assert not np.array_equal(directions(8, index, 10), whole)


def test_the_search_is_the_same_in_any_chunking(tiny):
    cfg, _, points, index, whole = tiny
    assert (whole["values"]["shock_status"] == BROKEN).sum() >= 2
    halves = [np.arange(0, 3), np.arange(3, len(index))]
    parts = [
        search_points(cfg, {k: v[h] for k, v in points.items()}, index[h], pad_to=WIDTH // 4)
        for h in halves
    ]
    for k, v in whole["values"].items():
        np.testing.assert_array_equal(np.concatenate([p["values"][k] for p in parts]), v, k)


def test_just_below_the_reported_shock_survives_and_just_above_fails(tiny):
    cfg, _, points, index, found = tiny
    v = found["values"]
    sel = np.flatnonzero(v["shock_status"] == BROKEN)
    u = np.stack([v[name][sel] for name in FRAGILE])
    step = np.rint(v["t_kick"][sel] / cfg.model_dt).astype(int)
    pts = {k: a[sel] for k, a in points.items()}
    ratio = cfg.shock.ratio
    assert (v["shock_min"][sel] <= v["shock_survived"][sel] * ratio * (1 + 1e-12)).all()
    for name, want in (("shock_survived", 1), ("shock_min", 0)):
        kick = K.Kick(step, np.sqrt(v[name][sel]) * u)
        out = evaluate_points(cfg, pts, index=index[sel], kick=kick, pad_to=WIDTH)
        assert (out["success"] == want).all(), name


def test_more_directions_never_give_a_larger_minimum(tiny):
    cfg, _, points, index, few = tiny
    more = search_points(cfg.model_copy(update={"shock": cfg.shock.model_copy(
        update={"directions": 8})}), points, index, pad_to=WIDTH // 8)  # fmt: skip
    a, b = few["values"]["shock_min"], more["values"]["shock_min"]
    ok = np.isfinite(a)
    assert ok.any() and (b[ok] <= a[ok]).all()
    assert np.isfinite(b[ok]).all()


# -- composition ------------------------------------------------------------------------------


def test_it_runs_with_the_averaged_model_and_per_sampled_rig():
    """The averaged model (envelope form) with sampled rigs: a search per rig (the full
    model's nominal search is the tiny fixture's)."""
    extra = SHOCK + '\n[uncertainty]\nsamples = 3\nseed = 4\n[uncertainty.params]\n' \
        'a = {dist = "uniform", rel = 0.05}\n'  # fmt: skip
    for kind in ("averaged",):
        cfg = _cfg(tiny_sweep(kind=kind, extra=extra))
        _, points, index = _all_points(cfg)
        half = slice(0, 4)
        v = search_points(cfg, {k: a[half] for k, a in points.items()}, index[half])["values"]
        assert v["shock_status"].shape == (4, 3), kind
        assert (v["shock_status"] == BROKEN).any(), kind
        m = v["shock_min"][v["shock_status"] == BROKEN]
        assert (np.isfinite(m) & (m > 0) & (m <= cfg.shock.max)).all(), kind


# -- the store --------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("shock")
    (d / "shock.toml").write_text(tiny_sweep(extra=SHOCK))
    return d


@pytest.fixture(scope="module")
def reference(work, client) -> Path:
    """The tiny search's store, run on the module's two workers."""
    from sweep.config import load_config
    from sweep.studies.shock import run_shock

    store = work / "reference.zarr"
    report = run_shock(load_config(work / "shock.toml"), store, client=client, quiet=True)
    assert report.chunks_computed == 4
    return store


def test_the_store_is_the_search_of_the_whole_grid_in_one_batch(reference, tiny):
    """Two workers, four chunks: the same values as the in-process search of every point."""
    _, grid, _, _, found = tiny
    ds = xr.open_zarr(reference, mask_and_scale=False)  # as stored: -1 is a direction's fill
    assert ds.attrs["product"] == "shock" and ds.attrs["shock_directions"] == 4
    for k, v in found["values"].items():
        stored = [ds[k].values[grid.region(c)].reshape(-1) for c in grid.chunk_ids()]
        np.testing.assert_array_equal(np.concatenate(stored), v, err_msg=k)


class TestShockContract(StoreContract):
    """The store contract (tests/_contract.py) for a shock store."""

    @pytest.fixture
    def case(self, work, reference) -> Case:
        return Case(work, ("shock", "shock.toml"), reference, 4, damaged="shock_min")

    def check_resume(self, case, stdout, committed):
        assert f"({committed} already done)" in stdout, stdout
        assert "shock outcomes" in stdout and "shock_min" in stdout, stdout  # the summary


def test_the_map_is_the_median_of_the_searched_points_and_renders(reference, tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    from sweep.views.shock import shock_map, shock_map_figure

    ds = xr.open_zarr(reference)
    m = shock_map(ds, "E0", "Delta0")
    st = ds.shock_status.values
    want = np.where((st == 0) | (st == 1) | (st == 4), ds.shock_min.values, np.nan)
    with warnings.catch_warnings():  # a cell without searched points is NaN
        warnings.simplefilter("ignore", RuntimeWarning)
        want = np.nanmedian(want, axis=(1, 3, 4)).T
    np.testing.assert_allclose(m.values, want, equal_nan=True)
    out = tmp_path / "map.png"
    shock_map_figure(ds, "E0", "Delta0").savefig(out)
    assert out.stat().st_size > 10_000


def test_bad_shock_settings_are_one_line_errors_naming_the_key():
    from sweep.config import ConfigError

    base = {"grid": {"E0": [10.0], "P0": [0.0], "Delta0": [0.0]}}
    for shock, words in (
        ({"nrom": "energy"}, ("shock.nrom", "did you mean shock.norm", "allowed: at, norm")),
        ({"at": "later"}, ("shock.at = 'later'", '"t_reach + X"')),
        ({"at": -1.0}, ("shock.at = -1.0", "> 0 s")),
        ({"min": 5.0, "max": 1.0}, ("shock.min = 5.0", "below shock.max = 1.0")),
        ({"norm": "kinetic"}, ("shock.norm", "energy", "velocity")),
    ):
        with pytest.raises(ConfigError) as err:
            config_from_dict({**base, "shock": shock})
        msg = str(err.value)
        assert "\n" not in msg and all(w in msg for w in words), msg
