"""Phase portraits of the averaged model (17) in the (Delta, P) plane at a frozen excitation E
and constant currents (the paper's Fig. 6, Section 4.5): the field, its stationary points and
their types, and the frozen-E flow from a set of starts.

With E frozen, (17) is the planar system (dDelta/dt, dP/dt) of its second and third rows
(the corrected (17) of ``kernels._averaged.epd_rhs``). A stationary point is a zero of both
rows with |P| < p_max (the form is singular at P = +-1: points closer to it are the localized
state itself, outside the form's domain). Its type follows from the eigenvalues of the
Jacobian J (trace tr, determinant det): det < 0 saddle; det > 0 and tr^2 < 4 det a focus
(spiral), a centre when |tr| is negligible against sqrt(det); det > 0 and tr^2 >= 4 det a node;
a focus or node is stable when tr < 0 and unstable when tr > 0.

The roots are found by Newton's method from a lattice of starts, in the coordinates
(Delta, u = artanh P), which keep every iterate inside |P| < 1; duplicates (also modulo 2 pi
in Delta) are merged.
"""

from __future__ import annotations

import math
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from ._averaged import epd_rhs
from ._params import ModelParams

__all__ = [
    "StationaryPoint",
    "classify_jacobian",
    "conservative",
    "count_change_current",
    "count_change_energy",
    "frozen_flow",
    "portrait_field",
    "stability_change_energy",
    "stationary_points",
]

#: |P| at and beyond which the (E, P, Delta) form is singular: a localized state, where a
#: stationary point is left out and the frozen-E flow stops (Thresholds.p_singular's default)
P_MAX = 0.999
#: a Newton iterate is a root when both rows of the field are below this (rad/s, 1/s)
ROOT_TOL = 1e-10

#: stationary point types
CENTRE, SADDLE, FOCUS, NODE, DEGENERATE = "centre", "saddle", "focus", "node", "degenerate"


class StationaryPoint(NamedTuple):
    """A stationary point of the frozen-E system (17).

    Parameters
    ----------
    Delta : float
        Phase shift, rad, in (-pi, pi].
    P : float
        Energy distribution, unitless.
    kind : str
        "centre", "saddle", "focus" (spiral), "node" or "degenerate" (det J = 0).
    stability : str
        "stable" or "unstable" (a focus or node), "neutral" (a centre or degenerate point),
        "unstable" (a saddle).
    eigenvalues : tuple of complex
        The two eigenvalues of the Jacobian of (dDelta/dt, dP/dt) in (Delta, P), 1/s.
    """

    Delta: float
    P: float
    kind: str
    stability: str
    eigenvalues: tuple[complex, complex]

    @property
    def label(self) -> str:
        """E.g. "unstable focus", "saddle", "centre"."""
        if self.kind in (SADDLE, CENTRE, DEGENERATE):
            return self.kind
        return f"{self.stability} {self.kind}"


def conservative(p: ModelParams) -> ModelParams:
    """conservative(p) -> p without dissipation (zeta1 = zeta2 = alpha = 0): the portrait
    whose inphase and antiphase points are centres."""
    return p._replace(zeta1=0.0 * p.zeta1, zeta2=0.0 * p.zeta2, alpha=0.0 * p.alpha)


@jax.jit
def portrait_field(Delta, P, E, p: ModelParams, i1, i2) -> tuple[Array, Array]:
    """portrait_field(Delta, P, E, p, i1, i2) -> (dDelta/dt, dP/dt) of (17) at frozen E.

    Parameters
    ----------
    Delta : array
        Phase shift, rad.
    P : array
        Energy distribution, |P| < 1 (broadcast with Delta).
    E : float
        Frozen excitation, rad^2/s^2.
    p : ModelParams
    i1, i2 : float
        Constant coil currents, A.

    Returns
    -------
    tuple of array
        rad/s and 1/s, of the broadcast shape of Delta and P.
    """
    Delta, P = jnp.broadcast_arrays(jnp.asarray(Delta), jnp.asarray(P))
    y = jnp.stack([jnp.full_like(P, E), P, Delta])
    d = epd_rhs(0.0, y, p, i1, i2)
    return d[2], d[1]


def _field_u(x, E, p, i1, i2):
    """The field in (Delta, u = artanh P), scaled so that its zeros are the same."""
    dD, dP = portrait_field(x[0], jnp.tanh(x[1]), E, p, i1, i2)
    return jnp.stack([dD, dP])


def _jacobian(x, E, p, i1, i2):
    """Jacobian of (dDelta/dt, dP/dt) in (Delta, P) at x = (Delta, P)."""

    def f(z):
        return jnp.stack(portrait_field(z[0], z[1], E, p, i1, i2))

    return jax.jacfwd(f)(x)


