"""[uncertainty] and [realism]: the schema of the robustness studies and their checks."""

from __future__ import annotations

import math
from typing import Any, Literal

import numpy as np
from pydantic import model_validator

import kernels as K

from .dims import REALISM_DIMS, spread_dims
from .fields import StrictSection, key
from .grid import grid_values
from .sections import MULTIFIDELITY

#: most rigs a grid point may draw (each is a lane of the batch)
MAX_SAMPLES = 65536
#: the rig's encoder (Sec. 2: HEDS-9040, 0.36 degree)
ENCODER_STEP = 0.36
#: the sensor's sampling period (the rig's DAQ rate, 1 kHz) when none is given, s
DAQ_PERIOD = 1e-3
#: time constant of the velocity estimator's low-pass when none is given, s
VELOCITY_FILTER = 0.005
#: the seed of the measurement noise when the config has no [uncertainty]
DEFAULT_SEED = 1


class Spread(StrictSection):
    """One uncertain parameter: ``{dist = "uniform"|"normal", rel = r}`` (value times 1 + r U(-1,
    1), or 1 + r N(0, 1)) or ``{dist, abs = s}`` (value + s U(-1, 1), or + s N(0, 1)); normal
    draws are truncated (redrawn) to keep the parameter > 0."""

    dist: Literal["uniform", "normal"] = key(
        ..., doc="distribution of the standard draw x: U(-1, 1) or N(0, 1) (truncated: the "
        "parameter stays > 0)",
    )  # fmt: skip
    rel: float | None = key(
        None, ge=0, units="1",
        doc="relative spread r: the parameter times 1 + r x (uniform: r < 1; normal: r <= 1); "
        "give rel or abs",
    )  # fmt: skip
    abs: float | None = key(
        None, ge=0,
        doc="absolute spread s in the parameter's units ([model.params]): the parameter plus "
        "s x (uniform: below the nominal value); give rel or abs",
    )  # fmt: skip

    @model_validator(mode="after")
    def _one_kind(self):
        if (self.rel is None) == (self.abs is None):
            raise ValueError("give exactly one of rel (relative spread) or abs (absolute spread)")
        if self.dist == "uniform" and self.rel is not None and not self.rel < 1:
            raise ValueError(f"rel = {self.rel} must be < 1 for a uniform spread (the value > 0)")
        if self.dist == "normal" and self.rel is not None and not self.rel <= 1:
            raise ValueError(
                f"rel = {self.rel} must be <= 1 for a normal spread (beyond it the truncation "
                "to a positive value dominates the distribution)"
            )
        return self

    @property
    def kind(self) -> str:
        """ "rel" or "abs"."""
        return "rel" if self.rel is not None else "abs"

    @property
    def value(self) -> float:
        return float(self.rel if self.rel is not None else self.abs)


def _spread_key(name: str) -> Any:
    units, long_name = K.RIG_ATTRS[name]
    shown = f" ({units})" if units and units != "1" else ""
    return key(None, doc=f"spread of {name}, {long_name}{shown}: a spread table")


class UncertainParams(StrictSection):
    """[uncertainty.params]: a Spread per uncertain Table 2 / Table 1 parameter."""

    a: Spread | None = _spread_key("a")
    b: Spread | None = _spread_key("b")
    c1: Spread | None = _spread_key("c1")
    c2: Spread | None = _spread_key("c2")
    ce: Spread | None = _spread_key("ce")
    ke: Spread | None = _spread_key("ke")
    J: Spread | None = _spread_key("J")
    mgs: Spread | None = _spread_key("mgs")
    R: Spread | None = _spread_key("R")
    L: Spread | None = _spread_key("L")

    def items(self) -> list[tuple[str, Spread]]:
        """(parameter, Spread) of every uncertain parameter, in kernels.RIG_FIELDS order."""
        return [(f, getattr(self, f)) for f in K.RIG_FIELDS if getattr(self, f) is not None]


assert tuple(UncertainParams.model_fields) == K.RIG_FIELDS, "one spread per rig field"


