"""Basin stability by sampling (issue 24): the sampled share against a fine grid's answer
(each draw labelled by the fine label map's cell it falls in, so that the grid's mean is the
exact expectation), its 95 % Wilson interval's coverage, the standard error's 1/sqrt(n), the
same states for any chunking and worker count, Sobol' against random, and a store made by
`sweep.run` with its status and profile."""

from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest

import sweep
from sweep.cli import main
from sweep.config import ConfigError, SamplingSection, config_from_dict
from sweep.studies.sampling import shares
from tests._configs import small_sweep
from tests._contract import Case, StoreContract

TWO_PI = 2 * math.pi
#: the region: E0 x Delta0 at P0 = 0, the feedback_decay law at i0 = 0.35 A, eta = 0.2
REGION = {"E0": {"start": 8.0, "stop": 32.0}, "Delta0": {"start": 0.0, "stop": TWO_PI}}
#: the fine grid: cell centres of a 40 x 40 split of the region (not a power of 2: a Sobol'
#: net of 1024 points puts exactly one point in each cell of a 32 x 32 split)
FINE = 40


def _sampling(kind: str = "random", n: int = 256, seed: int = 0) -> SamplingSection:
    return SamplingSection(kind=kind, n=n, seed=seed, **REGION)


@pytest.fixture(scope="module")
def label_map():
    """The fine grid's labels (success) over the region, computed once: (FINE, FINE)."""
    from sweep.engine.batch import evaluate_points

    cfg = config_from_dict(tomllib.loads(small_sweep(grid={"i0": "[0.35]", "eta": "[0.2]"})))
    h_e, h_d = 24.0 / FINE, TWO_PI / FINE
    e = 8.0 + (np.arange(FINE) + 0.5) * h_e
    d = (np.arange(FINE) + 0.5) * h_d
    E, D = np.meshgrid(e, d, indexing="ij")
    n = E.size
    pts = {"E0": E.ravel(), "P0": np.zeros(n), "Delta0": D.ravel(), "i0": np.full(n, 0.35),
           "eta": np.full(n, 0.2)}  # fmt: skip
    labels = evaluate_points(cfg, pts)["success"].reshape(FINE, FINE) == 1
    assert 0.1 < labels.mean() < 0.9, labels.mean()  # a region with a boundary in it
    return labels


def _labels_of(s: SamplingSection, labels: np.ndarray) -> np.ndarray:
    st = s.states()
    i = np.minimum(((st["E0"] - 8.0) / (24.0 / FINE)).astype(int), FINE - 1)
    j = np.minimum((st["Delta0"] / (TWO_PI / FINE)).astype(int), FINE - 1)
    return labels[i, j]


def test_the_interval_covers_the_fine_grid_answer_in_90_of_100_seeds(label_map):
    truth = label_map.mean()
    covered = 0
    for seed in range(100):
        r = shares(_labels_of(_sampling(n=256, seed=seed), label_map)[None, :], 256)
        covered += bool(r["success_lo"][0] <= truth <= r["success_hi"][0])
    assert covered >= 90, covered


def test_the_standard_error_shrinks_as_one_over_sqrt_n(label_map):
    se, spread = {}, {}
    for n in (64, 1024):
        got = [shares(_labels_of(_sampling(n=n, seed=s), label_map)[None, :], n)
               for s in range(100)]  # fmt: skip
        se[n] = np.mean([g["success_se"][0] for g in got])
        spread[n] = np.std([g["success_prob"][0] for g in got])
    assert se[64] / se[1024] == pytest.approx(4.0, rel=0.1)  # bSTAB's sqrt(p (1 - p) / n)
    assert spread[64] / spread[1024] == pytest.approx(4.0, rel=0.3)  # the seeds' own spread
    assert se[1024] == pytest.approx(spread[1024], rel=0.3)  # the error is the true spread


def test_sobol_beats_random_at_n_1024_over_20_seeds(label_map):
    truth = label_map.mean()
    err = {
        kind: np.sqrt(np.mean([(_labels_of(_sampling(kind, 1024, s), label_map).mean() - truth)
                               ** 2 for s in range(20)]))
        for kind in ("random", "sobol")
    }  # fmt: skip
    assert err["sobol"] / err["random"] < 0.3, err  # measured 0.19


def test_the_draws_are_counter_based_and_checked():
    a, b = _sampling(n=64, seed=3).states(), _sampling(n=128, seed=3).states()
    for d in a:  # sample k is the same state whatever n is
        np.testing.assert_array_equal(a[d], b[d][:64])
    assert not np.array_equal(a["E0"], _sampling(n=64, seed=4).states()["E0"])
    s = _sampling("sobol", 64, 3).states()
    assert np.all((s["E0"] >= 8.0) & (s["E0"] < 32.0))
    with pytest.raises(ConfigError, match="power of 2"):
        config_from_dict({"sampling": {"kind": "sobol", "n": 100, **REGION}})
    with pytest.raises(ConfigError, match=r"grid\.E0 sweeps"):
        config_from_dict({"grid": {"E0": [8.0, 16.0]}, "sampling": REGION})
    with pytest.raises(ConfigError, match=r"run\.chunk_points <= 2048"):
        config_from_dict({"run": {"chunk_points": 4096}, "sampling": {"n": 2048, **REGION}})


#: a sampled sweep: 16 states of the region at i0 in {0, 0.35} A (2 grid points)
SAMPLED = small_sweep(
    grid={"E0": "[20.0]", "P0": "[0.0]", "Delta0": "[0.0]", "i0": "[0.0, 0.35]", "eta": "[0.2]"},
    chunk_points=1,
    extra="""
[sampling]
kind = "sobol"
n = 16
seed = 7
E0 = {start = 8.0, stop = 32.0}
Delta0 = {start = 0.0, stop = 6.283185307179586}
""",
)


