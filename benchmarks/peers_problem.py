"""The benchmark problem every peer solves (``BenchProblem``: rig, step, horizon,
thresholds), what a peer returns (``PeerResult``), the benchmark points (``make_points``) and
the label on a sample grid (``labels_from_samples``, for the peers that save one)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

import kernels as K


@dataclass(frozen=True)
class BenchProblem:
    """The benchmark problem: rig parameters (8), step, horizon and success thresholds.

    Omega (rad/s), beta (1), zeta1, zeta2 (1/s), alpha (1), kmag = a/(b J) (1/(s^2 A)),
    b (rad^2), R (ohm, coil resistance: the project's coil_energy), friction_eps (rad/s);
    dt, t_end (s); thresholds as in ``K.Thresholds``. Built from a rig (``from_rig``), a Table 2
    preset (``from_preset``) or a sweep config (``from_config``).
    """

    Omega: float
    beta: float
    zeta1: float
    zeta2: float
    alpha: float
    kmag: float
    b: float
    R: float
    friction_eps: float = 1e-3
    dt: float = 1e-3
    t_end: float = 20.0
    s_reach: float = 0.9
    s_hold: float = 0.5
    e_floor: float = 0.01
    phi_max: float = 1.2

    @classmethod
    def from_rig(cls, rig: K.RigParams, friction_eps: float = 1e-3, **kw) -> BenchProblem:
        """from_rig(rig, friction_eps, dt=, t_end=, ...) -> the problem of a rig (8)."""
        p = K.model_params(rig, friction_eps)
        fields = ("Omega", "beta", "zeta1", "zeta2", "alpha", "kmag", "b", "R", "friction_eps")
        return cls(**{f: float(getattr(p, f)) for f in fields}, **kw)

    @classmethod
    def from_preset(cls, magnets: str = "small", friction_eps: float = 1e-3, **kw) -> BenchProblem:
        """from_preset(magnets, friction_eps, dt=, t_end=, ...) -> the problem for a preset."""
        return cls.from_rig(K.PRESETS[magnets], friction_eps, **kw)

    @classmethod
    def from_config(cls, cfg) -> BenchProblem:
        """from_config(cfg) -> the problem of a sweep ``Config``: its rig (the Table 2 preset
        with the [model.params] overrides), friction width, step, horizon and thresholds.

        The peers implement the full model, the ``feedback`` law (22) for target 2, float64:
        a config asking for anything else is a ValueError naming the key.
        """
        from sweep.engine.batch import rig_params

        need = {
            "model.kind": (cfg.model.kind, "full"),
            "model.friction_smoothing": (cfg.model.friction_smoothing, "tanh"),
            "control.law": (cfg.control.law, "feedback"),
            "control.target": (cfg.control.target, 2),
            "integrator.precision": (cfg.integrator.precision, "float64"),
        }
        for key, (got, want) in need.items():
            if got != want:
                raise ValueError(f"{key} = {got!r}: the benchmark peers implement only {want!r}")
        return cls.from_rig(
            rig_params(cfg),
            cfg.model.friction_eps,
            dt=cfg.integrator.dt,
            t_end=cfg.integrator.t_end,
            s_reach=cfg.success.s_reach,
            s_hold=cfg.success.s_hold,
            e_floor=cfg.success.e_floor,
            phi_max=cfg.model.phi_max,
        )

    @property
    def n_steps(self) -> int:
        return K.n_steps_for(self.dt, self.t_end)

    @property
    def consts(self) -> tuple[float, ...]:
        """(W2, c1, c2, ca, cb, km2, ib, ie, W26): the folded constants of (6)-(7).

        dv1/dt = -W2 phi1 - [c1 tanh(ie v1) + ca dv + cb dphi - W26 phi1^3 + km2 i0 Q phi1
        exp(-ib phi1^2)], dv2/dt likewise with c2, -ca, -cb and -km2 (i2 = +i0 Q, i1 = -i0 Q).
        """
        W = self.Omega
        W2 = W * W
        return (
            W2,
            2.0 * W * self.zeta1,
            2.0 * W * self.zeta2,
            2.0 * W * self.alpha,
            W2 * self.beta,
            2.0 * self.kmag,
            1.0 / self.b,
            1.0 / self.friction_eps,
            W2 / 6.0,
        )

    def model_params(self) -> K.ModelParams:
        return K.ModelParams(
            Omega=self.Omega,
            beta=self.beta,
            zeta1=self.zeta1,
            zeta2=self.zeta2,
            alpha=self.alpha,
            kmag=self.kmag,
            b=self.b,
            friction_eps=self.friction_eps,
            R=self.R,
        )

    def thresholds(self) -> K.Thresholds:
        return K.Thresholds(
            s_reach=self.s_reach, s_hold=self.s_hold, e_floor=self.e_floor, phi_max=self.phi_max
        )


class PeerResult(NamedTuple):
    """labels: success (B,) bool; steps: (trajectory, RK step) pairs computed;
    y_end: (4, B) state at each trajectory's stop, or None where the peer has none."""

    labels: np.ndarray
    steps: int
    y_end: np.ndarray | None = None


def make_points(n: int, seed: int = 0, prob: BenchProblem | None = None):
    """make_points(n, seed) -> (y0 (4, n), i0 (n,), epd (3, n)): random benchmark points.

    E0 in [5, 40] rad^2/s^2, P0 in [-0.9, 0.9], Delta0 in [0, 2 pi), i0 in [0.05, 0.5] A,
    mapped by (15) at delta = 0. The first m points of n > m are the m points of ``m``.
    """
    prob = prob or BenchProblem.from_preset()
    rng = np.random.default_rng(seed)
    u = rng.random((n, 4)).T  # row by row: a prefix of points is the same points
    E0 = 5.0 + 35.0 * u[0]
    P0 = -0.9 + 1.8 * u[1]
    D0 = 2.0 * np.pi * u[2]
    i0 = 0.05 + 0.45 * u[3]
    y0 = np.asarray(K.state_from_epd(E0, P0, D0, 0.0, prob.Omega), np.float64)
    return y0, i0, np.stack([E0, P0, D0])


# -- the label on samples (for the peers that save a grid) ----------------------------------


def labels_from_samples(phi1, v1, phi2, v2, prob: BenchProblem, valid_len=None) -> np.ndarray:
    """labels_from_samples(phi1, v1, phi2, v2, prob) -> success (B,) from samples (T, B).

    The metric semantics applied on the sample grid instead of every step: reached at the
    first sample with s >= s_reach, lost at a later sample with s < s_hold, stopped at the
    first sample with E < e_floor E(0), failed at a non-finite or abs(phi) > phi_max sample.
    valid_len (B,) limits trajectory j to its first valid_len[j] samples.
    """
    W2 = prob.Omega * prob.Omega
    E11 = 0.5 * (v1 * v1 + W2 * phi1 * phi1)
    E22 = 0.5 * (v2 * v2 + W2 * phi2 * phi2)
    E = E11 + E22
    with np.errstate(invalid="ignore", divide="ignore"):
        s = -(E11 - E22) / E
    T, B = E.shape
    idx = np.arange(T)[:, None]
    inside = np.ones((T, B), bool) if valid_len is None else idx < np.asarray(valid_len)[None]
    bad = ~(np.isfinite(E) & (np.abs(phi1) <= prob.phi_max) & (np.abs(phi2) <= prob.phi_max))
    floor = (E < prob.e_floor * E[0]) & (idx > 0)

    def first(mask):
        return np.where(mask.any(axis=0), mask.argmax(axis=0), T)

    t_bad = first(bad & inside)
    t_reach = first((s >= prob.s_reach) & inside)
    t_lost = first((s < prob.s_hold) & inside & (idx > t_reach[None]))
    t_last = np.full(B, T - 1) if valid_len is None else np.asarray(valid_len) - 1
    t_end = np.minimum(first(floor & inside), t_last)  # the natural stop: floor or horizon
    return (t_reach <= t_end) & (t_lost > t_end) & (t_bad > t_end)
