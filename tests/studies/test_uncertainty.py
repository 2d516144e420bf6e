"""Parameter uncertainty ([uncertainty], sweep.engine.lanes): the counter-based draws, the Wilson
interval, zero spread against the nominal sweep value for value, the nominal-observer
semantics, the store schema, `sweep status` and `sweep plot`, and determinism over chunks,
workers, a kill and resume, and seeds."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
from scipy.stats import binom

import kernels as K
from sweep.config import ConfigError, config_from_dict, load_config
from sweep.engine.batch import evaluate_points
from sweep.engine.execute import run_sweep
from sweep.engine.lanes import (
    AGGREGATES,
    aggregate,
    draw_index,
    sample_field,
    standard_draws,
    wilson,
)
from sweep.engine.status import status_text
from sweep.store import Grid
from tests._cli import sweep as sweep_cli
from tests._contract import Case, StoreContract

REPO = Path(__file__).resolve().parents[2]

# -- the generator ----------------------------------------------------------------------------

#: Random123 kat_vectors, "philox4x32 10" lines: counter words, key words, output words
KAT = [
    ((0, 0, 0, 0), (0, 0), (0x6627E8D5, 0xE169C58D, 0xBC57AC4C, 0x9B00DBD8)),
    ((0xFFFFFFFF,) * 4, (0xFFFFFFFF,) * 2, (0x408F276D, 0x41C83B0E, 0xA20BC7C6, 0x6D5451FD)),
    (
        (0x243F6A88, 0x85A308D3, 0x13198A2E, 0x03707344),
        (0xA4093822, 0x299F31D0),
        (0xD16CFE09, 0x94FDCCEB, 0x5001E420, 0x24126EA1),
    ),
]


@pytest.mark.parametrize("ctr,key,out", KAT)
def test_philox_matches_the_random123_known_answers_in_numpy_and_jax(ctr, key, out):
    import jax.numpy as jnp

    assert tuple(int(w) for w in K.philox4x32(ctr, key, np)) == out
    assert tuple(int(w) for w in K.philox4x32(ctr, key, jnp)) == out


def test_numpy_and_jax_draw_the_same_bits_and_uniforms():
    import jax.numpy as jnp

    from kernels._philox import uniform53

    rng = np.random.default_rng(0)
    c = [rng.integers(0, 2**32, 1000, dtype=np.uint64).astype(np.uint32) for _ in range(4)]
    a = K.philox4x32(c, (7, 9), np)
    b = K.philox4x32(tuple(jnp.asarray(x) for x in c), (7, 9), jnp)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, np.asarray(y))
    np.testing.assert_array_equal(uniform53(a[0], a[1], np), np.asarray(uniform53(b[0], b[1], jnp)))


def test_draws_are_a_function_of_their_keys_only():
    """The same (seed, index, sample) give the same draw in any order and any batch; another
    seed, index, sample or stream gives another one."""
    index = np.repeat(np.arange(50, dtype=np.uint32), 8)
    sample = np.tile(np.arange(8, dtype=np.uint32), 50)
    whole = standard_draws(3, index, sample, K.STREAM_RIG + 6, "normal")
    perm = np.random.default_rng(1).permutation(index.size)
    parts = np.empty_like(whole)
    for chunk in np.array_split(perm, 7):
        parts[chunk] = standard_draws(3, index[chunk], sample[chunk], K.STREAM_RIG + 6, "normal")
    np.testing.assert_array_equal(whole, parts)
    for other in (
        standard_draws(4, index, sample, K.STREAM_RIG + 6, "normal"),
        standard_draws(3, index + 1, sample, K.STREAM_RIG + 6, "normal"),
        standard_draws(3, index, sample + 1, K.STREAM_RIG + 6, "normal"),
        standard_draws(3, index, sample, K.STREAM_RIG + 5, "normal"),
    ):
        assert np.mean(other == whole) < 0.01


def test_draws_have_their_distributions_and_truncation_keeps_values_positive():
    n = 200_000
    index = np.arange(n, dtype=np.uint32)
    sample = np.zeros(n, np.uint32)
    z = standard_draws(1, index, sample, K.STREAM_RIG, "normal")
    u = standard_draws(1, index, sample, K.STREAM_RIG, "uniform")
    assert abs(z.mean()) < 0.01 and abs(z.std() - 1) < 0.01
    assert abs(np.mean(z < -1.0) - 0.158655) < 0.004  # Phi(-1)
    assert u.min() >= -1.0 and u.max() < 1.0 and abs(u.mean()) < 0.01
    assert abs(u.var() - 1 / 3) < 0.005
    from sweep.config import Spread

    spread = Spread(dist="normal", rel=1.0)  # 16 % of the first draws are <= 0
    v = sample_field(1, 5, spread, 4e-3, 1.0, index, sample)
    assert v.min() > 0
    first = 4e-3 * (1 + standard_draws(1, index, sample, K.STREAM_RIG + 5, "normal"))
    kept = first > 0
    np.testing.assert_array_equal(v[kept], first[kept])  # accepted draws are the first ones


# -- the Wilson interval ------------------------------------------------------------------------


def test_wilson_interval_has_its_nominal_coverage_on_bernoulli_trials_of_known_p():
    """Coverage of the 95 % interval of 64 Bernoulli(p) trials, exactly (binomial pmf) over p
    and by simulation at a few known p, computed by the same aggregate() the sweeps use."""
    n = 64
    k = np.arange(n + 1)
    lo, hi = wilson(k, n)
    ps = np.linspace(0.02, 0.98, 97)
    exact = np.array([binom.pmf(k, n, p)[(lo <= p) & (p <= hi)].sum() for p in ps])
    assert 0.945 <= exact.mean() <= 0.955
    assert exact.min() >= 0.92  # Wilson's known dips stay close to 95 %
    rng = np.random.default_rng(2024)
    reps = 20_000
    for p in (0.05, 0.3, 0.5, 0.8):
        trials = (rng.random((reps, n)) < p).astype(np.uint8)  # the success labels
        nan = np.full(trials.shape, np.nan)
        agg = aggregate({"success": trials, "t_reach": nan, "coil_energy": nan})
        np.testing.assert_array_equal(agg["success_prob"], trials.mean(axis=1))
        covered = (agg["success_lo"] <= p) & (p <= agg["success_hi"])
        want = binom.pmf(k, n, p)[(lo <= p) & (p <= hi)].sum()
        assert abs(covered.mean() - want) < 0.01, (p, covered.mean(), want)
        assert 0.93 <= covered.mean() <= 0.97
    # the check can fail: a 68 % interval (z = 1) is far from covering 95 %
    lo1, hi1 = wilson(k, n, z=1.0)
    wrong = np.array([binom.pmf(k, n, p)[(lo1 <= p) & (p <= hi1)].sum() for p in ps])
    assert wrong.mean() < 0.75


def test_aggregates_of_equal_samples_are_those_values_exactly():
    t = np.full((3, 64), 0.1)  # 64 x 0.1 does not sum to 6.4 exactly
    t[2] = np.nan
    e = np.full((3, 64), 1.0 / 3.0)
    s = np.ones((3, 64), np.uint8)
    agg = aggregate({"success": s, "t_reach": t, "coil_energy": e})
    np.testing.assert_array_equal(agg["t_reach_mean"][:2], [0.1, 0.1])
    np.testing.assert_array_equal(agg["t_reach_std"][:2], [0.0, 0.0])
    assert np.isnan(agg["t_reach_mean"][2]) and np.isnan(agg["t_reach_std"][2])
    np.testing.assert_array_equal(agg["coil_energy_mean"], np.full(3, 1.0 / 3.0))


# -- zero spread and the observer --------------------------------------------------------------

BASE = {
    "control": {"law": "feedback_decay"},
    "integrator": {"t_end": 4.0},
}


def _points(n=12, seed=3):
    rng = np.random.default_rng(seed)
    return {
        "E0": rng.uniform(8, 35, n),
        "P0": rng.uniform(-0.7, 0.8, n),
        "Delta0": rng.uniform(0, 2 * np.pi, n),
        "i0": np.full(n, 0.35),
        "eta": np.full(n, 0.2),
    }


def _cfg(**sections):
    data = {k: dict(v) for k, v in BASE.items()}
    for k, v in sections.items():
        data[k] = {**data.get(k, {}), **v}
    return config_from_dict(data)


def _assert_same(a: dict, b: dict, names=None):
    for k in names or b:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k, strict=True)


@pytest.mark.parametrize("kind", ["full", "averaged"])
def test_zero_spread_reproduces_the_nominal_sweep_value_for_value(kind):
    """A spread of 0 in the table (nothing is sampled) and a swept spread at 0 (every lane
    carries its own, equal, rig) both give, in every sample, the nominal metrics bit for
    bit, and aggregates equal to them."""
    pts = _points()
    model = {"kind": kind}
    nominal = evaluate_points(_cfg(model=model), pts)
    spreads = {"J": {"dist": "uniform", "rel": 0.0}, "ke": {"dist": "normal", "rel": 0.0}}
    table = _cfg(model=model, uncertainty={"samples": 4, "params": spreads})
    swept = _cfg(
        model=model,
        uncertainty={"samples": 4, "params": {**spreads, "a": {"dist": "normal", "abs": 2e-4}}},
    )
    out_table = evaluate_points(table, pts)
    pts_swept = {**pts, "J_rel": np.zeros(12), "ke_rel": np.zeros(12), "a_abs": np.zeros(12)}
    out_swept = evaluate_points(swept, pts_swept)
    for out in (out_table, out_swept):
        for name in nominal:
            for k in range(4):
                np.testing.assert_array_equal(out[name][:, k], nominal[name], err_msg=name)
        np.testing.assert_array_equal(out["success_prob"], nominal["success"].astype(float))
        np.testing.assert_array_equal(out["coil_energy_mean"], nominal["coil_energy"])
        np.testing.assert_array_equal(out["t_reach_mean"], nominal["t_reach"])
        reached = np.isfinite(nominal["t_reach"])
        assert reached.sum() >= 4
        np.testing.assert_array_equal(out["t_reach_std"][reached], 0.0)
    # and a spread that is not 0 does change the rigs
    moved = evaluate_points(swept, {**pts_swept, "J_rel": np.full(12, 0.1)})
    assert not np.array_equal(moved["coil_energy"], out_swept["coil_energy"])


def test_the_nominal_controller_differs_from_one_that_knows_the_rig():
    pts = _points()
    spreads = {"J": {"dist": "normal", "rel": 0.15}, "a": {"dist": "normal", "rel": 0.15}}
    nom = evaluate_points(_cfg(uncertainty={"samples": 6, "params": spreads}), pts)
    true = evaluate_points(
        _cfg(uncertainty={"samples": 6, "params": spreads, "controller": "true"}), pts
    )
    assert not np.array_equal(nom["coil_energy"], true["coil_energy"])
    # controller = "true": every lane is simply its sampled rig, integrated as a nominal one
    from sweep.engine.batch import Problem, thresholds
    from sweep.engine.lanes import sampled_rig

    cfg = _cfg(uncertainty={"samples": 6, "params": spreads, "controller": "true"})
    prob = Problem.from_config(cfg)
    index = np.repeat(np.arange(12, dtype=np.uint32), 6)
    sample = np.tile(np.arange(6, dtype=np.uint32), 12)
    lanes = {k: np.repeat(v, 6) for k, v in pts.items()}
    rig = sampled_rig(cfg, K.PRESETS["small"], lanes, index, sample)
    p = K.model_params(rig, 1e-3)
    y0 = K.FULL.from_epd(lanes["E0"], lanes["P0"], lanes["Delta0"], p)
    direct = K.integrate_metrics(
        K.Spec(K.FULL, prob.controller, dt=1e-3, t_end=4.0, metrics=prob.metrics), y0,
        K.Inputs(p, {"i0": 0.35, "eta": 0.2}, thresholds(cfg)),
    )  # fmt: skip
    for name in ("t_reach", "coil_energy", "success", "P_end"):
        np.testing.assert_array_equal(true[name].reshape(-1), direct[name], err_msg=name)


def test_the_nominal_observer_reads_the_nominal_rig(small):
    """The full model's initial state is the nominal map (15); the envelope form's observer
    is the fast-phase average of the energy matrix (9) that the nominal Omega gives from the
    plant's angles and velocities."""
    import jax.numpy as jnp

    plant = K.model_params(K.PRESETS["small"]._replace(J=K.PRESETS["small"].J * 1.21), 1e-3)
    E, P, D = jnp.asarray(20.0), jnp.asarray(0.3), jnp.asarray(2.0)
    np.testing.assert_array_equal(
        K.FULL.from_epd_by(E, P, D, plant, small), K.FULL.from_epd(E, P, D, small)
    )
    w = K.ENVELOPE.from_epd_by(E, P, D, plant, small)
    x0 = K.state_from_epd(E, P, D, 0.0, small.Omega)  # what the experimenter sets
    np.testing.assert_allclose(w, K.envelope_from_state(x0, plant.Omega), rtol=1e-13)
    # over one carrier period the instantaneous E, P, Q with the nominal Omega average to
    # observe_by's values (linear carrier: exact up to the quadrature)
    W = float(plant.Omega)
    t = np.linspace(0, 2 * np.pi / W, 2001)[:-1]
    series = K.ENVELOPE.series(jnp.asarray(t), jnp.broadcast_to(w[:, None], (4, t.size)), plant,
                               0 * t, 0 * t)  # fmt: skip
    x = jnp.stack([series[k] for k in ("phi1", "v1", "phi2", "v2")])
    m = K.energy_matrix(*x, small.Omega)
    avg = K.EnergyMatrix(*(jnp.mean(v) for v in m))
    E_avg, P_avg, Q_avg = K.epq_from_energy_matrix(avg)
    E_obs, P_obs, Q_obs = K.ENVELOPE.observe_by(w, plant, small)
    np.testing.assert_allclose([E_obs, P_obs, Q_obs], [E_avg, P_avg, Q_avg], rtol=1e-10)
    assert abs(float(E_obs) / float(K.ENVELOPE.observe(w, plant)[0]) - 1) > 0.05  # it matters


