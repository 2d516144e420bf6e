"""The TOML config (SPEC section 4): validated with pydantic, unknown keys are errors.

``load_config(path, overrides)`` returns a ``Config``; any problem raises ``ConfigError`` whose
message is one line naming the key, the value and what is allowed (the CLI exits 2 with it).
"""

from __future__ import annotations

import hashlib
import json
import math
import re
import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    TypeAdapter,
    ValidationError,
    field_validator,
    model_validator,
)

import kernels as K

#: the grid dimensions every sweep has, in store order
CORE_DIMS = ("E0", "P0", "Delta0", "i0", "eta")
#: the initial-state dimensions: (units, long_name, lowest value, highest value, rule)
_INITIAL_DIMS: dict[str, tuple[str, str, float, float, str]] = {
    "E0": ("rad2 s-2", "initial excitation E(0), trace of the energy matrix (9)", 0.0, math.inf,
           "E0 > 0"),
    "P0": ("1", "initial energy distribution P(0), eq. (13)", -1.0, 1.0, "-1 <= P0 <= 1"),
    "Delta0": ("rad", "initial phase shift Delta(0)", -math.inf, math.inf, ""),
}  # fmt: skip
#: the default control law
DEFAULT_LAW = "feedback_decay"


def extra_dims() -> tuple[str, ...]:
    """extra_dims() -> the names a [grid] may sweep besides CORE_DIMS.

    Returns
    -------
    tuple of str
        The Table 2/Table 1 rig values (kernels.RIG_FIELDS), then every sweepable gain of a
        registered control law (kernels.LAWS) that is not a core dimension.
    """
    gains = [n for n, g in K.gain_specs().items() if g.sweepable and n not in CORE_DIMS]
    return (*K.RIG_FIELDS, *gains)


def dim_attrs() -> dict[str, tuple[str, str]]:
    """dim_attrs() -> the coordinate CF attributes of every grid dimension.

    Returns
    -------
    dict of str to (str, str)
        {dim: (units, long_name)}: the initial state, the gains (from their law records),
        the rig values (kernels.RIG_ATTRS).
    """
    out = {k: v[:2] for k, v in _INITIAL_DIMS.items()}
    out.update({n: (g.units, g.long_name) for n, g in K.gain_specs().items()})
    out.update(K.RIG_ATTRS)
    return out


def is_range_table(value: Any) -> bool:
    """is_range_table(value) -> True for a range table.

    The {start, stop, num} rule: a table (dict) with these keys is a range (RangeSpec),
    written inline and never flattened into keys; any other table is a section.
    """
    return isinstance(value, dict) and {"start", "stop", "num"} <= set(value)


class ConfigError(ValueError):
    """A bad config or argument; its message is one line for the user."""


Positive = Annotated[float, Field(gt=0)]


class _Strict(BaseModel):
    # no inf or NaN anywhere: every number of a config is finite (gains are checked by their
    # records, grid values by Config._grid_values, each with the value in the message)
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


#: rig values that must be strictly positive, in [model.params] and as grid values
POSITIVE_RIG = ("a", "b", "J", "mgs")


class RigOverrides(_Strict):
    """[model.params]: Table 2/Table 1 values replacing the preset's (``kernels.RigParams``
    fields and units); unset ones keep the preset's."""

    a: Positive | None = None
    b: Positive | None = None
    c1: Annotated[float, Field(ge=0)] | None = None
    c2: Annotated[float, Field(ge=0)] | None = None
    ce: Annotated[float, Field(ge=0)] | None = None
    ke: Annotated[float, Field(ge=0)] | None = None
    J: Positive | None = None
    mgs: Positive | None = None
    R: Annotated[float, Field(ge=0)] | None = None
    L: Annotated[float, Field(ge=0)] | None = None


