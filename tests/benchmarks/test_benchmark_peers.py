"""The benchmark peers (benchmarks/peers.py) compute the project's function.

On random trajectories of a short horizon (3 s: about half of them localize), every peer's
success labels equal those of the project's integrator ``K.integrate_metrics``, except where a
verdict is within a hair of a threshold (``peers.margins``); the fixed-step peers (hand-fused
JAX, numba, numpy) stop in the same state as each other and as the project (P_end, E_end).
"""

import dataclasses
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
import peers as PB

N = 24
#: margin below which a fixed-step peer may disagree: rounding only (same RK4 grid)
HAIR_FIXED = 1e-6
#: for peers that sample P every 0.01 s or solve the ODE adaptively
HAIR_SAMPLED = 1e-3


@pytest.fixture(scope="module")
def case():
    prob = PB.BenchProblem.from_preset(t_end=3.0, dt=1e-3)
    y0, i0, _ = PB.make_points(N, seed=1, prob=prob)
    metrics = PB.project_metrics(y0, i0, prob)
    labels = metrics["success"].astype(bool)
    # the test can fail: the horizon leaves both verdicts well represented
    assert 0.2 * N <= labels.sum() <= 0.8 * N, labels.sum()
    return prob, y0, i0, metrics, labels


@pytest.fixture(scope="module")
def margins(case):
    pytest.importorskip("numba")
    prob, y0, i0, _, _ = case
    return PB.margins(y0, i0, prob)


def _assert_labels(got, want, margin, hair, name=""):
    differ = np.flatnonzero(got != want)
    far = differ[np.abs(margin[differ]) >= hair]
    assert far.size == 0, f"{name} labels differ at {far.tolist()} (margins {margin[far].tolist()})"


def _fixed_peers():
    peers = {
        "jax_fused": PB.jax_fused,
        "jax_fused_ee": lambda y, i, p: PB.jax_fused(y, i, p, early_exit=True, block=50),
        "jax_fused_sqrt": lambda y, i, p: PB.jax_fused(y, i, p, q="sqrt"),
        "numpy_vec": PB.numpy_vec,
    }
    try:
        import numba  # noqa: F401

        peers["numba_prange"] = PB.numba_prange
    except ImportError:
        pass
    return peers


@pytest.fixture(scope="module")
def fixed_results(case):
    prob, y0, i0, _, _ = case
    return {name: fn(y0, i0, prob) for name, fn in _fixed_peers().items()}


@pytest.mark.parametrize("name", sorted(_fixed_peers()))
def test_fixed_step_peer_labels_match_project(case, margins, fixed_results, name):
    _, _, _, _, labels = case
    _assert_labels(fixed_results[name].labels, labels, margins, HAIR_FIXED)


def test_project_labels_row_computes_the_projects_labels_and_steps(case):
    """The like-for-like row (only the metrics numba computes) gives the project's success
    labels and step count exactly: dropping the other metrics changes no verdict."""
    prob, y0, i0, metrics, labels = case
    got = PB.PEERS["project_labels"][0](y0, i0, prob)
    np.testing.assert_array_equal(got.labels, labels)
    assert got.steps == int(np.round(metrics["t_stop"] / prob.dt).sum())
    only = PB.project_metrics(y0, i0, prob, metrics=PB.LABEL_METRICS)
    assert sorted(only) == sorted(PB.LABEL_METRICS)  # the other metrics were not computed


def test_fixed_step_peers_stop_in_the_same_state(case, fixed_results):
    prob, y0, _, metrics, _ = case
    names = sorted(fixed_results)
    ref = fixed_results[names[0]].y_end
    for name in names[1:]:
        np.testing.assert_allclose(fixed_results[name].y_end, ref, rtol=0, atol=1e-9, err_msg=name)
    # ... and in the project's stop state: P_end, E_end of the last step it took
    W2 = prob.Omega**2
    p1, v1, p2, v2 = ref
    E11, E22 = 0.5 * (v1 * v1 + W2 * p1 * p1), 0.5 * (v2 * v2 + W2 * p2 * p2)
    np.testing.assert_allclose(E11 + E22, metrics["E_end"], rtol=1e-9)
    np.testing.assert_allclose((E11 - E22) / (E11 + E22), metrics["P_end"], rtol=0, atol=1e-9)
    assert not np.allclose(ref, y0)