# -- refusals -----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "data,key",
    [
        ({"uncertainty": {"params": {"Jx": {"dist": "normal", "rel": 0.1}}}}, "params.Jx"),
        ({"uncertainty": {"params": {"J": {"dist": "beta", "rel": 0.1}}}}, "params.J.dist"),
        ({"uncertainty": {"params": {"J": {"dist": "normal"}}}}, "uncertainty.params.J"),
        ({"uncertainty": {"params": {"J": {"dist": "uniform", "rel": 1.2}}}}, "params.J"),
        ({"uncertainty": {"params": {"J": {"dist": "normal", "rel": 0.1, "abs": 1}}}}, "params.J"),
        ({"uncertainty": {"params": {"a": {"dist": "uniform", "abs": 0.01}}}}, "params.a"),
        ({"uncertainty": {"samples": 0}}, "uncertainty.samples"),
        ({"uncertainty": {"seed": -1}}, "uncertainty.seed"),
        ({"uncertainty": {"controller": "oracle"}}, "uncertainty.controller"),
        ({"grid": {"J_rel": [0.0, 0.1]}}, "grid.J_rel"),
        ({"model": {"kind": "multifidelity"}, "uncertainty": {}}, "uncertainty"),
        ({"model": {"kind": "multifidelity"}, "realism": {"i_max": 0.5}}, "realism"),
        (
            {
                "grid": {"J_abs": [0.0, 1e-5]},
                "uncertainty": {"params": {"J": {"dist": "normal", "rel": 0.1}}},
            },
            "grid.J_abs",
        ),
        (
            {
                "grid": {"ke_rel": [0.1, 1.5]},
                "uncertainty": {"params": {"ke": {"dist": "normal", "rel": 0.1}}},
            },
            "grid.ke_rel",
        ),
    ],
)
def test_bad_uncertainty_is_refused_naming_the_key(data, key):
    with pytest.raises(ConfigError) as err:
        config_from_dict(data)
    msg = str(err.value)
    assert key in msg and "\n" not in msg, msg