class ModelSection(_Strict):
    """[model]: ``kind`` ("full" (6)-(7), "averaged", or "multifidelity": the averaged model
    everywhere and the full model where its verdict is not trusted, see [multifidelity]),
    ``averaged_form`` ("envelope", regular at P = +-1, or "epd", (17)), ``magnets`` (Table 2
    preset), ``friction_eps`` (rad/s), ``friction_smoothing`` (the full model's smooth sign:
    "tanh" or "algebraic"), ``phi_max`` (rad), ``p_singular`` (status 3 of the epd form),
    ``params``."""

    kind: Literal["full", "averaged", "multifidelity"] = "full"
    #: averaged sweeps use the regular envelope form; "epd" is the (E, P, Delta) form (17)
    averaged_form: Literal["envelope", "epd"] = "envelope"
    magnets: Literal["large", "small"] = "small"
    friction_eps: Positive = 1e-3
    #: the smooth sign of width friction_eps replacing sgn in (7) (kernels.smooth_sgn):
    #: tanh(v/eps), or the cheaper v/sqrt(v^2 + eps^2); the averaged forms have their own
    #: averaged friction direction and take only the default
    friction_smoothing: Literal[K.FRICTION_SMOOTHINGS] = K.FRICTION_SMOOTHINGS[0]
    phi_max: Annotated[float, Field(gt=0, le=math.pi)] = 1.2
    p_singular: Annotated[float, Field(gt=0, lt=1)] = 0.999
    params: RigOverrides = RigOverrides()

    @model_validator(mode="after")
    def _smoothing_of_the_full_model(self):
        full = ("full", "multifidelity")  # the full pass of "multifidelity" takes it too
        if self.kind not in full and self.friction_smoothing != K.FRICTION_SMOOTHINGS[0]:
            raise ValueError(
                f"model.friction_smoothing = {self.friction_smoothing!r} applies to the full "
                f"model only (model.kind = 'full' or 'multifidelity'); the averaged forms take "
                f"{K.FRICTION_SMOOTHINGS[0]!r}"
            )
        return self

    @property
    def form(self) -> str:
        """The kernels model form (kernels.MODELS) this section selects: "full", or the
        averaged model's ``averaged_form`` (also the first pass of "multifidelity")."""
        return "full" if self.kind == "full" else self.averaged_form


class ControlSection(BaseModel):
    """[control]: ``law`` (a name of kernels.LAWS), ``target``, and gains and options.

    The keys besides law and target are the gains and options of the registered laws, each
    validated by its record (type, range, choices). After validation the section holds the
    chosen law's gains and options (given, else the record's default) followed by any other
    law's key given explicitly (ignored by this law); ``gains_for``/``options_for`` read them.
    """

    model_config = ConfigDict(extra="allow", frozen=True)

    law: str = DEFAULT_LAW
    target: Literal[1, 2] = 2

    @model_validator(mode="before")
    @classmethod
    def _from_records(cls, data: Any):
        if not isinstance(data, dict):
            return data
        name = data.get("law", DEFAULT_LAW)
        if not isinstance(name, str) or name not in K.LAWS:
            raise ValueError(
                f"control.law = {name!r}: unknown control law; allowed: {', '.join(K.LAWS)}"
            )
        law = K.LAWS[name]
        gains, options = K.gain_specs(), K.option_specs()
        given: dict[str, Any] = {}
        for key, value in data.items():
            if key in K.CONTROL_KEYS:
                continue
            if key in gains:
                given[key] = _gain_value(f"control.{key}", gains[key], value)
            elif key in options:
                given[key] = _option_value(f"control.{key}", options[key], value)
            else:
                allowed = ", ".join([*K.CONTROL_KEYS, *gains, *options])
                raise ValueError(f"unknown key control.{key} (value {value!r}); allowed: {allowed}")
        out = {k: data[k] for k in K.CONTROL_KEYS if k in data}
        for g in law.gains:
            out[g.name] = given.pop(g.name, g.default)
        for o in law.options:
            out[o.name] = given.pop(o.name, o.default)
        return {**out, **given}

    def value(self, name: str) -> float | str:
        """value(name) -> a gain or option: as the section holds it, else its registered
        default; KeyError for a name no registered law has."""
        extra = self.model_extra or {}
        if name in extra:
            return extra[name]
        spec = K.gain_specs().get(name) or K.option_specs().get(name)
        if spec is None:
            raise KeyError(f"{name!r} is no gain or option of a registered control law")
        return spec.default

    def gains_for(self, law: K.ControlLaw) -> dict[str, float]:
        """gains_for(law) -> {gain: value} of ``law`` (the record of ``self.law``, e.g. as a
        task carries it: no registry lookup)."""
        return {g.name: float(self.value(g.name)) for g in law.gains}

    def options_for(self, law: K.ControlLaw) -> dict[str, str]:
        """options_for(law) -> {option: value} of ``law``."""
        return {o.name: str(self.value(o.name)) for o in law.options}


_FLOAT = TypeAdapter(float)


def _gain_value(key: str, gain: K.Gain, value: Any) -> float:
    """A [control] or [grid] value of a gain, checked against its record."""
    try:
        v = _FLOAT.validate_python(value)
    except ValidationError as err:
        raise ValueError(f"{key} = {value!r}: {err.errors()[0]['msg']}") from None
    if gain.violation(v):
        raise ValueError(f"{key} = {value!r} is out of range; allowed: {gain.rule}")
    return v


