"""Paired comparisons of two maps on one grid: each point is its own control.

The difference of two success shares over the same points is estimated with a paired 95 %
interval, never as the gap between two one-sample intervals:

- 0/1 labels on both sides (nominal stores): Newcombe's paired score interval (Newcombe
  1998, *Stat. Med.* 17, 2635, method 10): the Wilson intervals of the two shares combined
  with the correlation phi of the paired labels. It is the unpaired hybrid score interval
  (method 10 of Newcombe 1998, *Stat. Med.* 17, 873) when phi = 0, and narrower when the
  labels are positively correlated, as the labels of two nearby settings are.
- a sampled probability on either side (``success_prob`` of an uncertain store): a per-point
  bootstrap: the points are resampled with replacement (the same points on both sides), and
  each drawn point's rigs by a binomial draw of its ``samples`` at its observed share (a 0/1
  label has no rig sampling); the interval is the 2.5 and 97.5 percentiles of the mean
  difference. The two sides' rig draws are independent, which overstates the spread where
  they share rigs (common random numbers): the interval is conservative there.

Both treat the grid's points as a sample of the region's initial states. Counts lost (B
succeeded, A did not) and gained (A succeeded, B did not) count labels, and for sampled
probabilities the points whose share fell or rose. Pure numpy: no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "BOOTSTRAP_DRAWS",
    "PairedDifference",
    "bootstrap_interval",
    "newcombe_paired",
    "newcombe_unpaired",
    "paired_difference",
    "wilson_interval",
]

#: two-sided 95 % normal quantile
Z95 = 1.959963984540054
#: resamples of the per-point bootstrap
BOOTSTRAP_DRAWS = 4000
#: seed of the bootstrap's generator (the interval of a pair of stores is reproducible)
BOOTSTRAP_SEED = 20260101


def wilson_interval(k: float, n: float, z: float = Z95) -> tuple[float, float]:
    """wilson_interval(k, n, z=Z95) -> (lo, hi): the Wilson score interval of k/n."""
    if n <= 0:
        return float("nan"), float("nan")
    p = k / n
    z2 = z * z
    denom = 1.0 + z2 / n
    center = (p + z2 / (2.0 * n)) / denom
    half = z * np.sqrt(p * (1.0 - p) / n + z2 / (4.0 * n * n)) / denom
    lo = 0.0 if k <= 0 else max(0.0, center - half)
    hi = 1.0 if k >= n else min(1.0, center + half)
    return float(lo), float(hi)


def _combine(p1, p2, w1, w2, phi: float) -> tuple[float, float]:
    """Newcombe's square-and-add of the two Wilson intervals w1, w2 with correlation phi."""
    (l1, u1), (l2, u2) = w1, w2
    theta = p1 - p2
    d1, d2 = p1 - l1, u2 - p2
    e1, e2 = u1 - p1, p2 - l2
    delta = np.sqrt(max(d1 * d1 - 2.0 * phi * d1 * d2 + d2 * d2, 0.0))
    eps = np.sqrt(max(e1 * e1 - 2.0 * phi * e1 * e2 + e2 * e2, 0.0))
    return float(max(theta - delta, -1.0)), float(min(theta + eps, 1.0))


def newcombe_paired(a: int, b: int, c: int, d: int, z: float = Z95) -> tuple[float, float]:
    """newcombe_paired(a, b, c, d) -> (lo, hi) of p_A - p_B = (b - c) / n, Newcombe's method 10.

    a: both succeed, b: A only (gained), c: B only (lost), d: neither; n = a + b + c + d.
    phi = (a d - b c) / sqrt((a + b)(c + d)(a + c)(b + d)), 0 where a margin is empty.
    """
    n = a + b + c + d
    if n <= 0:
        return float("nan"), float("nan")
    p1, p2 = (a + b) / n, (a + c) / n
    den = float(a + b) * (c + d) * (a + c) * (b + d)
    phi = 0.0 if den == 0 else float(np.clip((a * d - b * c) / np.sqrt(den), -1.0, 1.0))
    return _combine(p1, p2, wilson_interval(a + b, n, z), wilson_interval(a + c, n, z), phi)