class UncertaintySection(StrictSection):
    """[uncertainty]: ``samples`` rigs per grid point, ``seed`` of the draws (and of the
    measurement noise), ``keep_samples`` (per-sample metrics on a ``sample`` dimension),
    ``controller`` ("nominal": the controller and the experimenter assume the nominal rig;
    "true": they know the sampled one) and ``params`` (the spreads)."""

    samples: int = key(
        64, ge=1, le=MAX_SAMPLES, doc="rigs drawn per grid point (each one lane of the batch)"
    )
    seed: int = key(
        1, ge=0, lt=2**64,
        doc="seed of the counter-based draws (Philox4x32-10 keyed by seed, grid index, sample "
        "index) of the rigs and of the measurement noise",
    )  # fmt: skip
    keep_samples: bool = key(
        False, doc="also keep every metric per sampled rig, on a trailing `sample` dimension"
    )
    controller: Literal["nominal", "true"] = key(
        "nominal",
        doc="the rig the controller's observation (9), (13), (23) and the map (15) of the "
        "initial state assume: the nominal one, or the sampled (true) one; the metrics are "
        "always the sampled rig's",
    )
    params: UncertainParams = key(
        UncertainParams(), doc="the spread of each uncertain Table 2/Table 1 parameter"
    )


class RealismSection(StrictSection):
    """[realism]: sensor and actuator imperfections, each off unless given (kernels._realism).

    ``encoder_step`` (degree; the rig's is 0.36) quantizes the measured angles;
    ``noise_std`` (degree) adds seeded Gaussian noise to them; with either, the angles are
    sampled every ``daq_period`` (s, default 0.001, a whole number of the model's steps) and
    the controller's velocities are the three-point backward difference of the samples
    low-passed with time constant ``velocity_filter`` (s, default 0.005); ``update_period``
    (s, a whole number of the model's steps, and of daq_period with a sensor) evaluates the
    law every period and holds it (zero-order hold); ``i_max`` (A) limits the current;
    ``coil_dynamics`` adds L di/dt = R (i_cmd - i) with the rig's L and R (Table 1: 22 mH,
    10.9 ohm); ``v_max`` (V, with coil_dynamics) limits the driver's voltage R i_cmd.
    """

    encoder_step: float | None = key(
        None, gt=0, units="degree",
        doc="quantization step of the measured angles (the rig's encoder: 0.36); full model "
        "only",
    )  # fmt: skip
    velocity_filter: float | None = key(
        None, ge=0, units="s",
        doc="time constant of the first-order low-pass on the velocity estimate (three-point "
        "backward difference of the measured angles; 0: none); default 0.005 with a sensor "
        "stage; full model only",
    )  # fmt: skip
    noise_std: float | None = key(
        None, ge=0, units="degree",
        doc="standard deviation of Gaussian noise on the measured angles, every step, seeded "
        "by uncertainty.seed (else 1); full model only",
    )  # fmt: skip
    daq_period: float | None = key(
        None, gt=0, units="s",
        doc="sampling period of the sensor stage (encoder_step, noise_std): the angles are "
        "measured, the velocities estimated and the law updated every daq_period, "
        "independent of the integrator's step; a whole number of the model's steps; default "
        "0.001 (1 kHz) with a sensor stage; full model only",
    )  # fmt: skip
    update_period: float | None = key(
        None, gt=0, units="s",
        doc="control update period: the law is evaluated every period and its currents held "
        "(zero-order hold); a whole number of the model's steps (and of daq_period with a "
        "sensor stage)",
    )  # fmt: skip
    i_max: float | None = key(
        None, gt=0, units="A", doc="current limit of the driver: each coil current within +-i_max"
    )
    coil_dynamics: bool = key(
        False,
        doc="first-order coil currents L di/dt = R (i_cmd - i) as states, with the rig's L and "
        "R (Table 1: 22 mH, 10.9 ohm); needs dt <= L/R; full model only",
    )
    v_max: float | None = key(
        None, gt=0, units="V",
        doc="supply voltage limit of the coil driver (|R i_cmd| <= v_max); with coil_dynamics",
    )  # fmt: skip


#: realism keys (and grid dimensions) that need the full model's angles or time step
_FULL_ONLY = (
    "encoder_step", "noise_std", "velocity_filter", "daq_period", "coil_dynamics", "v_max"
)  # fmt: skip
_SPREAD_KINDS = ("rel", "abs")


def study_dims() -> tuple[str, ...]:
    """The grid dimensions that do not key the draws (spreads and realism settings)."""
    return (*spread_dims(), *REALISM_DIMS)


# -- validation -------------------------------------------------------------------------------


