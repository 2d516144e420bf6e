"""From a validated Config to kernel calls: initial states, per-point parameters, metrics.

``evaluate_points(cfg, points)`` is the one bridge the sweep engine, the benchmarks and the
tests use: it integrates a batch of grid points and returns the metrics of SPEC section 3
(and of any registered metric record).
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

import kernels as K

from ..config import Config, core_dims, has_realism, samples_of
from .lanes import aggregate, realism_inputs, sampled_rig
from .records import Records


@dataclass(frozen=True)
class Problem:
    """The static part of a config.

    Parameters
    ----------
    model : kernels.Model
        The record of ``cfg.model.form`` bound to the config's [model] options of it (the
        records' ``model``).
    controller : kernels.Controller
        The law record bound to its options and the target.
    metrics : tuple of kernels.Metric
        The metric records to stream.
    dt : float
        The model's step, s: integrator.dt (full model) or integrator.averaged_dt.
    t_end : float
        Horizon, s.
    dtype : type
        numpy.float64 or numpy.float32 (integrator.precision).
    """

    model: K.Model
    controller: K.Controller
    metrics: tuple[K.Metric, ...]
    dt: float
    t_end: float
    dtype: type

    @classmethod
    def from_config(cls, cfg: Config, records: Records | None = None) -> Problem:
        """Problem.from_config(cfg, records=None) -> Problem.

        ``records`` (the law and metric records, as a sweep task carries them) default to
        this process's registries (``Records.from_config``).
        """
        records = records or Records.from_config(cfg)
        ctrl = K.Controller(
            records.law, target=cfg.control.target, **cfg.control.options_for(records.law)
        )
        dtype = np.float32 if cfg.integrator.precision == "float32" else np.float64
        model = records.model_for(cfg)
        dt = getattr(cfg.integrator, model.step)
        return cls(model, ctrl, records.metrics, dt, cfg.integrator.t_end, dtype)

    @property
    def spec(self) -> K.Spec:
        """The kernels' record of these static parts."""
        return K.Spec(
            self.model,
            self.controller,
            dt=self.dt,
            t_end=self.t_end,
            metrics=self.metrics,
            dtype=self.dtype,
        )


def rig_params(cfg: Config, points: dict[str, np.ndarray] | None = None) -> K.RigParams:
    """rig_params(cfg, points=None) -> RigParams of the config.

    Parameters
    ----------
    cfg : Config
    points : dict of str to array, optional
        Swept values, arrays of shape (n,); those named like a rig field replace it.

    Returns
    -------
    kernels.RigParams
        The Table 2 preset with the [model.params] overrides, then the swept values.
    """
    rig = K.PRESETS[cfg.model.magnets]
    overrides = {k: v for k, v in cfg.model.params.model_dump().items() if v is not None}
    rig = rig._replace(**overrides)
    if points:
        rig = rig._replace(**{k: v for k, v in points.items() if k in K.RIG_FIELDS})
    return rig


def gains(
    cfg: Config,
    points: dict[str, np.ndarray] | None = None,
    law: K.ControlLaw | None = None,
) -> dict[str, float | np.ndarray]:
    """gains(cfg, points=None, law=None) -> the law's gains.

    Parameters
    ----------
    cfg : Config
    points : dict of str to array, optional
        Swept values, arrays of shape (n,).
    law : kernels.ControlLaw, optional
        The record (default: the registered ``cfg.control.law``).

    Returns
    -------
    dict of str to float or array
        Each gain of the law: its swept values where the grid has that dimension, else the
        [control] value.
    """
    law = law or K.LAWS[cfg.control.law]
    values: dict[str, float | np.ndarray] = dict(cfg.control.gains_for(law))
    for k in values:
        if points and k in points:
            values[k] = points[k]
    return values


def thresholds(cfg: Config) -> K.Thresholds:
    """thresholds(cfg) -> kernels.Thresholds of [success] (s_reach, s_hold, e_floor) and
    [model] (phi_max in rad, p_singular)."""
    return K.Thresholds(
        s_reach=cfg.success.s_reach,
        s_hold=cfg.success.s_hold,
        e_floor=cfg.success.e_floor,
        phi_max=cfg.model.phi_max,
        p_singular=cfg.model.p_singular,
    )


#: kernels.model_params in one compiled call: op by op, each of its operations compiles a
#: program of its own on a worker's first chunk (benchmarks/RESULTS.md); the same values (the
#: rig's numbers are arguments, never folded at compile time)
_model_params = jax.jit(K.model_params)


def kick_of_lanes(kick: K.Kick | None, n: int, size: int, S: int) -> K.Kick | None:
    """The per-point (or per point and sample) kick of ``evaluate_points`` on its lanes:
    padded to ``size`` points by repeating the last, then point-major as the samples are."""
    if kick is None:
        return None
    step = np.asarray(kick.step, np.int64).reshape(n, -1)
    du = np.asarray(kick.du, np.float64).reshape(4, n, -1)
    step = np.broadcast_to(step, (n, S))
    du = np.broadcast_to(du, (4, n, S))
    step = np.concatenate([step, np.repeat(step[-1:], size - n, axis=0)])
    du = np.concatenate([du, np.repeat(du[:, -1:], size - n, axis=1)], axis=1)
    return K.Kick(step.reshape(-1), du.reshape(4, -1))