@partial(jax.jit, static_argnames=("n_iter",))
def _newton(x0, E, p, i1, i2, n_iter: int = 60):
    jac = jax.jacfwd(_field_u)

    def one(x):
        def body(_, x):
            f = _field_u(x, E, p, i1, i2)
            step = jnp.linalg.solve(jac(x, E, p, i1, i2), -f)
            size = jnp.max(jnp.abs(step))
            step = jnp.where(jnp.isfinite(size), step * jnp.minimum(1.0, 0.25 / size), 0.0)
            return x + step

        x = jax.lax.fori_loop(0, n_iter, body, x)
        f = _field_u(x, E, p, i1, i2)
        xp = jnp.stack([x[0], jnp.tanh(x[1])])
        return xp, f, _jacobian(xp, E, p, i1, i2)

    return jax.vmap(one)(x0)


def classify_jacobian(jac, rtol: float = 1e-6) -> tuple[str, str]:
    """classify_jacobian(jac, rtol=1e-6) -> (kind, stability) of a planar stationary point.

    Parameters
    ----------
    jac : array, shape (2, 2)
        Jacobian of the planar field at the point, 1/s.
    rtol : float
        A trace below rtol * sqrt(|det|) counts as zero (a centre), a determinant below
        rtol * (the squared Frobenius norm) as zero (degenerate).

    Returns
    -------
    tuple of str
        See ``StationaryPoint``.
    """
    jac = np.asarray(jac, np.float64)
    tr = float(np.trace(jac))
    det = float(np.linalg.det(jac))
    scale = float(np.sum(jac * jac))
    if abs(det) <= rtol * scale:
        return DEGENERATE, "neutral"
    if det < 0:
        return SADDLE, "unstable"
    if abs(tr) <= rtol * math.sqrt(det):
        return CENTRE, "neutral"
    kind = FOCUS if tr * tr < 4.0 * det else NODE
    return kind, ("stable" if tr < 0 else "unstable")


def stationary_points(
    E: float,
    p: ModelParams,
    i1: float,
    i2: float,
    *,
    p_max: float = P_MAX,
    seeds: tuple[int, int] = (36, 31),
) -> tuple[StationaryPoint, ...]:
    """stationary_points(E, p, i1, i2, *, p_max=0.999) -> the stationary points of (17) at
    frozen E and constant currents, in the (Delta, P) plane.

    Parameters
    ----------
    E : float
        Frozen excitation, rad^2/s^2.
    p : ModelParams
        Uniform (scalar) parameters; ``conservative(p)`` drops the dissipation.
    i1, i2 : float
        Constant currents, A.
    p_max : float
        Points with |P| >= p_max are the singular boundary (localized state) and left out.
    seeds : tuple of int
        Newton starts: seeds[0] phases over [-pi, pi) times seeds[1] values of u = artanh P
        over [-artanh p_max, artanh p_max]. A root is accepted when both rows of the field
        are below ROOT_TOL.

    Returns
    -------
    tuple of StationaryPoint
        Sorted by Delta, then P; Delta in (-pi, pi].
    """
    D = np.linspace(-math.pi, math.pi, seeds[0], endpoint=False)
    umax = math.atanh(p_max)
    U = np.linspace(-umax, umax, seeds[1])
    x0 = np.stack(np.meshgrid(D, U, indexing="ij"), -1).reshape(-1, 2)
    x, f, jac = (np.asarray(a) for a in _newton(jnp.asarray(x0), E, p, i1, i2))
    ok = np.all(np.isfinite(f), axis=1) & np.all(np.abs(f) < ROOT_TOL, axis=1)
    ok &= np.abs(x[:, 1]) < p_max
    found: list[StationaryPoint] = []
    for (d, P), J in zip(x[ok], jac[ok], strict=True):
        d = float(math.pi - (math.pi - d) % (2.0 * math.pi))  # (-pi, pi]
        if any(_same(d, P, q) for q in found):
            continue
        kind, stability = classify_jacobian(J)
        ev = np.linalg.eigvals(J)
        ev = tuple(complex(v) for v in sorted(ev, key=lambda v: (v.real, v.imag)))
        found.append(StationaryPoint(d, float(P), kind, stability, ev))
    return tuple(sorted(found, key=lambda q: (q.Delta, q.P)))


def _same(d: float, P: float, q: StationaryPoint, atol: float = 1e-6) -> bool:
    dd = abs((d - q.Delta + math.pi) % (2.0 * math.pi) - math.pi)
    return dd < atol and abs(P - q.P) < atol