def _option_value(key: str, option: K.Option, value: Any) -> str:
    if value not in option.choices:
        raise ValueError(f"{key} = {value!r}: allowed: {', '.join(option.choices)}")
    return value


class IntegratorSection(_Strict):
    """[integrator]: ``dt`` (s, full model), ``averaged_dt`` (s, averaged model), ``t_end``
    (s, a whole number of steps), ``precision`` ("float64" or "float32"), ``early_exit``."""

    dt: Annotated[float, Field(gt=0, le=0.1)] = 1e-3
    #: step of the averaged model (s): it resolves only the slow envelope (beating) time scale
    averaged_dt: Annotated[float, Field(gt=0, le=0.5)] = 0.1
    t_end: Positive = 20.0
    precision: Literal["float64", "float32"] = "float64"
    early_exit: bool = True

    @model_validator(mode="after")
    def _whole_steps(self):
        # averaged_dt is checked by Config, and only for the averaged model that uses it
        return self.check_step("dt")

    def check_step(self, name: str):
        """check_step(name) -> self; ValueError naming both keys unless t_end is a whole
        number of the step ``name`` ("dt" or "averaged_dt")."""
        step = getattr(self, name)
        ratio = self.t_end / step
        if not ratio <= MAX_STEPS_CEILING:  # also inf: round() would overflow
            raise ValueError(
                f"integrator.t_end = {self.t_end} with integrator.{name} = {step}: {ratio:.3g} "
                f"steps per trajectory, more than any run can take ({MAX_STEPS_CEILING:.0e}, "
                "see limits.max_steps)"
            )
        n = round(ratio)
        if n < 1 or abs(n * step - self.t_end) > 1e-9 * max(1.0, self.t_end):
            raise ValueError(
                f"integrator.t_end = {self.t_end} must be a whole multiple of "
                f"integrator.{name} = {step}"
            )
        return self


class SuccessSection(_Strict):
    """[success]: ``s_reach``, ``s_hold`` (<= s_reach) and ``e_floor`` (SPEC section 3)."""

    s_reach: Annotated[float, Field(gt=0, le=1)] = 0.9
    s_hold: Annotated[float, Field(ge=-1, le=1)] = 0.5
    e_floor: Annotated[float, Field(ge=0, lt=1)] = 0.01

    @model_validator(mode="after")
    def _order(self):
        if self.s_hold > self.s_reach:
            raise ValueError(
                f"success.s_hold = {self.s_hold} must not exceed success.s_reach = {self.s_reach}"
            )
        return self


class RangeSpec(_Strict):
    """A grid range {start, stop, num[, spacing = "linear"|"log"][, endpoint = true]}."""

    start: float
    stop: float
    num: Annotated[int, Field(ge=1, le=10_000_000)]
    spacing: Literal["linear", "log"] = "linear"
    endpoint: bool = True

    @model_validator(mode="after")
    def _log_positive(self):
        if self.spacing == "log" and (self.start <= 0 or self.stop <= 0):
            raise ValueError(
                f"log spacing needs start > 0 and stop > 0, got start = {self.start}, "
                f"stop = {self.stop}"
            )
        return self

    def values(self) -> np.ndarray:
        """values() -> float64 array of ``num`` values (numpy linspace or logspace)."""
        if self.spacing == "log":
            return np.logspace(
                np.log10(self.start), np.log10(self.stop), self.num, endpoint=self.endpoint
            )
        return np.linspace(self.start, self.stop, self.num, endpoint=self.endpoint)


GridValue = float | list[float] | RangeSpec


def grid_values(name: str, spec: GridValue) -> np.ndarray:
    """grid_values(name, spec) -> the float64 coordinate values of one grid entry.

    Parameters
    ----------
    name : str
        The dimension (for messages).
    spec : float, list of float or RangeSpec

    Returns
    -------
    numpy.ndarray of float64, shape (n,)
    """
    if isinstance(spec, RangeSpec):
        vals = spec.values()
    else:
        vals = np.atleast_1d(np.asarray(spec, dtype=np.float64))
    return vals.astype(np.float64)


