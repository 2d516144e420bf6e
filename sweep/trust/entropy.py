"""Basin entropy, boundary basin entropy and the uncertainty exponent of a label map (numpy).

Daza, Wagemakers, Georgeot, Guery-Odelin and Sanjuan, "Basin entropy: a new tool to analyze
uncertainty in dynamical systems", Sci. Rep. 6, 31416 (2016):

- the map is covered by N boxes of n cells along every dimension that has more than one
  value (a dimension shorter than n gets one box of its whole length; cells left over at the
  high end of a dimension are not covered);
- in box i the labels occur with shares p_ij; its Gibbs entropy is S_i = -sum_j p_ij log p_ij
  (natural log: one label gives 0, two equal shares log 2);
- basin entropy S_b = (1/N) sum_i S_i; boundary basin entropy S_bb = (1/N_b) sum_i S_i over
  the N_b boxes with more than one label (the boundary boxes);
- the log 2 criterion: S_bb > log 2 is a sufficient condition for a fractal boundary (two
  labels: a smooth boundary cuts its boxes unevenly, so their mean entropy stays below the
  log 2 of an even split);
- the uncertainty exponent alpha: the fraction of uncertain boxes scales as f(eps) ~
  eps^alpha with the box size eps; alpha = D - d (dimension of the map minus the
  box-counting dimension of the boundary) is 1 for a smooth boundary and below 1 for a
  fractal one. Here f(eps) is the share of cells whose box of eps + 1 cells (eps grid
  spacings) centred on them holds two labels: every placement of the box counts, so the
  estimate does not depend on how a tiling happens to align with the boundary (a tiling
  misses a boundary that runs between two boxes). alpha is the least-squares slope of
  log f against log eps over eps = 1, 2, 4, ... spacings (boxes up to half of every
  dimension), from at least two sizes.

S_b near 0 means a predictable map; a finer grid changes a map little where S_b is small and
alpha is near 1 (the uncertain share halves when the cells halve), much where alpha is small.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

LOG2 = math.log(2.0)
#: box side (cells) of the entropy, Daza et al.'s choice
DEFAULT_BOX = 5


def _box_counts(labels: np.ndarray, sides: Sequence[int], missing: np.ndarray | None):
    """(counts (n_boxes, n_labels), complete (n_boxes,)): label counts per box of the tiling
    with ``sides`` cells per axis, and whether a box has no missing cell."""
    values = np.unique(labels[~missing] if missing is not None else labels)
    trim = tuple(slice(0, (n // s) * s) for n, s in zip(labels.shape, sides, strict=True))
    lab = labels[trim]
    shape: list[int] = []
    for n, s in zip(lab.shape, sides, strict=True):
        shape += [n // s, s]
    box_axes = tuple(range(1, 2 * lab.ndim, 2))
    n_boxes = math.prod(shape[0::2])
    counts = np.zeros((n_boxes, values.size), np.int64)
    for k, v in enumerate(values):
        counts[:, k] = np.sum((lab == v).reshape(shape), axis=box_axes).reshape(-1)
    if missing is None:
        complete = np.ones(counts.shape[0], bool)
    else:
        miss = missing[trim].reshape(shape)
        complete = ~np.any(miss, axis=box_axes).reshape(-1)
    return counts, complete


def _gibbs(counts: np.ndarray) -> np.ndarray:
    """Gibbs entropy (natural log) of each row of label counts."""
    total = counts.sum(axis=-1, keepdims=True)
    p = np.divide(counts, total, out=np.zeros(counts.shape), where=total > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        terms = np.where(p > 0, -p * np.log(np.where(p > 0, p, 1.0)), 0.0)
    return terms.sum(axis=-1)


@dataclass(frozen=True)
class Entropy:
    """The entropy measures of one label map.

    Parameters
    ----------
    S_b : float
        Basin entropy (nats); NaN when no box is complete.
    S_bb : float
        Boundary basin entropy (nats); NaN when no box holds two labels.
    n_boxes, n_boundary : int
        N and N_b of the box side ``box``.
    box : tuple of int
        Cells per box along each axis.
    alpha : float
        Uncertainty exponent; NaN where the grid does not allow two box sizes or no box is
        uncertain.
    eps : tuple of int
        The box sizes (grid spacings) of the uncertain fractions.
    fractions : tuple of float
        f(eps), the fraction of uncertain boxes at each size.
    """

    S_b: float
    S_bb: float
    n_boxes: int
    n_boundary: int
    box: tuple[int, ...]
    alpha: float
    eps: tuple[int, ...]
    fractions: tuple[float, ...]

    @property
    def fractal(self) -> bool:
        """The log 2 criterion: S_bb > log 2 (a sufficient condition for a fractal boundary)."""
        return bool(np.isfinite(self.S_bb) and self.S_bb > LOG2)


def _sides(shape: Sequence[int], n: int) -> tuple[int, ...]:
    """Box sides: n cells along axes with more than one value (at most the axis length), 1
    along the others."""
    return tuple(1 if m == 1 else min(n, m) for m in shape)


def basin_entropy(
    labels: np.ndarray, box: int = DEFAULT_BOX, missing=None, periodic: tuple[int, ...] = ()
) -> Entropy:
    """basin_entropy(labels, box=5, missing=None, periodic=()) -> Entropy of a label map.

    Parameters
    ----------
    labels : numpy.ndarray
        Integer labels on a regular grid (any number of dimensions; axes of length 1 are
        not boxed).
    box : int
        Cells per box along each axis (>= 2).
    missing : numpy.ndarray of bool, optional
        Cells without a label; boxes holding one are left out of every measure.
    periodic : tuple of int
        Axes that wrap around (the uncertainty exponent's boxes wrap there).

    Returns
    -------
    Entropy

    Raises
    ------
    ValueError
        ``box`` < 2 or an empty map.
    """
    labels = np.asarray(labels)
    if box < 2:
        raise ValueError(f"box = {box}: a box needs at least 2 cells per dimension")
    if labels.size == 0:
        raise ValueError("an empty label map has no entropy")
    missing = None if missing is None else np.asarray(missing, bool)
    sides = _sides(labels.shape, box)
    counts, complete = _box_counts(labels, sides, missing)
    S = _gibbs(counts[complete])
    mixed = np.count_nonzero(counts[complete], axis=-1) > 1 if S.size else np.zeros(0, bool)
    S_b = float(S.mean()) if S.size else math.nan
    S_bb = float(S[mixed].mean()) if mixed.any() else math.nan
    alpha, eps, fracs = uncertainty_exponent(labels, missing, periodic)
    return Entropy(S_b, S_bb, int(S.size), int(mixed.sum()), sides, alpha, eps, fracs)


def uncertain_fraction(labels: np.ndarray, eps: int, missing=None, periodic=()) -> float:
    """uncertain_fraction(labels, eps, missing=None, periodic=()) -> f(eps): the share of
    cells whose box of eps + 1 cells per axis (axes of length 1: one cell; clipped at the
    map's edges, wrapped along ``periodic`` axes) holds more than one label.

    A box of eps + 1 cells spans eps grid spacings; clipping at the edges keeps the count of
    boxes equal to the count of cells, so a straight boundary gives f = eps / n exactly.
    Cells whose box holds a missing cell are left out.
    """
    from scipy import ndimage

    labels = np.asarray(labels)
    size = tuple(1 if m == 1 else eps + 1 for m in labels.shape)
    mode = tuple("wrap" if ax in periodic else "nearest" for ax in range(labels.ndim))
    hi = ndimage.maximum_filter(labels, size=size, mode=mode)
    lo = ndimage.minimum_filter(labels, size=size, mode=mode)
    keep = np.ones(labels.shape, bool)
    if missing is not None:
        keep = ~ndimage.maximum_filter(np.asarray(missing, bool), size=size, mode=mode)
    if not keep.any():
        return math.nan
    return float(np.mean((hi != lo)[keep]))


def uncertainty_exponent(labels: np.ndarray, missing=None, periodic=()):
    """uncertainty_exponent(labels, missing=None, periodic=()) -> (alpha, eps, fractions).

    f(eps) = ``uncertain_fraction`` at eps = 1, 2, 4, 8, ... grid spacings while the box
    (eps + 1 cells) is at most half of every axis with more than one value; alpha is the
    least-squares slope of log f against log eps over the sizes with f > 0 (at least two),
    else NaN.
    """
    labels = np.asarray(labels)
    varying = [m for m in labels.shape if m > 1]
    sizes, fracs = [], []
    eps = 1
    while varying and all(eps + 1 <= m / 2 for m in varying):
        sizes.append(eps)
        fracs.append(uncertain_fraction(labels, eps, missing, periodic))
        eps *= 2
    use = [(e, f) for e, f in zip(sizes, fracs, strict=True) if np.isfinite(f) and f > 0]
    if len(use) < 2:
        return math.nan, tuple(sizes), tuple(fracs)
    x = np.log([e for e, _ in use])
    y = np.log([f for _, f in use])
    return float(np.polyfit(x, y, 1)[0]), tuple(sizes), tuple(fracs)


def entropy_table(store, box: int = DEFAULT_BOX, var: str | None = None) -> str:
    """entropy_table(store, box=5, var=None) -> the `sweep status --entropy` report.

    One line per slice over the values of the store's last two dimensions: the map of ``var``
    (default ``success``; both models' of a `sweep compare` store) over the other dimensions
    (fully done slices only), its S_b, S_bb, N_b / N, the log 2 verdict and the uncertainty
    exponent.

    Raises
    ------
    ConfigError
        ``store`` is not a sweep store, or has no variable ``var``.
    """
    from ..config import ConfigError
    from ..store import inspect_store

    info = inspect_store(store)
    if info.kind != "sweep":
        raise ConfigError(f"store {str(store)!r} is not a sweep store; give a `sweep run` store")
    if var is None and info.attrs.get("product") == "compare":
        return "\n".join(_table(store, info, box, v) for v in ("success_full", "success_averaged"))
    return _table(store, info, box, var or "success")


def _table(store, info, box: int, var: str) -> str:
    from ..config import ConfigError
    from ..store import DONE, open_group
    from .basins import periodic_dims

    g = open_group(store)
    if var not in g:
        raise ConfigError(f"store {str(store)!r} has no variable {var!r}")
    dims = info.dims
    coords = {d: np.asarray(g[d][...]) for d in dims}
    labels = np.asarray(g[var][...]).astype(np.int64)
    done = np.asarray(g[DONE][...]) == 1
    map_dims = dims[:-2]
    a, b = dims[-2], dims[-1]
    periodic = tuple(map_dims.index(d) for d in periodic_dims({d: coords[d] for d in map_dims}))
    varying = [d for d in map_dims if len(coords[d]) > 1]
    lines = [
        f"basin entropy of {var!r} (Daza et al., Sci. Rep. 6, 31416, 2016), per ({a}, {b}) slice "
        f"over {' x '.join(varying) or '(one point)'}; boxes of {box} cells per dimension; "
        "S_b, S_bb in nats (log 2 = 0.693); S_bb > log 2: fractal boundary; alpha: uncertainty "
        "exponent from the uncertain-box fraction f(eps), eps = 1, 2, 4, ... spacings "
        "(1: smooth)",
        f"{a:>10} {b:>10} {'S_b':>7} {'S_bb':>7} {'N_b/N':>9} {'log2 test':>10} {'alpha':>7}"
        "  f(eps) by eps",
    ]
    for i, va in enumerate(coords[a]):
        for j, vb in enumerate(coords[b]):
            lab, dn = labels[..., i, j], done[..., i, j]
            if not dn.all():
                lines.append(f"{va:>10.4g} {vb:>10.4g}  (slice not fully done: {dn.mean():.0%})")
                continue
            e = basin_entropy(lab, box, periodic=periodic)
            ratio = f"{e.n_boundary}/{e.n_boxes}"
            verdict = "-" if not np.isfinite(e.S_bb) else ("fractal" if e.fractal else "<= log 2")
            alpha = f"{e.alpha:.2f}" if np.isfinite(e.alpha) else "-"
            fr = ", ".join(f"{s}: {f:.3f}" for s, f in zip(e.eps, e.fractions, strict=True))
            lines.append(
                f"{va:>10.4g} {vb:>10.4g} {e.S_b:>7.3f} {_num(e.S_bb):>7} {ratio:>9} "
                f"{verdict:>10} {alpha:>7}  {fr or '(grid too small)'}"
            )
    return "\n".join(lines) + "\n"


def _num(x: float) -> str:
    return f"{x:.3f}" if np.isfinite(x) else "-"
