"""Paired intervals on a difference of success shares (sweep.trust.paired): coverage on
synthetic paired labels of known difference, narrower than the unpaired interval when the
labels are correlated, and the per-point bootstrap for sampled probabilities."""

from __future__ import annotations

import numpy as np

from sweep.trust.paired import (
    bootstrap_interval,
    newcombe_paired,
    newcombe_unpaired,
    paired_difference,
)

#: joint law of (A, B) labels: both, A only, B only, neither; true difference 0.08 - 0.05
JOINT = np.array([0.70, 0.08, 0.05, 0.17])
TRUE_DIFF = JOINT[1] - JOINT[2]
N_POINTS = 576


def _labels(seed: int, n: int = N_POINTS):
    rng = np.random.default_rng(seed)
    cell = rng.choice(4, size=n, p=JOINT)
    a = np.isin(cell, (0, 1)).astype(float)
    b = np.isin(cell, (0, 2)).astype(float)
    return a, b


def test_paired_interval_covers_the_known_difference_in_at_least_93_of_100_seeds():
    covered = 0
    narrower = 0
    for seed in range(100):
        a, b = _labels(seed)
        r = paired_difference(a, 1, b, 1)
        assert r.method.startswith("Newcombe")
        assert r.gained - r.lost == round(r.diff * r.n)
        covered += r.lo <= TRUE_DIFF <= r.hi
        lo_u, hi_u = newcombe_unpaired(int(a.sum()), a.size, int(b.sum()), b.size)
        narrower += (r.hi - r.lo) < (hi_u - lo_u)
    assert covered >= 93, covered
    # the labels are positively correlated (phi about 0.7): the paired interval is narrower
    assert narrower == 100, narrower


def test_paired_interval_is_the_unpaired_one_for_uncorrelated_margins():
    # phi = 0 exactly: a d = b c
    lo, hi = newcombe_paired(25, 25, 25, 25)
    assert (lo, hi) == newcombe_unpaired(50, 100, 50, 100)
    assert lo < 0 < hi and abs(lo + hi) < 1e-12


def test_counts_lost_gained_and_points_not_done_on_one_side_are_dropped():
    a = np.array([1, 1, 0, 0, 1, np.nan])
    b = np.array([1, 0, 1, 0, np.nan, 1])
    r = paired_difference(a, 1, b, 1)
    assert (r.n, r.lost, r.gained, r.both, r.neither) == (4, 1, 1, 1, 1)
    assert r.diff == 0.0 and r.lo < 0 < r.hi


def test_bootstrap_of_sampled_probabilities_covers_the_known_difference():
    """A side of S sampled rigs per point: the per-point bootstrap's interval covers the true
    mean difference in about 95 % of seeds (>= 36 of 40 here)."""
    S, n = 16, 200
    covered = 0
    for seed in range(40):
        rng = np.random.default_rng(1000 + seed)
        p_true = rng.beta(0.6, 0.4, size=n)  # the region's success probabilities
        la = rng.binomial(S, p_true) / S  # the uncertain store's success_prob
        lb = (rng.random(n) < np.clip(p_true + 0.05, 0, 1)).astype(float)  # a nominal label
        truth = float(np.mean(p_true) - np.mean(np.clip(p_true + 0.05, 0, 1)))
        lo, hi = bootstrap_interval(la, S, lb, 1, draws=500, seed=seed)
        covered += lo <= truth <= hi
    assert covered >= 36, covered
    r = paired_difference(la, S, lb, 1)
    assert r.method.startswith("per-point bootstrap") and r.lo < r.diff < r.hi