def has_realism(cfg) -> bool:
    """A [realism] table, or realism settings among the grid's dimensions."""
    return cfg.realism is not None or any(d in REALISM_DIMS for d in cfg.grid.entries())


def realism_of(cfg) -> RealismSection:
    """The config's [realism], or the section with every stage off."""
    return cfg.realism if cfg.realism is not None else RealismSection()


def _grid_vals(cfg, name: str) -> np.ndarray | None:
    entries = cfg.grid.entries()
    return grid_values(name, entries[name]) if name in entries else None


def _values(cfg, name: str) -> np.ndarray | None:
    """Every value a realism key takes in a sweep: its grid values, else its [realism] value
    (None: off)."""
    vals = _grid_vals(cfg, name)
    if vals is not None:
        return vals
    v = getattr(realism_of(cfg), name)
    return None if v is None or v is False else np.array([float(v)])


def _shown(cfg, name: str) -> str:
    """A realism key's value (or grid values) as an error message shows it."""
    if name == "coil_dynamics":
        return "true"
    vals = _values(cfg, name)
    if vals is None:
        return "none"
    return f"{vals[0]:g}" if vals.size == 1 else "[" + ", ".join(f"{v:g}" for v in vals) + "]"


def _is_on(cfg, name: str) -> bool:
    if name == "coil_dynamics":
        return realism_of(cfg).coil_dynamics
    return _values(cfg, name) is not None


def check_studies(cfg) -> None:
    """check_studies(cfg) -> None if [uncertainty], [realism] and the study dimensions of the
    grid fit the model and each other; else ValueError with a one-line message that names the
    key."""
    entries = cfg.grid.entries()
    if cfg.model.kind == MULTIFIDELITY:
        asked = [k for k in ("uncertainty", "realism") if getattr(cfg, k) is not None]
        asked += [f"grid.{d}" for d in study_dims() if d in entries]
        if asked:
            raise ValueError(
                f"{asked[0]} is not available for model.kind = 'multifidelity' (its trust rule "
                "compares one nominal rig's labels of the two models); use model.kind = 'full' "
                "or 'averaged'"
            )
    # the sensors read angles: a form whose state is not the angles (the averaged ones) does
    # not resolve the carrier oscillation they act on, nor the coil's time constant
    full = not K.MODELS[cfg.model.form].reconstructs_angles
    step_key = cfg.model_dt_key
    dt = cfg.model_dt
    for name in _FULL_ONLY:
        if not full and _is_on(cfg, name):
            where = "grid" if name in entries else "realism"
            shown = _shown(cfg, name)
            why = {
                "coil_dynamics": (
                    f"its step integrator.{step_key} = {dt} s is "
                    f"{dt / _tau(cfg):.0f} x the coil time constant L/R = {_tau(cfg) * 1e3:.2g} "
                    "ms (explicit RK4 needs dt < 2.8 L/R, and the lag is invisible at the "
                    "beating scale); use model.kind = 'full', or realism.i_max for a supply limit"
                ),
                "v_max": "the supply limit acts through coil_dynamics; use realism.i_max",
            }.get(
                name,
                f"the {cfg.model.kind} model does not resolve the carrier oscillation on which "
                "the encoder and the angle noise act; use model.kind = 'full'",
            )
            raise ValueError(
                f"{where}.{name} = {shown} is not available for the {cfg.model.kind} model: {why}"
            )
    sensing = _is_on(cfg, "encoder_step") or _is_on(cfg, "noise_std")
    if _is_on(cfg, "velocity_filter") and not sensing:
        raise ValueError(
            f"realism.velocity_filter = {_shown(cfg, 'velocity_filter')} filters the velocity "
            "estimated from measured angles: it needs realism.encoder_step or realism.noise_std"
        )
    if _is_on(cfg, "daq_period") and not sensing:
        raise ValueError(
            f"realism.daq_period = {_shown(cfg, 'daq_period')} is the sampling period of the "
            "angle sensor: it needs realism.encoder_step or realism.noise_std"
        )
    if sensing:
        _check_daq(cfg)
    if _is_on(cfg, "v_max") and not realism_of(cfg).coil_dynamics:
        raise ValueError(
            f"realism.v_max = {_shown(cfg, 'v_max')} limits the coil driver's voltage: it "
            "needs realism.coil_dynamics = true (or give the current limit realism.i_max)"
        )
    period = _values(cfg, "update_period")
    if period is not None:
        for v in period:
            n = round(v / dt)
            if n < 1 or abs(n * dt - v) > 1e-9 * max(1.0, v):
                where = "grid" if "update_period" in entries else "realism"
                raise ValueError(
                    f"{where}.update_period = {v:g} must be a whole multiple (>= 1) of the "
                    f"{cfg.model.kind} model's step integrator.{step_key} = {dt}"
                )
    for name in ("encoder_step", "update_period", "i_max", "v_max"):
        vals = _grid_vals(cfg, name)
        if vals is not None and np.any(vals <= 0):
            raise ValueError(f"grid.{name} = {vals.min():g} is out of range; allowed: > 0")
    for name in ("noise_std", "velocity_filter"):
        vals = _grid_vals(cfg, name)
        if vals is not None and np.any(vals < 0):
            raise ValueError(f"grid.{name} = {vals.min():g} is out of range; allowed: >= 0")
    if realism_of(cfg).coil_dynamics:
        _check_coil(cfg)
    _check_spreads(cfg)