class GridSection(BaseModel):
    """[grid]: E0, P0, Delta0, i0, eta, and the extra dimensions of ``extra_dims()``."""

    model_config = ConfigDict(extra="allow", frozen=True)

    E0: GridValue | None = None
    P0: GridValue | None = None
    Delta0: GridValue | None = None
    i0: GridValue | None = None
    eta: GridValue | None = None

    @model_validator(mode="before")
    @classmethod
    def _known_extras(cls, data: Any):
        if isinstance(data, dict):
            extra = extra_dims()
            for key in data:
                if key in CORE_DIMS or key in extra:
                    continue
                gain = K.gain_specs().get(key)
                if gain is not None:
                    raise ValueError(
                        f"grid.{key}: the gain {key} is not sweepable; give it in [control]"
                    )
                raise ValueError(
                    f"unknown grid dimension grid.{key}; allowed: {', '.join(CORE_DIMS + extra)}"
                )
        return data

    @field_validator("*", mode="before")
    @classmethod
    def _list_or_range(cls, v):
        if isinstance(v, list) and len(v) == 0:
            raise ValueError("an empty list has no values")
        return v

    def entries(self) -> dict[str, GridValue]:
        """entries() -> {dim: spec} in store order: the core dimensions, then the extras as
        written (range tables as RangeSpec)."""
        out = {k: getattr(self, k) for k in CORE_DIMS if getattr(self, k) is not None}
        for k, v in (self.model_extra or {}).items():
            out[k] = RangeSpec(**v) if isinstance(v, dict) else v
        return out


class SimulateSection(_Strict):
    """[simulate]: the one trajectory of `sweep simulate`: E0 (rad^2/s^2), P0, Delta0 (rad),
    or phi1, v1, phi2, v2 (rad, rad/s; not both forms), and ``save_dt`` (s)."""

    E0: Positive | None = 30.0
    P0: Annotated[float, Field(ge=-1, le=1)] | None = 0.02
    Delta0: float | None = math.pi - 0.001
    phi1: float | None = None
    v1: float | None = None
    phi2: float | None = None
    v2: float | None = None
    save_dt: Positive = 0.01

    @model_validator(mode="before")
    @classmethod
    def _one_form(cls, data: Any):
        if isinstance(data, dict):
            angles = [k for k in ("phi1", "v1", "phi2", "v2") if k in data]
            if angles:
                epd = [k for k in ("E0", "P0", "Delta0") if k in data]
                if epd:
                    raise ValueError(
                        f"simulate gives both {epd} and {angles}: give either E0, P0, Delta0 "
                        "or phi1, v1, phi2, v2"
                    )
                data = {**data, "E0": None, "P0": None, "Delta0": None}
                for k in ("phi1", "v1", "phi2", "v2"):
                    data.setdefault(k, 0.0)
        return data

    @property
    def uses_angles(self) -> bool:
        """True when the state is given as phi1, v1, phi2, v2."""
        return self.phi1 is not None


#: most worker processes a config or --workers may ask for
MAX_WORKERS = 512


class RunSection(_Strict):
    """[run]: ``chunk_points`` (points per task and zarr chunk), ``workers`` (local Dask
    worker processes), ``retries`` and ``retry_backoff`` (s) for a failing chunk."""

    chunk_points: Annotated[int, Field(ge=1, le=1_000_000)] = 4096
    workers: Annotated[int, Field(ge=1, le=MAX_WORKERS)] = 2
    #: attempts of a failing chunk after its first (a worker killed by it, an OSError)
    retries: Annotated[int, Field(ge=0, le=10)] = 2
    #: seconds before a chunk's first retry, doubled for each further one
    retry_backoff: Annotated[float, Field(ge=0, le=600)] = 2.0


# -- limits (a validator block: what no config may ask for, and what needs --yes) ------------

#: hard ceiling of steps per trajectory whatever limits.max_steps says (int64 step counters)
MAX_STEPS_CEILING = 1e12


class LimitsSection(_Strict):
    """[limits]: bounds a run must stay within (hard) and sizes that need `--yes` (soft)."""

    #: steps per trajectory, t_end / dt (hard)
    max_steps: Annotated[int, Field(ge=1, le=int(MAX_STEPS_CEILING))] = 10_000_000
    #: grid points (hard)
    max_points: Annotated[int, Field(ge=1, le=10**10)] = 100_000_000
    #: estimated store size, GB of uncompressed variables (hard)
    max_store_gb: Annotated[float, Field(gt=0, le=1e6)] = 100.0
    #: grid points above which `sweep run` asks for --yes
    confirm_points: Annotated[int, Field(ge=1)] = 10_000_000
    #: estimated core-hours (every step of every point, no early exit) above which --yes
    confirm_core_hours: Annotated[float, Field(gt=0)] = 24.0


def _grid_length(spec) -> int:
    """Number of values of a grid entry without building them."""
    if isinstance(spec, RangeSpec):
        return spec.num
    if isinstance(spec, list | tuple):
        return len(spec)
    return 1


# -- [cluster]: where the workers come from ---------------------------------------------------

