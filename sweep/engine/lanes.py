"""The lanes of a batch beyond the grid point: the sampled rigs of [uncertainty], the sensor
and actuator inputs of [realism], and the reduction of a point's sampled lanes.

Uncertainty: each grid point is integrated for ``samples`` rigs, the samples being lanes of
the batch. Rig k of point i has its uncertain parameters drawn from Philox4x32-10 keyed by
(seed, i, k, the parameter): nothing depends on chunking, workers or resumption. The grid
index i counts the points over the grid's dimensions other than the study dimensions (the
spreads ``<param>_rel``/``<param>_abs`` and the realism dimensions), so every spread and every
update period sees the same standard draws of the same rigs (common random numbers: a curve
of success against spread compares like with like). Only what is uncertain is sampled; every
other parameter stays 0-d (uniform) in the kernels.

Semantics (``controller = "nominal"``, the default): the plant is the sampled rig; the
controller's observation and the experimenter's map (15) from (E0, P0, Delta0) to the initial
angles and velocities use the nominal rig (neither can know the true parameters); the metrics
are computed in the sampled rig's own energy variables. ``controller = "true"``: the
controller and the experimenter know the sampled rig.

A point's sampled lanes reduce to ``AGGREGATES`` (success_prob with its 95 % Wilson interval
success_lo, success_hi; t_reach_mean and t_reach_std over the samples that reached;
coil_energy_mean). The schema and checks of both sections are ``sweep.config.studies``'.

This module imports no JAX (the client validates configs and writes templates with it).
"""

from __future__ import annotations

import numpy as np

import kernels as K

from ..config import DAQ_PERIOD, VELOCITY_FILTER, Spread, realism_of, seed_of, study_dims
from ..store import StoreVar
from .reasons import NEEDED, REASON_VARS, reason_shares

# -- draws ------------------------------------------------------------------------------------

#: redraws of a truncated normal before giving up (each is rejected with probability
#: Phi(-1/rel) <= 0.16 at the largest allowed rel = 1)
MAX_ATTEMPTS = 64


def draw_index(grid, chunk: int) -> np.ndarray:
    """draw_index(grid, chunk) -> uint32 (n,): the flat C-order index of each point of the
    chunk over the grid's non-study dimensions (what keys the point's draws)."""
    study = set(study_dims())
    region = grid.region(chunk)
    keep = [i for i, d in enumerate(grid.dims) if d not in study]
    axes = [np.arange(s.start, s.stop) for s in region]
    mesh = np.meshgrid(*axes, indexing="ij")
    shape = tuple(grid.shape[i] for i in keep)
    if not keep:
        return np.zeros(grid.chunk_size(chunk), np.uint32)
    flat = np.ravel_multi_index([mesh[i].reshape(-1) for i in keep], shape)
    if flat.size and flat.max() >= 2**32:
        raise ValueError("a grid of more than 2**32 points cannot key its draws")
    return flat.astype(np.uint32)


def standard_draws(seed: int, index, sample, stream: int, dist: str, attempt: int = 0):
    """standard_draws(seed, index, sample, stream, dist, attempt=0) -> float64 draws of
    U(-1, 1) (dist "uniform") or N(0, 1) ("normal"), one per (index, sample) pair: Philox
    counter (attempt, stream, sample, index), key the seed's two words."""
    k0, k1 = K.seed_words(seed)
    words = K.philox4x32((attempt, stream, sample, index), (k0, k1), np)
    if dist == "uniform":
        return 2.0 * K.uniform53(words[0], words[1], np) - 1.0
    return K.normal_pair(words, np)[0]


def sample_field(seed: int, k: int, spread: Spread, nominal, width, index, sample):
    """The sampled values of rig field number ``k`` (RIG_FIELDS order) for lanes keyed by
    (index, sample): nominal (1 + width x) for a rel spread, nominal + width x for abs; normal
    x redrawn (next attempt) until the value is > 0."""
    stream = K.STREAM_RIG + k
    nominal = np.asarray(nominal, np.float64)
    width = np.asarray(width, np.float64)
    x = standard_draws(seed, index, sample, stream, spread.dist)

    def value(x):
        return nominal * (1.0 + width * x) if spread.kind == "rel" else nominal + width * x

    v = value(x)
    if spread.dist == "normal":
        bad = ~(v > 0) if spread.kind == "abs" else ~(1.0 + width * x > 0)
        attempt = 0
        while np.any(bad):
            attempt += 1
            if attempt >= MAX_ATTEMPTS:
                raise RuntimeError(f"{K.RIG_FIELDS[k]}: no positive draw in {MAX_ATTEMPTS} tries")
            x2 = standard_draws(seed, index, sample, stream, spread.dist, attempt)
            x = np.where(bad, x2, x)
            v = value(x)
            bad = ~(v > 0) if spread.kind == "abs" else ~(1.0 + width * x > 0)
    return v