def newcombe_unpaired(k1: int, n1: int, k2: int, n2: int, z: float = Z95) -> tuple[float, float]:
    """newcombe_unpaired(k1, n1, k2, n2) -> (lo, hi) of k1/n1 - k2/n2 for independent samples
    (Newcombe's hybrid score interval: the paired one with phi = 0)."""
    w1, w2 = wilson_interval(k1, n1, z), wilson_interval(k2, n2, z)
    return _combine(k1 / n1, k2 / n2, w1, w2, 0.0)


def bootstrap_interval(
    pa: np.ndarray,
    sa: int,
    pb: np.ndarray,
    sb: int,
    *,
    draws: int = BOOTSTRAP_DRAWS,
    seed: int = BOOTSTRAP_SEED,
) -> tuple[float, float]:
    """bootstrap_interval(pa, sa, pb, sb) -> (lo, hi): the 95 % per-point bootstrap interval
    of mean(pa - pb); ``sa``, ``sb``: the samples (rigs) behind each side's share (1: a 0/1
    label, not resampled within the point)."""
    pa = np.asarray(pa, np.float64)
    pb = np.asarray(pb, np.float64)
    n = pa.size
    if n == 0:
        return float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    lo_hi = []
    total = np.empty(draws)
    block = max(1, 2_000_000 // max(n, 1))
    for start in range(0, draws, block):
        m = min(block, draws - start)
        idx = rng.integers(0, n, size=(m, n))
        xa, xb = pa[idx], pb[idx]
        if sa > 1:
            xa = rng.binomial(sa, xa) / sa
        if sb > 1:
            xb = rng.binomial(sb, xb) / sb
        total[start : start + m] = (xa - xb).mean(axis=1)
    lo_hi = np.percentile(total, [2.5, 97.5])
    return float(lo_hi[0]), float(lo_hi[1])


@dataclass(frozen=True)
class PairedDifference:
    """The paired difference A - B of two success shares over ``n`` common points.

    ``share_a``, ``share_b``: the mean success (or success_prob) of each side; ``diff`` =
    share_a - share_b with its 95 % interval (``lo``, ``hi``) by ``method``; ``lost``: points
    where A is below B (labels: B succeeded, A did not), ``gained``: A above B; ``both``,
    ``neither``: the concordant labels (None for sampled probabilities).
    """

    n: int
    share_a: float
    share_b: float
    diff: float
    lo: float
    hi: float
    lost: int
    gained: int
    method: str
    both: int | None = None
    neither: int | None = None


NEWCOMBE = "Newcombe's paired score interval (method 10)"
BOOTSTRAP = "per-point bootstrap ({draws} resamples of points and rigs)"


def paired_difference(va: np.ndarray, sa: int, vb: np.ndarray, sb: int) -> PairedDifference:
    """paired_difference(va, sa, vb, sb) -> PairedDifference of the per-point values va, vb
    (0/1 labels or shares in [0, 1]; NaN where a point is not done on a side: dropped from
    both), ``sa``, ``sb`` the samples behind each side's share (1: labels)."""
    va = np.asarray(va, np.float64).reshape(-1)
    vb = np.asarray(vb, np.float64).reshape(-1)
    both_done = np.isfinite(va) & np.isfinite(vb)
    va, vb = va[both_done], vb[both_done]
    n = int(va.size)
    if n == 0:
        nan = float("nan")
        return PairedDifference(0, nan, nan, nan, nan, nan, 0, 0, "no common point done")
    lost, gained = int(np.sum(va < vb)), int(np.sum(va > vb))
    share_a, share_b = float(va.mean()), float(vb.mean())
    if sa == 1 and sb == 1:
        la, lb = va == 1, vb == 1
        a, d = int(np.sum(la & lb)), int(np.sum(~la & ~lb))
        lo, hi = newcombe_paired(a, gained, lost, d)
        return PairedDifference(
            n, share_a, share_b, share_a - share_b, lo, hi, lost, gained, NEWCOMBE, a, d
        )
    lo, hi = bootstrap_interval(va, sa, vb, sb)
    method = BOOTSTRAP.format(draws=BOOTSTRAP_DRAWS)
    return PairedDifference(n, share_a, share_b, share_a - share_b, lo, hi, lost, gained, method)