# -- sweeps: store, status, plot, determinism -----------------------------------------------------

CONFIG = """\
[control]
law = "feedback_decay"

[integrator]
t_end = 3.0

[grid]
E0 = [10.0, 25.0]
P0 = [-0.5, 0.5]
Delta0 = {start = 0.0, stop = 6.283185307179586, num = 4, endpoint = false}
i0 = [0.35]
eta = [0.2]
ke_rel = [0.0, 0.3]

[uncertainty]
samples = 6
seed = 11
keep_samples = true

[uncertainty.params]
J = {dist = "uniform", rel = 0.1}
ke = {dist = "normal", rel = 0.2}
a = {dist = "normal", abs = 1e-4}

[run]
chunk_points = 4
"""
N_POINTS = 2 * 2 * 4 * 2
N_CHUNKS = N_POINTS // 4


def _data(store: Path) -> dict[str, np.ndarray]:
    ds = xr.open_zarr(store, mask_and_scale=False)
    return {v: ds[v].values for v in ds.data_vars}


def _assert_same_store(a: Path, b: Path) -> None:
    da, db = _data(a), _data(b)
    assert set(da) == set(db)
    for v in da:
        np.testing.assert_array_equal(da[v], db[v], err_msg=v, strict=True)


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("uncertainty")
    (d / "unc.toml").write_text(CONFIG)
    return d