def sampled_rig(cfg, rig: K.RigParams, pts: dict[str, np.ndarray], index, sample):
    """sampled_rig(cfg, rig, pts, index, sample) -> the plant's RigParams for the lanes.

    ``rig``: the nominal rig of the lanes (fields 0-d, or (L,) where the grid sweeps them);
    ``pts``: the lanes' grid values ((L,) each, for the spread dimensions); ``index``,
    ``sample``: (L,) uint32 keys. Only fields with a spread that is not 0 are replaced (by
    (L,) arrays); the others stay as they are (0-d stays 0-d).
    """
    unc = cfg.uncertainty
    if unc is None:
        return rig
    out = {}
    for name, spread in unc.params.items():
        dim = f"{name}_{spread.kind}"
        width = pts[dim] if dim in pts else spread.value
        if np.ndim(width) == 0 and float(width) == 0.0:
            continue  # no spread: the nominal value, uniform
        k = K.RIG_FIELDS.index(name)
        out[name] = sample_field(unc.seed, k, spread, getattr(rig, name), width, index, sample)
    return rig._replace(**out) if out else rig


def realism_inputs(cfg, pts: dict[str, np.ndarray], index, sample, rig: K.RigParams):
    """realism_inputs(cfg, pts, index, sample, rig) -> (kernels.Realism, i_max or None).

    Values from the grid where it sweeps them ((L,) per lane, from ``pts``), else from
    [realism]: angles in rad, the update period and the DAQ period in whole steps (the DAQ
    period None where it is one step: the per-step sensor), the coil's L of the plant's
    ``rig``. ``i_max`` is the driver's current limit (A) the controller clips at:
    realism.i_max and, with coil dynamics, v_max / R (the plant's R); None: no limit.
    """
    r = realism_of(cfg)
    dt = cfg.model_dt

    def val(name):
        if name in pts:
            return np.asarray(pts[name], np.float64)
        v = getattr(r, name)
        return None if v is None else np.float64(v)

    enc, noise = val("encoder_step"), val("noise_std")
    sensing = enc is not None or noise is not None
    period = val("update_period")
    filt = val("velocity_filter")
    if sensing and filt is None:
        filt = np.float64(VELOCITY_FILTER)
    # the DAQ period in whole steps (checked by sweep.config); one step: the per-step path
    daq = np.float64(DAQ_PERIOD if r.daq_period is None else r.daq_period)
    daq_every = int(np.rint(daq / dt)) if sensing else 1
    key = None
    if noise is not None:
        k0, k1 = K.seed_words(seed_of(cfg))
        key = K.NoiseKey(np.uint32(k0), np.uint32(k1), sample, index)
    realism = K.Realism(
        encoder_step=None if enc is None else np.deg2rad(enc),
        noise_std=None if noise is None else np.deg2rad(noise),
        velocity_filter=filt if sensing else None,
        update_every=None if period is None else np.rint(period / dt).astype(np.int32),
        coil_L=rig.L if r.coil_dynamics else None,
        noise_key=key,
        daq_every=None if daq_every == 1 else np.int32(daq_every),
    )
    i_max, v_max = val("i_max"), val("v_max")
    if v_max is not None:  # the driver applies V = R i_cmd within +-v_max
        lim_v = v_max / np.asarray(rig.R, np.float64)
        i_max = lim_v if i_max is None else np.minimum(i_max, lim_v)
    return realism, i_max


# -- per-point statistics ---------------------------------------------------------------------

#: two-sided 95 % normal quantile of the Wilson score interval
Z95 = 1.959963984540054