@partial(jax.jit, static_argnames=("n_steps",))
def _flow(x0, E, p, currents, dt, n_steps: int):
    D0, P0 = x0
    i1, i2 = currents

    def rhs(x):
        dD, dP = portrait_field(x[0], x[1], E, p, i1, i2)
        return jnp.stack([dD, dP])

    def body(_, carry):
        x, lo, hi, live = carry
        k1 = rhs(x)
        k2 = rhs(x + 0.5 * dt * k1)
        k3 = rhs(x + 0.5 * dt * k2)
        k4 = rhs(x + dt * k3)
        new = x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        ok = live & jnp.all(jnp.isfinite(new), axis=0)
        x = jnp.where(ok, new, x)
        lo = jnp.minimum(lo, x[1])
        hi = jnp.maximum(hi, x[1])
        live = ok & (jnp.abs(x[1]) < P_MAX)
        return x, lo, hi, live

    x = jnp.stack([D0, P0])
    live = jnp.abs(P0) < P_MAX
    x, lo, hi, _ = jax.lax.fori_loop(0, n_steps, body, (x, P0, P0, live))
    return x[0], x[1], lo, hi


def frozen_flow(
    start: tuple,
    E: float,
    p: ModelParams,
    currents: tuple[float, float],
    *,
    t_end: float,
    dt: float = 0.01,
) -> dict[str, np.ndarray]:
    """frozen_flow((Delta0, P0), E, p, (i1, i2), *, t_end, dt=0.01) -> where the frozen-E
    flow of (17) takes each start (RK4, fixed step).

    A start stops where |P| reaches P_MAX (the singular boundary, a localized state) or its
    state turns non-finite.

    Parameters
    ----------
    start : tuple of two arrays, shape (B,)
        The starts Delta0 (rad) and P0 (unitless).
    E, p
        As for ``stationary_points``.
    currents : tuple of float
        Constant coil currents i1, i2, A.
    t_end, dt : float
        Horizon and step, s.

    Returns
    -------
    dict of str to numpy.ndarray, shape (B,)
        "Delta", "P": the state at t_end (or where it stopped); "P_min", "P_max": the
        extremes of P along the way.
    """
    n = max(1, round(t_end / dt))
    x0 = tuple(jnp.asarray(v, jnp.float64) for v in start)
    out = _flow(x0, E, p, currents, dt, n)
    return dict(zip(("Delta", "P", "P_min", "P_max"), (np.asarray(v) for v in out), strict=True))


def _bisect(pred, bracket: tuple[float, float], tol: float) -> float:
    """The point in bracket = [lo, hi] where pred changes from pred(lo) (to within tol)."""
    lo, hi = bracket
    at_lo = pred(lo)
    if pred(hi) == at_lo:
        raise ValueError(f"no change between {lo:g} and {hi:g}: bracket the change")
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        if pred(mid) == at_lo:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def count_change_current(
    E: float,
    p: ModelParams,
    direction: tuple[float, float],
    bracket: tuple[float, float],
    *,
    tol: float = 1e-4,
    p_max: float = P_MAX,
) -> float:
    """count_change_current(E, p, direction, (lo, hi), *, tol=1e-4) -> the current amplitude
    s in [lo, hi] where the number of stationary points at (i1, i2) = s * direction changes
    (bisection; one change in the bracket), A.

    Raises
    ------
    ValueError
        The count is the same at lo and hi.
    """

    def count(s: float) -> int:
        return len(stationary_points(E, p, s * direction[0], s * direction[1], p_max=p_max))

    return _bisect(count, bracket, tol)


def count_change_energy(
    p: ModelParams,
    i1: float,
    i2: float,
    bracket: tuple[float, float],
    *,
    tol: float = 1e-3,
    p_max: float = P_MAX,
) -> float:
    """count_change_energy(p, i1, i2, (lo, hi), *, tol=1e-3) -> the frozen E in [lo, hi] where
    the number of stationary points changes (bisection; one change in the bracket), e.g.
    the inphase point splitting into a saddle and two local modes, rad^2/s^2.

    Raises
    ------
    ValueError
        The count is the same at lo and hi.
    """
    return _bisect(lambda E: len(stationary_points(E, p, i1, i2, p_max=p_max)), bracket, tol)


def stability_change_energy(
    p: ModelParams,
    i1: float,
    i2: float,
    near: tuple[float, float],
    bracket: tuple[float, float],
    *,
    tol: float = 1e-3,
) -> float:
    """stability_change_energy(p, i1, i2, near, (lo, hi), *, tol=1e-3) -> the frozen E in
    [lo, hi] where the stationary point nearest to ``near`` = (Delta, P) changes its
    stability (e.g. the inphase focus from unstable to stable), rad^2/s^2.

    Raises
    ------
    ValueError
        Its stability is the same at lo and hi.
    """

    def stability(E: float) -> str:
        pts = stationary_points(E, p, i1, i2)
        q = min(pts, key=lambda q: _distance(q, near))
        return q.stability

    return _bisect(stability, bracket, tol)


def _distance(q: StationaryPoint, near: tuple[float, float]) -> float:
    dd = abs((q.Delta - near[0] + math.pi) % (2.0 * math.pi) - math.pi)
    return math.hypot(dd, q.P - near[1])