def test_early_exit_peers_count_fewer_steps(case, fixed_results):
    prob, y0, _, metrics, _ = case
    full = y0.shape[1] * prob.n_steps
    assert fixed_results["jax_fused"].steps == full
    expected = int(np.round(metrics["t_stop"] / prob.dt).sum())
    assert fixed_results["numpy_vec"].steps == expected
    if "numba_prange" in fixed_results:
        assert fixed_results["numba_prange"].steps == expected


def test_fixed_step_peers_follow_the_thresholds(case):
    """Other thresholds (as a config would set them) change the verdicts alike everywhere."""
    pytest.importorskip("numba")
    prob, y0, i0, _, labels = case
    other = dataclasses.replace(prob, s_reach=0.95, s_hold=0.7, e_floor=0.05)
    want = PB.project_metrics(y0, i0, other)["success"].astype(bool)
    assert np.any(want != labels)  # the thresholds matter on these points
    margin = PB.margins(y0, i0, other)
    for name, fn in _fixed_peers().items():
        _assert_labels(fn(y0, i0, other).labels, want, margin, HAIR_FIXED, name)


def test_scipy_dop853_labels_match_project(case, margins):
    pytest.importorskip("scipy")
    prob, y0, i0, _, labels = case
    # a few trajectories with clear verdicts, both kinds
    clear = np.abs(margins) >= HAIR_SAMPLED
    pick = np.concatenate([np.flatnonzero(clear & labels)[:3], np.flatnonzero(clear & ~labels)[:3]])
    assert pick.size == 6
    r = PB.scipy_ivp(y0[:, pick], i0[pick], prob, rtol=1e-10, atol=1e-12)
    np.testing.assert_array_equal(r.labels, labels[pick])


def test_labels_from_samples_semantics():
    prob = PB.BenchProblem.from_preset(t_end=1.0)
    W = prob.Omega
    T = 6

    def series(s, E):
        """States with the given s = -P and E on pendulums at phase 0: phi_j = A_j / Omega."""
        s, E = np.asarray(s, float), np.asarray(E, float)
        A1, A2 = np.sqrt(E * (1 - s)), np.sqrt(E * (1 + s))
        z = np.zeros_like(A1)
        return [a[:, None] for a in (A1 / W, z, A2 / W, z)]

    E = np.full(T, 10.0)
    labels_from = PB.labels_from_samples
    assert labels_from(*series([0, 0.5, 0.95, 0.6, 0.7, 0.8], E), prob)[0]  # reached and held
    assert not labels_from(*series([0, 0.5, 0.95, 0.4, 0.7, 0.8], E), prob)[0]  # lost
    assert not labels_from(*series([0, 0.5, 0.6, 0.7, 0.8, 0.85], E), prob)[0]  # never reached
    floor = np.array([10, 10, 10, 0.05, 0.01, 0.01])
    # lost after the energy floor stopped the trajectory: still a success
    assert labels_from(*series([0, 0.95, 0.9, 0.9, 0.1, 0.1], floor), prob)[0]
    # reached only after the floor: a failure
    assert not labels_from(*series([0, 0.5, 0.6, 0.7, 0.95, 0.95], floor), prob)[0]


@pytest.mark.slow
def test_diffrax_labels_match_project(case, margins):
    pytest.importorskip("diffrax")
    prob, y0, i0, _, labels = case
    for fn in (PB.diffrax_fixed, PB.PEERS["diffrax_fixed_sqrt"][0], PB.diffrax_adaptive):
        r = fn(y0, i0, prob)
        _assert_labels(r.labels, labels, margins, HAIR_SAMPLED)
