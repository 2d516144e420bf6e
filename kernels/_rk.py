"""Explicit Runge-Kutta schemes as data (Butcher tableaux) and one generic step."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import jax
import numpy as np

__all__ = ["RK4", "ButcherTableau", "rk_step"]


@dataclass(frozen=True)
class ButcherTableau:
    """An explicit Runge-Kutta scheme as data; its invariants are checked when built.

    Parameters
    ----------
    a : tuple of tuple of float
        Row i holds a_i1 .. a_i(i-1) (strictly lower triangular).
    b : tuple of float
        Weights, sum(b) = 1.
    c : tuple of float
        Nodes, c_i = sum_j a_ij (so c_1 = 0).
    order : int
        The order of accuracy (tested by a convergence-slope test).

    Raises
    ------
    ValueError
        A broken invariant.
    """

    a: tuple[tuple[float, ...], ...]
    b: tuple[float, ...]
    c: tuple[float, ...]
    order: int

    def __post_init__(self):
        s = len(self.b)
        a = np.zeros((s, s))
        for i, row in enumerate(self.a):
            a[i, : len(row)] = row
        if np.any(np.triu(a) != 0.0):
            raise ValueError("explicit tableau: a must be strictly lower triangular")
        if not np.isclose(sum(self.b), 1.0):
            raise ValueError(f"consistency: sum(b) must be 1, got {sum(self.b)}")
        if not np.allclose(a.sum(axis=1), self.c):
            raise ValueError("row-sum condition c_i = sum_j a_ij violated")


RK4 = ButcherTableau(
    a=((), (0.5,), (0.0, 0.5), (0.0, 0.0, 1.0)),
    b=(1 / 6, 1 / 3, 1 / 3, 1 / 6),
    c=(0.0, 0.5, 0.5, 1.0),
    order=4,
)


def _axpy(y, a, k):
    return jax.tree_util.tree_map(lambda yl, kl: yl + a * kl, y, k)


def rk_step(f: Callable, t, y, dt, tableau: ButcherTableau = RK4, k1=None):
    """rk_step(f, t, y, dt, tableau=RK4, k1=None) -> y(t + dt) of dy/dt = f(t, y).

    Zero coefficients are skipped (no multiply, no add).

    Parameters
    ----------
    f : callable
        ``f(t, y) -> dy/dt`` of y's structure.
    t, dt : float or array
        Time and step, s.
    y : array or pytree of arrays
        The state.
    tableau : ButcherTableau
    k1 : array or pytree, optional
        f(t, y) when the caller already has it (first-same-as-last bookkeeping).

    Returns
    -------
    array or pytree
        The state after one step, of y's structure.
    """
    ks = [] if k1 is None else [k1]
    for i, ci in enumerate(tableau.c):
        if i < len(ks):
            continue
        yi = y
        for aij, kj in zip(tableau.a[i], ks, strict=False):
            if aij != 0.0:
                yi = _axpy(yi, dt * aij, kj)
        ks.append(f(t + ci * dt, yi))
    out = y
    for bi, ki in zip(tableau.b, ks, strict=True):
        if bi != 0.0:
            out = _axpy(out, dt * bi, ki)
    return out