@pytest.fixture(scope="module")
def sampled(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("sampled")
    store = tmp / "sampled.zarr"
    ds = sweep.run(SAMPLED, store, progress=False).load()
    return tmp, store, ds


def test_a_sampled_store_holds_states_shares_and_errors(sampled):
    _, _, ds = sampled
    cfg = ds.magpend.config
    st = cfg.sampling.states()
    assert ds.sizes["sample"] == 16 and ds.attrs["product"] == "sampled"
    assert ds.attrs["sampling_scramble_seed"] == "7"
    for d in ("E0", "Delta0"):  # the same states at every grid point
        np.testing.assert_array_equal(ds[f"sample_{d}"].values.reshape(-1, 16)[0], st[d])
        np.testing.assert_array_equal(ds[f"sample_{d}"].values.reshape(-1, 16)[1], st[d])
    ok = (ds.success == 1).mean("sample")
    np.testing.assert_array_equal(ds.success_prob.values, ok.values)
    se = np.sqrt(ok * (1 - ok) / 16)
    np.testing.assert_allclose(ds.success_se.values, se.values)
    assert np.all((ds.success_lo <= ds.success_prob) & (ds.success_prob <= ds.success_hi))
    r = ds.magpend.success_rate(over=["E0", "P0", "Delta0", "eta"])
    assert np.all(r.n == 16)
    np.testing.assert_allclose(r.rate.values, ds.success_prob.values.reshape(-1))


def test_the_same_states_and_values_for_any_chunking_batch_and_worker_count(sampled):
    from distributed import Client, LocalCluster

    _, _, ds = sampled
    kw = {"threads_per_worker": 1, "processes": False, "dashboard_address": "127.0.0.1:0"}
    with LocalCluster(n_workers=2, **kw) as cluster, Client(cluster) as client:
        other = sweep.run(SAMPLED, run__chunk_points=2, client=client, progress=False)
    from sweep.studies import sampling

    lanes, sampling.BATCH_LANES = sampling.BATCH_LANES, 5  # batches of 5, 5, 5 and 1 states
    try:
        narrow = sweep.run(SAMPLED, progress=False)
    finally:
        sampling.BATCH_LANES = lanes
    for name in ("success_prob", "success_se", "sample_E0", "sample_Delta0", "success", "t_reach"):
        np.testing.assert_array_equal(other[name].values, ds[name].values, err_msg=name)
        np.testing.assert_array_equal(narrow[name].values, ds[name].values, err_msg=name)


def test_status_and_the_profile_show_the_share(sampled, capsys):
    tmp, store, _ = sampled
    assert main(["status", str(store)]) == 0
    out = capsys.readouterr().out
    assert "basin stability" in out and "SE" in out and "Sobol" in out, out
    assert main(["plot", str(store), "--x", "i0", "--y", "none", "-o", str(tmp / "p.png")]) == 0
    import matplotlib.image

    assert matplotlib.image.imread(tmp / "p.png")[..., :3].std() > 0.02
    # the title names the sampled region, never the sampled dimensions' one grid value
    from sweep.views.maps import basin_map, map_title

    ds = sweep.open(store)
    title = map_title(ds, basin_map(ds, x="i0", y="none", var="success_prob"))
    assert "over 16 sampled initial states, E0 in [8, 32), Delta0 in [0, 6.28319)" in title
    assert "E0 = 20" not in title and "Delta0 = 0" not in title, title


def test_with_uncertainty_one_interval_over_both():
    cfg = SAMPLED.replace("n = 16", "n = 4") + "\n[uncertainty]\nsamples = 3\n"
    cfg += '[uncertainty.params]\nke = {dist = "normal", rel = 0.05}\n'
    ds = sweep.run(cfg, progress=False)
    assert ds.attrs["samples"] == 12
    p = ds.success_prob_per_state.mean("sample")
    np.testing.assert_allclose(ds.success_prob.values, p.values)
    from sweep.engine.lanes import wilson

    lo, hi = wilson(np.rint(p.values * 12), 12)
    np.testing.assert_allclose(ds.success_lo.values, lo)
    np.testing.assert_allclose(ds.success_hi.values, hi)


#: the contract's sweep: 4 grid points (i0 x eta) in 4 chunks, 8 states each
CONTRACT = small_sweep(
    grid={"E0": "[20.0]", "P0": "[0.0]", "Delta0": "[0.0]", "i0": "[0.1, 0.35]",
          "eta": "[0.2, 1.0]"},
    chunk_points=1,
    extra=SAMPLED[SAMPLED.index("[sampling]") :].replace("n = 16", "n = 8"),
)  # fmt: skip


@pytest.fixture(scope="module")
def contract_work(tmp_path_factory):
    """The contract's folder: its config and the undisturbed store, made by sweep.run."""
    work = tmp_path_factory.mktemp("sampled-contract")
    (work / "s.toml").write_text(CONTRACT)
    sweep.run(work / "s.toml", work / "finished.zarr", progress=False)
    return work


@pytest.mark.slow
class TestSampledContract(StoreContract):
    """The store contract (tests/_contract.py) for a sampled sweep: per-state blocks (grid +
    sample) killed, resumed, damaged and repaired to the undisturbed store."""

    @pytest.fixture
    def case(self, contract_work) -> Case:
        return Case(contract_work, ("run", "s.toml"), contract_work / "finished.zarr", 4)