@pytest.fixture(scope="module")
def reference(work) -> Path:
    store = work / "reference.zarr"
    report = run_sweep(load_config(work / "unc.toml"), store, workers=2, quiet=True)
    assert report.chunks_computed == N_CHUNKS
    return store


def test_store_holds_the_aggregates_with_cf_attributes_and_the_samples(reference):
    ds = xr.open_zarr(reference)
    assert ds.attrs["samples"] == 6 and ds.attrs["seed"] == "11"
    assert "6 samples per point" in ds.attrs["uncertainty"]
    for v in AGGREGATES:
        assert ds[v.name].dims == ("E0", "P0", "Delta0", "i0", "eta", "ke_rel")
        assert ds[v.name].attrs["units"] == v.units and ds[v.name].attrs["long_name"]
    assert ds.success_prob.attrs["ancillary_variables"] == "success_lo success_hi"
    assert list(ds.success_prob.attrs["valid_range"]) == [0.0, 1.0]
    assert ds.t_reach_mean.attrs["units"] == "s" and ds.coil_energy_mean.attrs["units"] == "J"
    assert ds.success.dims[-1] == "sample" and ds.sizes["sample"] == 6
    assert ds.success.encoding["chunks"][-1] == 6 and ds.ke_rel.attrs["units"] == "1"
    # success declares its fill value (255): xarray decodes it as float32, so mean in float64
    np.testing.assert_array_equal(ds.success_prob, ds.success.astype(np.float64).mean("sample"))
    lo, hi = wilson(ds.success.sum("sample").values, 6)
    np.testing.assert_array_equal(ds.success_lo.values, lo)
    np.testing.assert_array_equal(ds.success_hi.values, hi)
    assert np.all(ds.success_lo <= ds.success_prob) and np.all(ds.success_prob <= ds.success_hi)
    reached = np.isfinite(ds.t_reach.values)
    t = np.where(reached, ds.t_reach.values, 0.0)
    m = t.sum(-1) / np.maximum(reached.sum(-1), 1)
    np.testing.assert_allclose(ds.t_reach_mean.values[reached.any(-1)], m[reached.any(-1)])
    # the spread sweep shares its rigs' standard draws: ke_rel = 0 has no ke spread at all
    assert 0 < float(ds.success_prob.mean()) < 1