#: least memory a worker process may get (a JAX worker with a compiled chunk takes ~0.3-0.5 GB)
MIN_WORKER_MEMORY = 512 * 2**20
_UNITS = {"B": 1, "kB": 10**3, "KB": 10**3, "MB": 10**6, "GB": 10**9, "TB": 10**12,
          "KiB": 2**10, "MiB": 2**20, "GiB": 2**30, "TiB": 2**40}  # fmt: skip


def _bytes(size: str) -> float:
    m = re.match(r"^(\d+(?:\.\d+)?)\s*([A-Za-z]+)$", size.strip())
    return float(m[1]) * _UNITS[m[2]] if m and m[2] in _UNITS else math.nan


_MEMORY = re.compile(r"^\d+(\.\d+)?\s*(B|kB|KB|MB|GB|TB|KiB|MiB|GiB|TiB)$")
_WALLTIME = re.compile(r"^(\d+-)?\d{1,3}:[0-5]\d:[0-5]\d$")
_ENV_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


class ClusterSection(_Strict):
    """[cluster]: local processes (default), a running scheduler, or batch jobs through
    dask-jobqueue (SLURM, PBS) with one single-threaded worker process per core."""

    kind: Literal["local", "scheduler", "slurm", "pbs"] = "local"
    #: kind = "scheduler": the scheduler's address (--scheduler wins)
    address: str | None = None
    #: batch kinds: queue (partition), account, resources of ONE job
    queue: str | None = None
    account: str | None = None
    cores: Annotated[int, Field(ge=1, le=1024)] = 8
    #: memory of one job (default: 2 GB per core); each worker process gets memory / cores
    memory: str | None = None
    walltime: str = "01:00:00"
    jobs: Annotated[int, Field(ge=1, le=10_000)] = 1
    #: the worker environment: its python, shell lines run before it, environment variables
    python: str | None = None
    prologue: list[str] = []
    env: dict[str, str] = {}
    #: network interface of the workers (e.g. "ib0"), extra scheduler directives, log folder
    interface: str | None = None
    directives: list[str] = []
    log_directory: str | None = None

    @field_validator("memory")
    @classmethod
    def _memory(cls, v: str | None) -> str | None:
        if v is not None and not _MEMORY.match(v.strip()):
            raise ValueError(f'cluster.memory = {v!r}: expected a size such as "8GB" or "512MiB"')
        return None if v is None else v.strip()

    @property
    def job_memory(self) -> str:
        """The memory of one job: ``memory``, or 2 GB per core."""
        return self.memory or f"{2 * self.cores}GB"

    @field_validator("walltime")
    @classmethod
    def _walltime(cls, v: str) -> str:
        if not _WALLTIME.match(v.strip()):
            raise ValueError(
                f'cluster.walltime = {v!r}: expected HH:MM:SS or D-HH:MM:SS, e.g. "01:00:00"'
            )
        return v.strip()

    @field_validator("env")
    @classmethod
    def _env(cls, v: dict[str, str]) -> dict[str, str]:
        for key in v:
            if not _ENV_NAME.match(key):
                raise ValueError(f"cluster.env key {key!r} is not an environment variable name")
        return v

    @model_validator(mode="after")
    def _per_worker_memory(self):
        per_worker = _bytes(self.job_memory) / self.cores
        if per_worker < MIN_WORKER_MEMORY:
            raise ValueError(
                f"cluster.memory = {self.job_memory!r} for cluster.cores = {self.cores}: "
                f"{per_worker / 2**20:.0f} MiB per worker process, below the "
                f"{MIN_WORKER_MEMORY / 2**20:.0f} MiB a JAX worker needs; give more memory"
            )
        return self

    @model_validator(mode="after")
    def _address(self):
        if self.kind == "scheduler" and not self.address:
            raise ValueError(
                "cluster.address is missing: cluster.kind = 'scheduler' needs the address of a "
                'running scheduler, e.g. "tcp://10.0.0.1:8786" (or give --scheduler)'
            )
        return self


#: settings that cannot change a result, left out of the fingerprint (section -> keys; None:
#: the whole section): where and how fast a sweep runs, and how big it may be
NON_RESULT_KEYS: dict[str, tuple[str, ...] | None] = {
    "run": ("workers", "retries", "retry_backoff"),
    "limits": None,
    "cluster": None,
    "multifidelity": ("checkpoint_s",),
}


def result_settings(data: dict) -> dict:
    """A config's model_dump without the NON_RESULT_KEYS (a new dict)."""
    out = {k: dict(v) if isinstance(v, dict) else v for k, v in data.items()}
    for section, keys in NON_RESULT_KEYS.items():
        if keys is None:
            out.pop(section, None)
        elif isinstance(out.get(section), dict):
            for key in keys:
                out[section].pop(key, None)
    return out