def _nearest_multiples(v: float, dt: float) -> str:
    k = max(1, math.floor(v / dt + 1e-9))
    below, above = k * dt, (k + 1) * dt
    return ", ".join(f"{x:.6g}" for x in sorted({below, above}) if x > 0)


def daq_period_of(cfg) -> float:
    """The sensor's sampling period, s: realism.daq_period, else DAQ_PERIOD."""
    r = realism_of(cfg)
    return DAQ_PERIOD if r.daq_period is None else float(r.daq_period)


def _check_daq(cfg) -> None:
    """The DAQ period is a whole number (>= 1) of the model's steps, and an update period a
    whole number of DAQ periods (the law updates on a sample)."""
    dt, step_key = cfg.model_dt, cfg.model_dt_key
    T = daq_period_of(cfg)
    given = realism_of(cfg).daq_period is not None
    n = round(T / dt)
    if n < 1 or abs(n * dt - T) > 1e-9 * max(1.0, T):
        what = f"realism.daq_period = {T:g}" + ("" if given else " (the default)")
        raise ValueError(
            f"{what} must be a whole multiple (>= 1) of the {cfg.model.kind} model's step "
            f"integrator.{step_key} = {dt:g}; nearest valid values: "
            f"{_nearest_multiples(T, dt)} (or change integrator.{step_key})"
        )
    period = _values(cfg, "update_period")
    for v in period if period is not None else ():
        m = round(v / T)
        if m < 1 or abs(m * T - v) > 1e-9 * max(1.0, v):
            where = "grid" if "update_period" in cfg.grid.entries() else "realism"
            raise ValueError(
                f"{where}.update_period = {v:g} must be a whole multiple (>= 1) of the sensor's "
                f"realism.daq_period = {T:g} (the law updates on a sample); nearest valid "
                f"values: {_nearest_multiples(v, T)}"
            )


def _rig_values(cfg, name: str) -> np.ndarray:
    """Every nominal value of a rig field in a sweep (preset, override, grid)."""
    vals = _grid_vals(cfg, name)
    if vals is not None:
        return vals
    override = getattr(cfg.model.params, name)
    preset = getattr(K.PRESETS[cfg.model.magnets], name)
    return np.array([float(preset if override is None else override)])


def _tau(cfg) -> float:
    """The smallest nominal coil time constant L/R of the sweep, s."""
    return float(_rig_values(cfg, "L").min() / _rig_values(cfg, "R").max())


def _check_coil(cfg) -> None:
    L_min, R_max = _rig_values(cfg, "L").min(), _rig_values(cfg, "R").max()
    for name in ("L", "R"):
        spread = getattr(cfg.uncertainty.params, name) if cfg.uncertainty else None
        if spread is None:
            continue
        if spread.dist == "normal":
            raise ValueError(
                f"uncertainty.params.{name}: a normal spread of the coil's {name} has no bound "
                "that keeps the coil time constant L/R above the step; with "
                "realism.coil_dynamics use dist = 'uniform'"
            )
        width = _spread_values(cfg, name, spread).max()
        if name == "L":
            L_min = L_min * (1 - width) if spread.kind == "rel" else L_min - width
        else:
            R_max = R_max * (1 + width) if spread.kind == "rel" else R_max + width
    tau = L_min / R_max if R_max > 0 else math.inf
    if not cfg.integrator.dt <= tau:
        raise ValueError(
            f"integrator.dt = {cfg.integrator.dt} must not exceed the coil time constant L/R = "
            f"{tau:.3g} s with realism.coil_dynamics (explicit RK4 on the coil current is "
            "inaccurate beyond it and unstable beyond 2.8 L/R); take a smaller dt or a larger "
            "model.params.L"
        )