def test_status_and_plot_show_the_success_probability(reference, work):
    text = status_text(reference)
    assert "6 samples per point, seed 11" in text
    assert re.search(r"success_prob     \d+\.\d % mean over done points \(6 sampled rigs", text)
    assert "success_prob by (i0, eta), mean % of done points" in text
    mean = 100 * float(xr.open_zarr(reference).success_prob.mean())
    assert f"{mean:.1f}" in text.split("success_prob     ")[1].split("%")[0]
    assert "t_reach_mean" in text and "coil_energy_mean" in text
    png = work / "prob.png"
    r = sweep_cli(
        "plot", reference, "--var", "success_prob", "--x", "ke_rel", "--y", "none", "-o", png,
        cwd=work,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000
    from sweep.store import open_store
    from sweep.views.maps import basin_map

    m = basin_map(open_store(reference), x="ke_rel", y="none", var="success_prob")
    assert m.y is None and m.band is not None
    lo, hi = (b.values for b in m.band)
    assert np.all(lo <= m.data.values) and np.all(m.data.values <= hi)
    r = sweep_cli("plot", reference, cwd=work)  # the default variable: success_prob
    assert r.returncode == 0, r.stderr
    assert (work / "reference.success_prob.E0-P0.png").exists(), r.stdout


def test_the_store_records_why_its_rigs_failed_and_status_gives_cell_intervals(reference):
    """The reason shares (fail_*) are those of the kept per-sample metrics, one reason per
    failed rig; the gain table gives each cell's pooled Wilson interval (issue 26)."""
    from sweep.engine.reasons import REASONS, classify

    ds = xr.open_zarr(reference)
    per_sample = {v: ds[v].fillna(255).values for v in ("success", "held", "status")}
    per_sample["t_stop"] = ds.t_stop.values
    want = classify(per_sample, ds.attrs["t_end"], ds.attrs["dt"])
    total = sum(ds[f"fail_{r}"].values for r in REASONS)
    np.testing.assert_allclose(total, 1.0 - ds.success_prob.values, atol=1e-12)
    for r in REASONS:
        np.testing.assert_array_equal(ds[f"fail_{r}"].values, want[r].mean(-1), err_msg=r)
    text = status_text(reference)
    assert "failed, why      never reached" in text and "(of sampled rigs)" in text
    head = "success_prob by (i0, eta), mean % of done points [95 % Wilson interval, pooled"
    assert head in text
    row = text.split(head)[1].splitlines()[2]
    p = 100 * float(ds.success_prob.mean())
    lo, hi = wilson(round(p / 100 * N_POINTS * 6), N_POINTS * 6)
    assert row.split()[1:] == [f"{p:.1f}", f"[{100 * lo:.1f},", f"{100 * hi:.1f}]"], row


def test_other_chunks_and_one_worker_give_identical_stores_and_another_seed_differs(
    work, reference
):
    one = work / "one_worker.zarr"
    r = sweep_cli("run", "unc.toml", "-o", one, "--workers", "1", "--set", "run.chunk_points=16",
             "-q", cwd=work)  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert (
        xr.open_zarr(one).done.encoding["chunks"] != xr.open_zarr(reference).done.encoding["chunks"]
    )
    _assert_same_store(reference, one)
    other = work / "seed12.zarr"
    r = sweep_cli("run", "unc.toml", "-o", other, "--set", "uncertainty.seed=12", "-q", cwd=work)
    assert r.returncode == 0, r.stderr
    a, b = _data(reference), _data(other)
    assert not np.array_equal(a["coil_energy"], b["coil_energy"])
    assert np.mean(a["coil_energy"] == b["coil_energy"]) < 0.5


class TestUncertainContract(StoreContract):
    """The store contract (tests/_contract.py) for an uncertain sweep, damaging a per-sample
    metric (a 7-dimensional block: grid + sample): what is not computed reads as missing in
    the aggregates and in the per-sample metrics."""

    @pytest.fixture
    def case(self, work, reference) -> Case:
        return Case(work, ("run", "unc.toml"), reference, N_CHUNKS, damaged="t_reach")

    def check_partial(self, case, store, committed):
        super().check_partial(case, store, committed)
        half = xr.open_zarr(store)
        not_done = half.done.values == 0
        assert np.isfinite(half.success_prob.values[~not_done]).all()
        # one worker: at most the chunk after the done ones was in progress
        if committed <= N_CHUNKS - 2:
            for v in ("success_prob", "success_lo", "t_reach_mean", "success", "status"):
                assert np.isnan(half[v].values[not_done]).any(), v

    def check_resume(self, case, stdout, committed):
        assert f"({committed} already done)" in stdout, stdout

    def test_the_damaged_block_is_a_per_sample_one(self, reference):
        from sweep.store import chunk_file
        from sweep.store.fencing import array_rank

        rank = array_rank(reference, "t_reach")
        f = chunk_file(reference, "t_reach", (1, 0, 0, 0, 0, 0), rank=rank)
        assert f.name.count(".") == 7 and f.is_file()  # grid + sample


def test_draw_index_ignores_the_study_dimensions():
    cfg = config_from_dict(tomllib.loads(CONFIG))
    grid = Grid.from_config(cfg)
    index = np.concatenate([draw_index(grid, c) for c in grid.chunk_ids()])
    points = [grid.points(c) for c in grid.chunk_ids()]
    ke = np.concatenate([p["ke_rel"] for p in points])
    # the same rigs at ke_rel = 0 and 0.3, and 16 distinct points
    assert set(index[ke == 0.0]) == set(index[ke == 0.3]) == set(range(16))


def test_certify_refine_and_compare_refuse_a_robustness_study(reference, work):
    """They recompute single points of one rig and read 0/1 labels: an uncertain store holds
    success probabilities, so each refuses it in one line naming the key (exit 2)."""
    before = _data(reference)
    for args in (
        ("certify", str(reference)),
        ("refine", str(reference), "--x", "E0", "--y", "P0"),
        ("compare", str(work / "unc.toml"), "-o", str(work / "cmp.zarr")),
    ):
        res = sweep_cli(*args, cwd=work)
        assert res.returncode == 2, (args, res.stderr)
        lines = res.stderr.strip().splitlines()
        assert len(lines) == 1 and "uncertainty" in lines[0] and args[0] in lines[0], res.stderr
    assert not (work / "cmp.zarr").exists()
    after = _data(reference)
    for v in before:
        np.testing.assert_array_equal(before[v], after[v], err_msg=v, strict=True)