class MultifidelitySection(_Strict):
    """[multifidelity] (model.kind = "multifidelity" only): which averaged verdicts are not
    trusted and go to the full model (docs/ARCHITECTURE.md, "Multi-fidelity sweeps").

    ``seed_dims``: grid dimensions along which a grid neighbour with the other averaged
    ``success`` label makes a point untrusted (default: every initial-state dimension the
    grid sweeps, E0, P0, Delta0). ``flood_dims``: dimensions along which a point where the
    full model disagrees with the averaged one makes its grid neighbours untrusted too,
    repeated until no new disagreement turns up (default: ``seed_dims``; [] turns the flood
    off). ``batch_points``: points per full-model task (default: run.chunk_points).
    ``checkpoint_s``: seconds between two commits of the full pass's results (what a kill may
    cost of that pass; not part of the fingerprint).
    """

    seed_dims: list[str] | None = None
    flood_dims: list[str] | None = None
    batch_points: Annotated[int, Field(ge=1, le=1_000_000)] | None = None
    checkpoint_s: Annotated[float, Field(ge=0, le=86_400)] = 60.0


class Config(_Strict):
    """The whole validated config (SPEC section 4); frozen. Build it with ``load_config`` or
    ``config_from_dict``, which raise ConfigError with a one-line message."""

    model: ModelSection = ModelSection()
    control: ControlSection = ControlSection()
    integrator: IntegratorSection = IntegratorSection()
    success: SuccessSection = SuccessSection()
    grid: GridSection = GridSection()
    simulate: SimulateSection = SimulateSection()
    run: RunSection = RunSection()
    limits: LimitsSection = LimitsSection()
    cluster: ClusterSection = ClusterSection()
    #: [multifidelity]: defaults filled when model.kind = "multifidelity"; ignored otherwise
    multifidelity: MultifidelitySection | None = None

    @model_validator(mode="before")
    @classmethod
    def _multifidelity_section(cls, data: Any):
        if isinstance(data, dict):
            model = data.get("model")
            kind = model.get("kind") if isinstance(model, dict) else None
            if kind == "multifidelity" and data.get("multifidelity") is None:
                data = {**data, "multifidelity": {}}
        return data

    @model_validator(mode="after")
    def _limits(self):
        # before the grid values are built: a 1e21-point grid must not allocate anything;
        # the steps of the finest model the run integrates (multifidelity: the full model's)
        key = self.finest_dt_key
        dt = getattr(self.integrator, key)
        steps = self.integrator.t_end / dt
        if steps > self.limits.max_steps:
            raise ValueError(
                f"integrator.t_end = {self.integrator.t_end} with integrator.{key}"
                f" = {dt}: {steps:.3g} steps per trajectory, more than "
                f"limits.max_steps = {self.limits.max_steps}; shorten t_end, take a longer step "
                "or raise the limit"
            )
        lengths = {k: _grid_length(v) for k, v in self.grid.entries().items()}
        points = math.prod(lengths.values())
        if points > self.limits.max_points:
            shape = " x ".join(f"{k} {n}" for k, n in lengths.items())
            raise ValueError(
                f"grid = {shape}: {points:.3g} points, more than limits.max_points = "
                f"{self.limits.max_points}; make the grid coarser or raise the limit"
            )
        return self

    @model_validator(mode="after")
    def _averaged_step(self):
        if self.model.kind in ("averaged", "multifidelity"):
            self.integrator.check_step("averaged_dt")
        return self

    @model_validator(mode="after")
    def _multifidelity_dims(self):
        mf = self.multifidelity
        if mf is None:
            return self
        dims = [*CORE_DIMS, *(k for k in self.grid.entries() if k not in CORE_DIMS)]
        for key in ("seed_dims", "flood_dims"):
            for name in getattr(mf, key) or []:
                if name not in dims:
                    raise ValueError(
                        f"multifidelity.{key} = {getattr(mf, key)!r}: {name!r} is no grid "
                        f"dimension; allowed: {', '.join(dims)}"
                    )
        return self

    @model_validator(mode="after")
    def _grid_values(self):
        law = K.LAWS[self.control.law]
        gains = K.gain_specs()
        for name, spec in self.grid.entries().items():
            vals = grid_values(name, spec)
            if not np.all(np.isfinite(vals)):
                bad = vals[~np.isfinite(vals)][0]
                raise ValueError(f"grid.{name} = {bad}: every grid value must be finite")
            if name in _INITIAL_DIMS:
                _, _, lo, hi, rule = _INITIAL_DIMS[name]
                bad = vals[(vals < lo) | (vals > hi) | ((name == "E0") & (vals == 0))]
                if bad.size:
                    raise ValueError(f"grid.{name} = {bad[0]:g} is out of range; allowed: {rule}")
            elif name in gains:
                for v in vals:
                    if gains[name].violation(v):
                        raise ValueError(
                            f"grid.{name} = {v:g} is out of range; allowed: {gains[name].rule}"
                        )
            elif name in POSITIVE_RIG and np.any(vals <= 0):
                raise ValueError(
                    f"grid.{name} = {vals.min():g}: must be > 0 (a rig with {name} = 0 has no "
                    "finite dynamics)"
                )
            elif name in K.RIG_FIELDS and np.any(vals < 0):
                raise ValueError(f"grid.{name} = {vals.min():g} must be >= 0")
            if len(np.unique(vals)) != len(vals):
                raise ValueError(f"grid.{name} has repeated values; each value must be unique")
            if name in gains and name not in law.gain_names and len(vals) > 1:
                raise ValueError(
                    f"grid.{name} sweeps {len(vals)} values but control.law = {law.name!r} "
                    f"ignores {name}; give one value or change the law"
                )
        return self

    # -- derived views ---------------------------------------------------------------------
    @property
    def model_dt(self) -> float:
        """The step the chosen model takes (s): integrator.dt for the full model,
        integrator.averaged_dt for the averaged one."""
        return getattr(self.integrator, self.model_dt_key)

    @property
    def model_dt_key(self) -> str:
        """The [integrator] key of that step: "dt" or "averaged_dt" (the averaged model and
        the first pass of "multifidelity")."""
        return "dt" if self.model.kind == "full" else "averaged_dt"

    @property
    def finest_dt_key(self) -> str:
        """The [integrator] key of the smallest step a run of this config takes: "dt" where
        the full model runs (full, and the full pass of multifidelity), else "averaged_dt"."""
        return "averaged_dt" if self.model.kind == "averaged" else "dt"

    def with_model(self, kind: str, **changes: Any) -> Config:
        """with_model(kind, **changes) -> this config with ``model.kind = kind`` and other
        values replaced by dotted keys (``with_model("full", **{"integrator.dt": 5e-4})``),
        validated (ConfigError); [multifidelity] is kept (it only acts for that kind); the
        averaged model takes the default friction_smoothing (it has no smooth sign)."""
        data = self.model_dump(mode="json", exclude_none=True)
        data["model"]["kind"] = kind
        if kind == "averaged":
            data["model"].pop("friction_smoothing", None)
        for key, value in changes.items():
            node = data
            *path, last = key.split(".")
            for part in path:
                node = node.setdefault(part, {})
            node[last] = value
        return config_from_dict(data)

    def grid_coords(self) -> dict[str, np.ndarray]:
        """grid_coords() -> every sweep dimension with its values, in store order.

        Returns
        -------
        dict of str to numpy.ndarray of float64
            The core dimensions (always present: one the grid omits takes the [control] gain
            or the [simulate] value), then the extras as written.

        Raises
        ------
        ConfigError
            A core dimension is neither in [grid] nor has a fallback (E0, P0 or Delta0 with
            [simulate] in the angle form).
        """
        entries = self.grid.entries()
        fallback = {
            "E0": self.simulate.E0,
            "P0": self.simulate.P0,
            "Delta0": self.simulate.Delta0,
            "i0": self.control.value("i0"),
            "eta": self.control.value("eta"),
        }
        coords: dict[str, np.ndarray] = {}
        for name in CORE_DIMS:
            if name in entries:
                coords[name] = grid_values(name, entries[name])
            elif fallback[name] is not None:
                coords[name] = np.array([float(fallback[name])])
            else:
                raise ConfigError(f"grid.{name} is missing; give a number, a list or a range")
        for name, spec in entries.items():
            if name not in CORE_DIMS:
                coords[name] = grid_values(name, spec)
        return coords

    def fingerprint(self) -> str:
        """fingerprint() -> hex sha256 of the canonical config minus settings that cannot
        change results (NON_RESULT_KEYS: workers, retries, limits, cluster, the multi-fidelity
        checkpoint interval; [multifidelity] unless model.kind is "multifidelity"): two configs
        with equal fingerprints give the same store."""
        data = result_settings(self.model_dump(mode="json"))
        if self.model.kind != "multifidelity":  # [multifidelity] changes nothing then
            data.pop("multifidelity", None)
        blob = json.dumps(data, sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(blob.encode()).hexdigest()

    def to_toml(self) -> str:
        """to_toml() -> the effective config (after --set overrides, defaults filled) as TOML
        text; ``load_config`` of it gives this config back (tested)."""
        return dump_toml(self.model_dump(mode="json", exclude_none=True))


# -- loading ---------------------------------------------------------------------------------


def parse_override(item: str) -> tuple[list[str], Any]:
    """parse_override("a.b.c=value") -> (["a", "b", "c"], value).

    The value is read as TOML (numbers, booleans, strings in quotes, lists), else kept as the
    raw string.

    Raises
    ------
    ConfigError
        No "=" or an empty key.
    """
    if "=" not in item:
        raise ConfigError(f"--set {item!r}: expected KEY.PATH=VALUE (e.g. control.i0=0.5)")
    key, raw = item.split("=", 1)
    path = [p for p in key.strip().split(".") if p]
    if not path:
        raise ConfigError(f"--set {item!r}: the key is empty; expected KEY.PATH=VALUE")
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    return path, value


def apply_overrides(data: dict, overrides: list[str]) -> dict:
    """apply_overrides(data, overrides) -> a copy of the TOML data with each --set applied.

    Raises
    ------
    ConfigError
        A bad --set item, or a path through a value that is not a table.
    """
    data = json.loads(json.dumps(data))  # deep copy of plain TOML data
    for item in overrides:
        path, value = parse_override(item)
        node = data
        for part in path[:-1]:
            nxt = node.setdefault(part, {})
            if not isinstance(nxt, dict):
                raise ConfigError(f"--set {item!r}: {part} is a value, not a table")
            node = nxt
        node[path[-1]] = value
    return data


def _format_error(err: ValidationError) -> str:
    errors = err.errors()
    e = errors[0]
    if isinstance(e.get("input"), dict):  # a range table: report the RangeSpec member's error
        e = next((x for x in errors if any("RangeSpec" in str(p) for p in x["loc"])), e)
    tags = ("float", "int", "bool", "str", "list[float]")
    loc = ".".join(str(p) for p in e["loc"] if str(p) not in tags and "RangeSpec" not in str(p))
    msg = e["msg"].removeprefix("Value error, ")
    if e["type"] == "extra_forbidden":
        return f"unknown key {loc} (value {e.get('input')!r}); check the spelling in SPEC section 4"
    if e["type"] == "missing":
        return f"{loc} is missing; it is required here"
    if e["type"] == "value_error":
        return msg if (not loc or loc.split(".")[0] in msg) else f"{loc}: {msg}"
    value = e.get("input")
    return f"{loc} = {value!r}: {msg}" if loc else f"value {value!r}: {msg}"


def config_from_dict(data: dict) -> Config:
    """config_from_dict(data) -> Config, validated; ConfigError (one line: key, value, what
    is allowed) for any problem."""
    try:
        return Config.model_validate(data)
    except ValidationError as err:
        raise ConfigError(_format_error(err)) from None


def load_config(path: str | Path, overrides: list[str] | None = None) -> Config:
    """load_config(path, overrides=None) -> Config: read, override (--set), validate.

    Parameters
    ----------
    path : str or Path
        A TOML file.
    overrides : list of str, optional
        "KEY.PATH=VALUE" items, applied in order.

    Returns
    -------
    Config

    Raises
    ------
    ConfigError
        An unreadable file, invalid TOML, a bad override or an invalid config.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as err:
        raise ConfigError(f"config {str(path)!r}: cannot read ({err.strerror})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"config {str(path)!r}: not valid TOML ({err})") from None
    data = apply_overrides(data, overrides or [])
    return config_from_dict(data)


# -- a minimal TOML writer for the config's own shapes ---------------------------------------


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ("inf" if v > 0 else "-inf") if v == v else "nan"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def dump_toml(data: dict, prefix: str = "") -> str:
    """dump_toml(data, prefix="") -> TOML text of nested tables (dicts of dicts) with scalar,
    list or inline-table (range) values; the config's own shapes only.

    Raises
    ------
    TypeError
        A value TOML cannot hold here.
    """
    lines: list[str] = []
    scalars = {k: v for k, v in data.items() if not (isinstance(v, dict) and _is_table(k, v))}
    tables = {k: v for k, v in data.items() if k not in scalars}
    if prefix and (scalars or not tables):
        lines.append(f"[{prefix}]")
    for k, v in scalars.items():
        lines.append(f"{k} = {_toml_value(v)}")
    if lines:
        lines.append("")
    for k, v in tables.items():
        lines.append(dump_toml(v, f"{prefix}.{k}" if prefix else k))
    return "\n".join(lines)


def _is_table(key: str, value: dict) -> bool:
    return not is_range_table(value)
