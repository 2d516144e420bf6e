"""From a validated Config to kernel calls: initial states, per-point parameters, metrics.

``evaluate_points(cfg, points)`` is the one bridge the sweep engine, the benchmarks and the
tests use: it integrates a batch of grid points and returns the metrics of SPEC section 3.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np

import kernels as K

from .config import CORE_DIMS, OPEN_LOOP_DIMS, Config


@dataclass(frozen=True)
class Problem:
    """The static part of a config: which model and law, step size and horizon.

    The full model steps with integrator.dt, the averaged model with integrator.averaged_dt.
    """

    model: K.Model
    controller: K.Controller
    dt: float
    t_end: float
    dtype: type

    @classmethod
    def from_config(cls, cfg: Config) -> Problem:
        if cfg.model.kind == "full":
            model = K.FULL
        else:
            model = K.ENVELOPE if cfg.model.averaged_form == "envelope" else K.EPD
        ctrl = K.Controller(law=cfg.control.law, coils=cfg.control.coils, target=cfg.control.target)
        dtype = np.float32 if cfg.integrator.precision == "float32" else np.float64
        return cls(model, ctrl, cfg.model_dt, cfg.integrator.t_end, dtype)


def rig_params(cfg: Config, points: dict[str, np.ndarray] | None = None) -> K.RigParams:
    """Table 2 preset with [model.params] overrides, then per-point swept rig values."""
    rig = K.PRESETS[cfg.model.magnets]
    overrides = {k: v for k, v in cfg.model.params.model_dump().items() if v is not None}
    rig = rig._replace(**overrides)
    if points:
        rig = rig._replace(**{k: v for k, v in points.items() if k in K.RIG_FIELDS})
    return rig


def gains(cfg: Config, points: dict[str, np.ndarray] | None = None) -> K.Gains:
    c = cfg.control
    values = {"i0": c.i0, "eta": c.eta, "A": c.A, "B": c.B, "tk": c.tk}
    for k in ("i0", "eta", *OPEN_LOOP_DIMS):
        if points and k in points:
            values[k] = points[k]
    return K.Gains(**values)


def thresholds(cfg: Config) -> K.Thresholds:
    return K.Thresholds(
        s_reach=cfg.success.s_reach,
        s_hold=cfg.success.s_hold,
        e_floor=cfg.success.e_floor,
        phi_max=cfg.model.phi_max,
        p_singular=cfg.model.p_singular,
    )


def initial_states(model: K.Model, E0, P0, Delta0, Omega) -> jnp.ndarray:
    """Initial states of the model from (E0, P0, Delta0), with (15) at delta = 0."""
    if model.name == "full":
        return K.state_from_epd(E0, P0, Delta0, 0.0, Omega)
    if model.name == "envelope":
        return K.envelope_from_epd(E0, P0, Delta0)
    return jnp.stack([E0 + 0 * P0, P0 + 0 * E0, Delta0 + 0 * E0])


def evaluate_points(
    cfg: Config, points: dict[str, np.ndarray], *, pad_to: int | None = None, **kw
) -> dict[str, np.ndarray]:
    """evaluate_points(cfg, points, *, pad_to=None) -> metrics of each point.

    points: 1-D arrays of equal length n for every core dimension (E0, P0, Delta0, i0, eta)
    and any extra dimension. ``pad_to`` pads the batch (repeating the last point) so that every
    chunk has one shape and compiles once; results are sliced back to n. Extra keyword
    arguments go to ``kernels.integrate_metrics``; ``early_exit`` defaults to
    integrator.early_exit.
    """
    prob = Problem.from_config(cfg)
    n = len(points["E0"])
    missing = [k for k in CORE_DIMS if k not in points]
    if missing:
        raise ValueError(f"points lack the dimensions {missing}")
    size = max(n, pad_to or n)
    pts = {
        k: np.concatenate([np.asarray(v, np.float64), np.repeat(np.asarray(v)[-1:], size - n)])
        for k, v in points.items()
    }
    pts = {k: jnp.asarray(v, prob.dtype) for k, v in pts.items()}
    rig = rig_params(cfg, pts)
    params = K.model_params(rig, cfg.model.friction_eps)
    y0 = initial_states(prob.model, pts["E0"], pts["P0"], pts["Delta0"], params.Omega)
    kw.setdefault("early_exit", cfg.integrator.early_exit)
    out = K.integrate_metrics(
        prob.model,
        prob.controller,
        jnp.asarray(y0, prob.dtype),
        params,
        gains(cfg, pts),
        dt=prob.dt,
        t_end=prob.t_end,
        thresholds=thresholds(cfg),
        **kw,
    )
    return {k: v[:n] for k, v in out.items()}