def _spread_values(cfg, name: str, spread: Spread) -> np.ndarray:
    vals = _grid_vals(cfg, f"{name}_{spread.kind}")
    return vals if vals is not None else np.array([spread.value])


def _check_spreads(cfg) -> None:
    entries = cfg.grid.entries()
    unc = cfg.uncertainty
    for dim in entries:
        if dim not in spread_dims():
            continue
        name, kind = dim.rsplit("_", 1)
        spread = getattr(unc.params, name) if unc is not None else None
        if spread is None or spread.kind != kind:
            raise ValueError(
                f"grid.{dim} sweeps the {kind} spread of {name}, but uncertainty.params.{name} "
                f"has no {kind} spread; add uncertainty.params.{name} = "
                f'{{dist = "normal", {kind} = ...}}'
            )
        vals = _grid_vals(cfg, dim)
        if np.any(vals < 0):
            raise ValueError(f"grid.{dim} = {vals.min():g} is out of range; allowed: >= 0")
        limit = 1.0 if spread.dist == "normal" else None
        if kind == "rel" and spread.dist == "uniform" and np.any(vals >= 1):
            raise ValueError(f"grid.{dim} = {vals.max():g}: a uniform rel spread must be < 1")
        if kind == "rel" and limit is not None and np.any(vals > limit):
            raise ValueError(f"grid.{dim} = {vals.max():g}: a normal rel spread must be <= 1")
    if unc is None:
        return
    for name, spread in unc.params.items():
        if spread.dist == "uniform" and spread.kind == "abs":
            width = _spread_values(cfg, name, spread).max()
            low = _rig_values(cfg, name).min()
            if not width < low:
                raise ValueError(
                    f"uncertainty.params.{name}: abs = {width:g} reaches below zero from the "
                    f"nominal {name} = {low:g}; a uniform abs spread must be smaller than it"
                )


def seed_of(cfg) -> int:
    """The seed of the draws and of the noise: uncertainty.seed, else DEFAULT_SEED."""
    return cfg.uncertainty.seed if cfg.uncertainty is not None else DEFAULT_SEED


def samples_of(cfg) -> int:
    """Rigs per grid point: uncertainty.samples, or 1 for a nominal sweep."""
    return cfg.uncertainty.samples if cfg.uncertainty is not None else 1


def describe_studies(cfg) -> dict[str, str]:
    """describe_studies(cfg) -> {"uncertainty": text, "realism": text}: one line each (store
    attributes and `sweep status`); absent keys where the section is off."""
    out = {}
    unc = cfg.uncertainty
    if unc is not None:
        spreads = (
            ", ".join(f"{n} {s.dist} {s.kind} {s.value:g}" for n, s in unc.params.items())
            or "no parameter spread"
        )
        swept = [d for d in cfg.grid.entries() if d in spread_dims()]
        if swept:
            spreads += f" (spread swept: {', '.join(swept)})"
        out["uncertainty"] = (
            f"{unc.samples} samples per point, seed {unc.seed}, controller observes the "
            f"{unc.controller} rig; {spreads}"
        )
    parts = []
    entries = cfg.grid.entries()
    r = realism_of(cfg)
    for name, (units, _) in REALISM_DIMS.items():
        if name in entries:
            parts.append(f"{name} swept ({units})")
        elif getattr(r, name) is not None:
            parts.append(f"{name} {getattr(r, name):g} {units}")
    if any(n in entries or getattr(r, n) is not None for n in ("encoder_step", "noise_std")):
        if r.daq_period is not None:
            parts.append(f"angles sampled every daq_period {r.daq_period:g} s")
        if "velocity_filter" not in entries and r.velocity_filter is None:
            parts.append(f"velocity_filter {VELOCITY_FILTER:g} s (default)")
        parts.append(
            "velocities: three-point backward difference of the measured angles, low-passed"
        )
    if r.coil_dynamics:
        parts.append("coil dynamics L di/dt = R (i_cmd - i)")
    if parts:
        out["realism"] = "; ".join(parts)
    return out