def evaluate_points(
    cfg: Config,
    points: dict[str, np.ndarray],
    *,
    pad_to: int | None = None,
    records: Records | None = None,
    index: np.ndarray | None = None,
    kick: K.Kick | None = None,
    **kw,
) -> dict[str, np.ndarray]:
    """evaluate_points(cfg, points, *, pad_to=None, records=None, index=None, kick=None) ->
    metrics of each point.

    Parameters
    ----------
    cfg : Config
    points : dict of str to numpy.ndarray
        1-D arrays of equal length n for E0, P0, Delta0 and the law's gains, and any other
        dimension (rig values, gains, spreads, realism settings).
    pad_to : int, optional
        Pad the batch (repeating the last point) to this many points, so that every chunk has
        one shape and compiles once; results are sliced back to n.
    records : Records, optional
        The law and metric records (a sweep task's); default this process's registries.
    index : numpy.ndarray of int, optional
        What keys each point's draws (``lanes.draw_index``: its grid index over the
        non-study dimensions); default 0..n-1. Only [uncertainty] draws and [realism] noise
        read it.
    kick : kernels.Kick, optional
        A kick per point: step (n,) and du (4, n); with [uncertainty], per sampled rig: step
        (n, samples) and du (4, n, samples) (or the per-point shapes, shared by the samples).
    **kw
        The fields of ``kernels.Schedule``; ``early_exit`` defaults to
        integrator.early_exit.

    Returns
    -------
    dict of str to numpy.ndarray
        One array of shape (n,) per metric record; with [uncertainty], of shape (n, samples)
        (one column per sampled rig), plus the aggregates of ``lanes.AGGREGATES`` of
        shape (n,).

    Raises
    ------
    ValueError
        A core dimension is missing from ``points``.
    kernels.PrecisionError
        The config asks for float64 while JAX float64 is off (``kernels.configure_jax()``).
    """
    prob = Problem.from_config(cfg, records)
    K.check_dtype(prob.dtype)
    n = len(points["E0"])
    missing = [k for k in core_dims(prob.controller.law) if k not in points]
    if missing:
        raise ValueError(f"points lack the dimensions {missing}")
    size = max(n, pad_to or n)
    pts = {
        k: np.concatenate([np.asarray(v, np.float64), np.repeat(np.asarray(v)[-1:], size - n)])
        for k, v in points.items()
    }
    index = np.arange(n) if index is None else np.asarray(index)
    index = np.concatenate([index, np.repeat(index[-1:], size - n)]).astype(np.uint32)
    # samples are lanes of the batch: point-major, sample k of point i at lane i * S + k
    S = samples_of(cfg)
    if cfg.uncertainty is not None:
        pts = {k: np.repeat(v, S) for k, v in pts.items()}
        sample = np.tile(np.arange(S, dtype=np.uint32), size)
        index = np.repeat(index, S)
    else:
        sample = np.zeros(size, np.uint32)
    nominal = rig_params(cfg, pts)
    plant = sampled_rig(cfg, nominal, pts, index, sample)
    sampled = plant is not nominal
    pts_j = {k: jnp.asarray(v, prob.dtype) for k, v in pts.items()}

    def model_params(rig):  # swept and sampled fields as arrays of the dtype, numbers as given
        arrays = {f: jnp.asarray(v, prob.dtype) for f, v in rig._asdict().items() if np.ndim(v)}
        return _model_params(rig._replace(**arrays), cfg.model.friction_eps)

    params = model_params(plant)
    # the controller and the experimenter assume the nominal rig (controller = "nominal")
    observer = None
    if sampled and cfg.uncertainty.controller == "nominal":
        observer = model_params(nominal)
    E0, P0, D0 = pts_j["E0"], pts_j["P0"], pts_j["Delta0"]
    s0 = None  # the exact initial share (sweep.config.thresholds: the tie rule at t = 0)
    if observer is None:  # the plant's own rig maps (E0, P0, Delta0): its P(0) is P0
        y0 = prob.model.from_epd(E0, P0, D0, params)
        s0 = prob.controller.sign * pts["P0"]
    else:
        y0 = prob.model.from_epd_by(E0, P0, D0, params, observer)
    g = gains(cfg, pts_j, prob.controller.law)
    realism = None
    if has_realism(cfg):
        realism, i_max = realism_inputs(cfg, pts, index, sample, plant)
        if i_max is not None:
            g[K.I_MAX] = i_max
    kw.setdefault("early_exit", cfg.integrator.early_exit)
    out = K.integrate_metrics(
        prob.spec,
        jnp.asarray(y0, prob.dtype),
        K.Inputs(params, g, thresholds(cfg), kick_of_lanes(kick, n, size, S), s0),
        schedule=K.Schedule(**kw),
        loop=K.Loop(observer, realism),
    )
    if cfg.uncertainty is None:
        return {k: v[:n] for k, v in out.items()}
    per_sample = {k: v.reshape(size, S)[:n] for k, v in out.items()}
    return {**per_sample, **aggregate(per_sample, cfg.integrator.t_end, cfg.model_dt)}
