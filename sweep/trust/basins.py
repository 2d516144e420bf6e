"""Label maps on a sweep grid: grid neighbours, basin-boundary cells, dilation (numpy only).

A *label map* is an array over the grid (success 0/1, in store dimension order). Two points
are grid neighbours when their indices differ by one along exactly one dimension. A point is
a *boundary* cell along a set of dimensions when one of its neighbours along them has the
other label; every other point is *interior*. A dimension is *periodic* when its values are
equally spaced and wrap around a full turn (``Delta0`` from 0 to 2 pi with
``endpoint = false``): then its first and last values are neighbours too.

The trust tools (``sweep certify``, ``sweep compare``, the multi-fidelity sweep) use these
definitions for their boundary / interior summaries and rules.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence

import numpy as np

#: dimensions that may wrap around (angles, rad)
ANGLE_DIMS = ("Delta0",)


def periodic_dims(coords: Mapping[str, np.ndarray]) -> tuple[str, ...]:
    """periodic_dims(coords) -> the dimensions whose values wrap around a full turn.

    An angle dimension (``ANGLE_DIMS``) of at least 3 equally spaced values v_0..v_{n-1} with
    n * step = 2 pi (to 1e-9 relative) is periodic: v_{n-1} and v_0 are neighbours.
    """
    out = []
    for name in ANGLE_DIMS:
        v = np.asarray(coords.get(name, ()), np.float64)
        if v.size < 3:
            continue
        step = np.diff(v)
        if np.allclose(step, step[0], rtol=1e-9, atol=0) and math.isclose(
            v.size * abs(step[0]), 2 * math.pi, rel_tol=1e-9
        ):
            out.append(name)
    return tuple(out)


def _shifted(mask: np.ndarray, axis: int, shift: int, periodic: bool, fill) -> np.ndarray:
    """mask moved by ``shift`` (+1 or -1) along ``axis``: out[i] = mask[i - shift]; the cell
    rolled in at the edge gets ``fill`` unless the axis is periodic."""
    out = np.roll(mask, shift, axis=axis)
    if not periodic and mask.shape[axis] > 0:
        edge = [slice(None)] * mask.ndim
        edge[axis] = 0 if shift > 0 else -1
        out[tuple(edge)] = fill
    return out


def boundary_mask(
    labels: np.ndarray, axes: Iterable[int], periodic: Sequence[int] = ()
) -> np.ndarray:
    """boundary_mask(labels, axes, periodic=()) -> bool array: a neighbour along one of
    ``axes`` has another label.

    Parameters
    ----------
    labels : numpy.ndarray
        A label map (any dtype with ==).
    axes : iterable of int
        The axes whose neighbours count.
    periodic : sequence of int
        Axes that wrap around.

    Returns
    -------
    numpy.ndarray of bool, shape of ``labels``
    """
    labels = np.asarray(labels)
    out = np.zeros(labels.shape, bool)
    for ax in axes:
        if labels.shape[ax] < 2:
            continue
        for shift in (1, -1):
            other = _shifted(labels, ax, shift, ax in periodic, fill=labels.flat[0])
            differs = other != labels
            if ax not in periodic:
                edge = [slice(None)] * labels.ndim
                edge[ax] = 0 if shift > 0 else -1
                differs[tuple(edge)] = False
            out |= differs
    return out


def dilate(mask: np.ndarray, axes: Iterable[int], periodic: Sequence[int] = ()) -> np.ndarray:
    """dilate(mask, axes, periodic=()) -> mask or'ed with its grid neighbours along ``axes``."""
    mask = np.asarray(mask, bool)
    out = mask.copy()
    for ax in axes:
        if mask.shape[ax] < 2:
            continue
        for shift in (1, -1):
            out |= _shifted(mask, ax, shift, ax in periodic, fill=False)
    return out


def axes_of(dims: Sequence[str], names: Iterable[str]) -> tuple[int, ...]:
    """axes_of(dims, names) -> the axis numbers of ``names`` in ``dims`` (store order)."""
    return tuple(dims.index(n) for n in names)


def initial_state_axes(dims: Sequence[str], shape: Sequence[int]) -> tuple[int, ...]:
    """The axes of the initial-state dimensions (E0, P0, Delta0) that have more than one value:
    the neighbours that decide "boundary" in the trust summaries."""
    return tuple(i for i, d in enumerate(dims) if d in ("E0", "P0", "Delta0") and shape[i] > 1)


def share(mask: np.ndarray, where: np.ndarray | None = None) -> float:
    """share(mask, where=None) -> fraction of True in ``mask`` (over ``where``); NaN if empty."""
    m = np.asarray(mask, bool)
    if where is not None:
        m = m[np.asarray(where, bool)]
    return float(m.mean()) if m.size else math.nan


def percent(x: float) -> str:
    """ "12.3 %" or "-" for NaN."""
    return "-" if not np.isfinite(x) else f"{100 * x:.1f} %"