def wilson(k, n, z: float = Z95) -> tuple[np.ndarray, np.ndarray]:
    """wilson(k, n, z=Z95) -> (lo, hi): the Wilson score interval of a binomial proportion
    k/n at the two-sided normal quantile z (95 %: 1.96), clipped to [0, 1]."""
    k = np.asarray(k, np.float64)
    n = np.asarray(n, np.float64)
    p = k / n
    z2 = z * z
    denom = 1.0 + z2 / n
    center = (p + z2 / (2.0 * n)) / denom
    half = z * np.sqrt(p * (1.0 - p) / n + z2 / (4.0 * n * n)) / denom
    # at k = 0 and k = n the interval ends at 0 and 1 exactly (center -+ half rounds there)
    lo = np.where(k <= 0, 0.0, np.clip(center - half, 0.0, 1.0))
    hi = np.where(k >= n, 1.0, np.clip(center + half, 0.0, 1.0))
    return lo, hi


def _shifted_mean_std(x: np.ndarray, have: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean and sample standard deviation (ddof 1) along the last axis over ``have``, computed
    about the first value that is there: identical values give that value and 0 exactly."""
    n = have.sum(axis=-1)
    first = np.argmax(have, axis=-1)
    x0 = np.take_along_axis(x, first[..., None], axis=-1)
    d = np.where(have, x - x0, 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        md = d.sum(axis=-1) / n
        mean = np.where(n > 0, x0[..., 0] + md, np.nan)
        dev = np.where(have, d - md[..., None], 0.0)
        std = np.where(n > 1, np.sqrt((dev * dev).sum(axis=-1) / (n - 1)), np.nan)
    return mean, std


_NAN = float("nan")
_PROB = {"valid_range": [0.0, 1.0]}

#: the aggregates of an uncertain sweep, in store order
AGGREGATES: tuple[StoreVar, ...] = (
    StoreVar(
        "success_prob", "float64", _NAN, "1",
        "probability of success: share of the sampled rigs that reached and held",
        {**_PROB, "ancillary_variables": "success_lo success_hi", "cell_methods": "sample: mean"},
    ),
    StoreVar(
        "success_lo", "float64", _NAN, "1",
        "lower end of the 95 % Wilson score interval of success_prob", dict(_PROB),
    ),
    StoreVar(
        "success_hi", "float64", _NAN, "1",
        "upper end of the 95 % Wilson score interval of success_prob", dict(_PROB),
    ),
    StoreVar(
        "t_reach_mean", "float64", _NAN, "s",
        "mean of t_reach over the sampled rigs that reached (NaN: none reached)",
        {"cell_methods": "sample: mean (where reached)"},
    ),
    StoreVar(
        "t_reach_std", "float64", _NAN, "s",
        "sample standard deviation (ddof 1) of t_reach over the rigs that reached (NaN: fewer "
        "than 2)",
        {"cell_methods": "sample: standard_deviation (where reached)"},
    ),
    StoreVar(
        "coil_energy_mean", "float64", _NAN, "J",
        "mean coil Joule heat over the sampled rigs",
        {"cell_methods": "sample: mean"},
    ),
    *REASON_VARS,  # why the rigs that failed did: `sweep status`'s reasons
)  # fmt: skip


def aggregate(
    metrics: dict[str, np.ndarray], t_end: float | None = None, dt: float | None = None
) -> dict[str, np.ndarray]:
    """aggregate(metrics, t_end=None, dt=None) -> AGGREGATES of per-sample metrics of shape
    (n, samples); the reason shares (``sweep.engine.reasons``) need ``t_end`` and the model's
    step ``dt`` (s) and the metrics held, status and t_stop, and are left out without them."""
    success = np.asarray(metrics["success"]) == 1
    S = success.shape[-1]
    k = success.sum(axis=-1)
    lo, hi = wilson(k, S)
    t = np.asarray(metrics["t_reach"], np.float64)
    t_mean, t_std = _shifted_mean_std(t, np.isfinite(t))
    e = np.asarray(metrics["coil_energy"], np.float64)
    e_mean, _ = _shifted_mean_std(e, np.isfinite(e))
    return {
        "success_prob": k / S,
        "success_lo": lo,
        "success_hi": hi,
        "t_reach_mean": t_mean,
        "t_reach_std": t_std,
        "coil_energy_mean": e_mean,
        **(
            reason_shares(metrics, t_end, dt)
            if t_end is not None and dt is not None and all(k in metrics for k in NEEDED)
            else {}
        ),
    }
