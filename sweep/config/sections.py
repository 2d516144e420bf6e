"""The sections of the config that describe one run: [model], [control], [integrator],
[success], [simulate], [run], [limits], [multifidelity]."""

from __future__ import annotations

import math
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, PrivateAttr, field_validator, model_validator

import kernels as K

from .dims import DEFAULT_LAW
from .errors import closest, is_number, number_error, toml_text, unknown_key_message
from .fields import StrictSection, key

POSITIVE_RIG = ("a", "b", "J", "mgs")


class RigOverrides(StrictSection):
    """[model.params]: Table 2/Table 1 values replacing the preset's (``kernels.RigParams``
    fields and units); unset ones keep the preset's."""

    a: float | None = key(None, gt=0, units=K.RIG_ATTRS["a"][0], doc=K.RIG_ATTRS["a"][1])
    b: float | None = key(None, gt=0, units=K.RIG_ATTRS["b"][0], doc=K.RIG_ATTRS["b"][1])
    c1: float | None = key(None, ge=0, units=K.RIG_ATTRS["c1"][0], doc=K.RIG_ATTRS["c1"][1])
    c2: float | None = key(None, ge=0, units=K.RIG_ATTRS["c2"][0], doc=K.RIG_ATTRS["c2"][1])
    ce: float | None = key(None, ge=0, units=K.RIG_ATTRS["ce"][0], doc=K.RIG_ATTRS["ce"][1])
    ke: float | None = key(None, ge=0, units=K.RIG_ATTRS["ke"][0], doc=K.RIG_ATTRS["ke"][1])
    J: float | None = key(None, gt=0, units=K.RIG_ATTRS["J"][0], doc=K.RIG_ATTRS["J"][1])
    mgs: float | None = key(None, gt=0, units=K.RIG_ATTRS["mgs"][0], doc=K.RIG_ATTRS["mgs"][1])
    R: float | None = key(None, ge=0, units=K.RIG_ATTRS["R"][0], doc=K.RIG_ATTRS["R"][1])
    L: float | None = key(None, ge=0, units=K.RIG_ATTRS["L"][0], doc=K.RIG_ATTRS["L"][1])


#: the sweep of two fidelities (sweep.trust.multifidelity): a model.kind that is no model
MULTIFIDELITY = "multifidelity"
#: the kinds a multi-fidelity sweep integrates: the screen first, then the one that decides
MULTIFIDELITY_KINDS = ("averaged", "full")
#: [multifidelity] screen -> the model kind that screens (the full model at a coarse step, or
#: the averaged model); the full model at integrator.dt decides
SCREEN_KINDS = {"coarse": "full", "averaged": "averaged"}
#: the kinds `sweep compare` and `simulate --compare` put side by side, the reference first
COMPARED_KINDS = ("full", "averaged")


def model_kinds() -> tuple[str, ...]:
    """The choices of model.kind: every registered model's kind (kernels.MODELS), then
    "multifidelity"."""
    return (*K.model_kinds(), MULTIFIDELITY)


def _choice(key: str, value: Any, choices: tuple[str, ...]) -> str:
    if isinstance(value, str) and value in choices:
        return value
    guess = closest(value, choices) if isinstance(value, str) else None
    hint = f"; did you mean {guess!r}?" if guess else ""
    allowed = ", ".join(repr(c) for c in choices)
    raise ValueError(f"{key} = {toml_text(value)}: allowed: {allowed}{hint}")


class ModelSection(StrictSection):
    """[model]: ``kind`` (a registered model's kind: "full" (6)-(7), "averaged"; or
    "multifidelity": a screen everywhere (the full model at a coarse step, or the averaged
    model) and the full model at integrator.dt where its verdict is not trusted, see
    [multifidelity]), ``averaged_form`` (the averaged kind's form: "envelope",
    regular at P = +-1, or "epd", (17)), ``magnets`` (Table 2 preset), ``friction_eps``
    (rad/s), ``friction_smoothing`` (the full model's option), ``phi_max`` (rad),
    ``p_singular`` (status 3 of the epd form), ``params``."""

    kind: str = key(
        "full",
        doc="full model (6)-(7), the averaged model (17) (leading-order averaging), or "
        "multifidelity: a screen everywhere (the full model at a coarse step, or the averaged "
        "model) and the full model where its verdict is not trusted ([multifidelity])",
        choices=model_kinds,
    )
    #: averaged sweeps use the regular envelope form; "epd" is the (E, P, Delta) form (17)
    averaged_form: str = key(
        "envelope",
        doc="form of the averaged model: complex envelopes (regular at P = +-1) or the "
        "(E, P, Delta) form (17), singular there",
        choices=lambda: K.forms_of("averaged"),
    )
    magnets: Literal["large", "small"] = key("small", doc="Table 2 preset of the rig")
    friction_eps: float = key(
        1e-3, gt=0, units="rad s-1",
        doc="width of the smooth sgn (tanh(v / eps) or v / sqrt(v^2 + eps^2))",
    )  # fmt: skip
    #: the smooth sign of width friction_eps replacing sgn in (7) (kernels.smooth_sgn):
    #: tanh(v/eps), or the cheaper v/sqrt(v^2 + eps^2); the averaged forms have their own
    #: averaged friction direction and take only the default
    friction_smoothing: Literal[K.FRICTION_SMOOTHINGS] = key(
        K.FRICTION_SMOOTHINGS[0],
        doc="smooth sign of the full model's friction: tanh(v / eps) or the algebraic "
        "v / sqrt(v^2 + eps^2) (a sqrt and divide); full model only",
    )
    phi_max: float = key(
        1.2, gt=0, le=math.pi, units="rad",
        doc="validity bound of the cubic gravity approximation (status 2 beyond it)",
    )  # fmt: skip
    p_singular: float = key(
        0.999, gt=0, lt=1, doc="|P| where the (E, P, Delta) form stops (status 3)"
    )
    params: RigOverrides = key(RigOverrides(), doc="Table 2/Table 1 values replacing the preset's")
    #: the kind that screens a multi-fidelity sweep (SCREEN_KINDS of [multifidelity] screen;
    #: set by Config, which sees that section)
    _screen_kind: str = PrivateAttr("averaged")

    @field_validator("kind", mode="before")
    @classmethod
    def _registered_kind(cls, value: Any) -> str:
        return _choice("model.kind", value, model_kinds())

    @field_validator("averaged_form", mode="before")
    @classmethod
    def _registered_form(cls, value: Any) -> str:
        return _choice("model.averaged_form", value, K.forms_of("averaged"))

    @model_validator(mode="after")
    def _options_of_the_forms(self):
        # a [model] option that no form of this run has must keep its default
        forms = [K.MODELS[f] for f in self.forms]
        for option in {o.name: o for m in K.MODELS.values() for o in m.options}.values():
            value = getattr(self, option.name, option.default)
            if value != option.default and not any(option.name in m.option_names for m in forms):
                owners = sorted(
                    {m.kind for m in K.MODELS.values() if option.name in m.option_names}
                )
                raise ValueError(
                    f"model.{option.name} = {value!r} applies to the {' and '.join(owners)} "
                    f"model only (model.kind = {self.kind!r} has no such option); its other "
                    f"forms take {option.default!r}"
                )
        return self

    @property
    def kinds(self) -> tuple[str, ...]:
        """The model kinds a run of this section integrates, in the order it runs them."""
        if self.kind == MULTIFIDELITY:
            return (self._screen_kind, MULTIFIDELITY_KINDS[-1])
        return (self.kind,)

    def form_of(self, kind: str) -> str:
        """The registered form (kernels.MODELS name) of ``kind`` this section selects: the
        kind's ``<kind>_form`` key where it has several, else its only form."""
        forms = K.forms_of(kind)
        chosen = getattr(self, f"{kind}_form", None)
        return chosen if chosen in forms else forms[0]

    @property
    def forms(self) -> tuple[str, ...]:
        """The forms of ``kinds``, in the same order."""
        return tuple(self.form_of(k) for k in self.kinds)

    @property
    def form(self) -> str:
        """The form of the first kind the run integrates (the only one, or the screen of a
        multi-fidelity sweep)."""
        return self.forms[0]

    def model_record(self, kind: str | None = None) -> K.Model:
        """The kernels.Model record of ``kind`` (default the first kind the run integrates),
        bound to this section's options of it."""
        record = K.MODELS[self.form_of(kind or self.kinds[0])]
        return record.bind(**{n: getattr(self, n) for n in record.option_names})


class ControlSection(BaseModel):
    """[control]: ``law`` (a name of kernels.LAWS), ``target``, and gains and options.

    The keys besides law and target are the gains and options of the registered laws, each
    validated by its record (type, range, choices). After validation the section holds the
    chosen law's gains and options (given, else the record's default) followed by any other
    law's key given explicitly (ignored by this law); ``gains_for``/``options_for`` read them.
    """

    model_config = ConfigDict(extra="allow", frozen=True)

    law: str = key(DEFAULT_LAW, doc="the control law (see Control laws)")
    target: Literal[1, 2] = key(
        2, doc="pendulum that should hold the energy (1 mirrors the law and the test)"
    )

    @model_validator(mode="before")
    @classmethod
    def _from_records(cls, data: Any):
        if not isinstance(data, dict):
            return data
        name = data.get("law", DEFAULT_LAW)
        if not isinstance(name, str) or name not in K.LAWS:
            guess = closest(name, K.LAWS) if isinstance(name, str) else None
            hint = f"; did you mean {guess!r}?" if guess else ";"
            raise ValueError(
                f"control.law = {name!r}: unknown control law{hint} allowed: {', '.join(K.LAWS)}"
            )
        target = data.get("target", 2)
        if isinstance(target, bool) or target not in (1, 2) or not isinstance(target, int):
            raise ValueError(
                f"control.target = {toml_text(target)}: allowed: 1 or 2 (an integer, the "
                "pendulum that should hold the energy)"
            )
        law = K.LAWS[name]
        gains, options = K.gain_specs(), K.option_specs()
        given: dict[str, Any] = {}
        for k, value in data.items():
            if k in K.CONTROL_KEYS:
                continue
            if k in gains:
                given[k] = _gain_value(f"control.{k}", gains[k], value)
            elif k in options:
                given[k] = _option_value(f"control.{k}", options[k], value)
            else:
                allowed = [*K.CONTROL_KEYS, *gains, *options]
                raise ValueError(unknown_key_message(f"control.{k}", value, allowed))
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


def _gain_value(key: str, gain: K.Gain, value: Any) -> float:
    """A [control] value of a gain: a number (TOML float or integer, never a boolean or a
    string), checked against its record's range."""
    if not is_number(value):
        raise ValueError(number_error(key, value))
    v = float(value)
    if gain.violation(v):
        raise ValueError(f"{key} = {toml_text(value)} is out of range; allowed: {gain.rule}")
    return v


def _option_value(key: str, option: K.Option, value: Any) -> str:
    if not isinstance(value, str) or value not in option.choices:
        raise ValueError(
            f"{key} = {toml_text(value)}: allowed: {', '.join(map(repr, option.choices))}"
        )
    return value


class IntegratorSection(StrictSection):
    """[integrator]: ``dt`` (s, full model), ``averaged_dt`` (s, averaged model), ``t_end``
    (s, a whole number of steps), ``precision`` ("float64" or "float32"), ``early_exit``."""

    dt: float = key(1e-3, gt=0, le=0.1, units="s", doc="RK4 step of the full model")
    #: step of the averaged model (s): it resolves only the slow envelope (beating) time scale
    averaged_dt: float = key(
        0.1, gt=0, le=0.5, units="s",
        doc="RK4 step of the averaged model (resolves the beating only)",
    )  # fmt: skip
    t_end: float = key(20.0, gt=0, units="s", doc="stop time; a whole number of the model's steps")
    precision: Literal["float64", "float32"] = key("float64", doc="floating-point precision")
    early_exit: bool = key(True, doc="stop integrating a trajectory once its verdict is decided")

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


class SuccessSection(StrictSection):
    """[success]: ``s_reach``, ``s_hold`` (<= s_reach) and ``e_floor`` (SPEC section 3)."""

    s_reach: float = key(
        0.9, gt=0, le=1, doc="share s = -P (target 2) or +P (target 1) that counts as reached"
    )
    s_hold: float = key(0.5, ge=-1, le=1, doc="share s must keep from t_reach on (<= s_reach)")
    e_floor: float = key(0.01, ge=0, lt=1, doc="stop when E < e_floor E(0) (the energy is spent)")

    @model_validator(mode="after")
    def _order(self):
        if self.s_hold > self.s_reach:
            raise ValueError(
                f"success.s_hold = {self.s_hold} must not exceed success.s_reach = {self.s_reach}"
            )
        return self


class SimulateSection(StrictSection):
    """[simulate]: the one trajectory of `sweep simulate`: E0 (rad^2/s^2), P0, Delta0 (rad),
    or phi1, v1, phi2, v2 (rad, rad/s; not both forms), and ``save_dt`` (s)."""

    E0: float | None = key(
        30.0, gt=0, units="rad2 s-2", doc="initial excitation E(0), trace of (9)"
    )
    P0: float | None = key(0.02, ge=-1, le=1, doc="initial energy distribution P(0) (13)")
    Delta0: float | None = key(
        math.pi - 0.001, units="rad", doc="initial phase shift; the state is built by (15)"
    )
    phi1: float | None = key(
        None, units="rad", doc="angle of pendulum 1 (instead of E0, P0, Delta0)"
    )
    v1: float | None = key(None, units="rad s-1", doc="angular velocity of pendulum 1")
    phi2: float | None = key(None, units="rad", doc="angle of pendulum 2")
    v2: float | None = key(None, units="rad s-1", doc="angular velocity of pendulum 2")
    save_dt: float = key(
        0.01, gt=0, units="s", doc="interval of the saved time series (whole model steps)"
    )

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


class RunSection(StrictSection):
    """[run]: ``chunk_points`` (points per task and zarr chunk), ``workers`` (local Dask
    worker processes), ``retries`` and ``retry_backoff`` (s) for a failing chunk."""

    chunk_points: int = key(
        4096, ge=1, le=1_000_000, doc="points per task and per zarr chunk (at most)"
    )
    workers: int = key(2, ge=1, le=MAX_WORKERS, doc="local Dask worker processes (one core each)")
    retries: int = key(
        2, ge=0, le=10,
        doc="attempts of a failing chunk after its first (a worker killed by it, an OSError)",
    )  # fmt: skip
    retry_backoff: float = key(
        2.0, ge=0, le=600, units="s",
        doc="wait before a chunk's first retry, doubled for each further one",
    )  # fmt: skip


# -- limits (a validator block: what no config may ask for, and what needs --yes) ------------

#: hard ceiling of steps per trajectory whatever limits.max_steps says (int64 step counters)
MAX_STEPS_CEILING = 1e12


class LimitsSection(StrictSection):
    """[limits]: bounds a run must stay within (hard) and sizes that need `--yes` (soft)."""

    max_steps: int = key(
        10_000_000, ge=1, le=int(MAX_STEPS_CEILING), doc="steps per trajectory, t_end / dt (hard)"
    )
    max_points: int = key(100_000_000, ge=1, le=10**10, doc="grid points (hard)")
    max_store_gb: float = key(
        100.0, gt=0, le=1e6, units="GB", doc="estimated store size, uncompressed (hard)"
    )
    confirm_points: int = key(
        10_000_000, ge=1, doc="grid points above which `sweep run` asks for --yes"
    )
    confirm_core_hours: float = key(
        24.0, gt=0, units="h",
        doc="estimated core-hours (every step of every point, no early exit) above which "
        "`sweep run` asks for --yes",
    )  # fmt: skip


class MultifidelitySection(StrictSection):
    """[multifidelity] (model.kind = "multifidelity" only): the screen, and which of its
    verdicts are not trusted and go to the full model at integrator.dt (docs/ARCHITECTURE.md,
    "Multi-fidelity sweeps").

    ``screen``: "coarse" (the full model at ``screen_dt``, by default 4 x integrator.dt; its
    trust rule reads each point's margins to the verdict's thresholds against the step error
    a pilot sample measures, and, with ``step_check``, the verdict at 2 x screen_dt) or
    "averaged" (the averaged model; its rule seeds at the averaged map's basin boundaries).
    ``pilot_fraction``: the share of points, drawn by grid index, that the full model
    recomputes first to measure the screen's margin errors; ``margin_quantile``: the quantile
    of those errors a margin must exceed to be trusted.

    ``seed_dims``: grid dimensions along which a grid neighbour with the other averaged
    ``success`` label makes a point untrusted (default: every initial-state dimension the
    grid sweeps, E0, P0, Delta0). ``flood_dims``: dimensions along which a point where the
    full model disagrees with the averaged one makes its grid neighbours untrusted too,
    repeated until no new disagreement turns up (default: ``seed_dims``; [] turns the flood
    off). ``batch_points``: points per full-model task (default: run.chunk_points).
    ``checkpoint_s``: seconds between two commits of the full pass's results (what a kill may
    cost of that pass; not part of the fingerprint).
    """

    screen: Literal["coarse", "averaged"] = key(
        "coarse",
        doc="the screening fidelity: the full model at screen_dt, or the averaged model",
    )
    screen_dt: float | None = key(
        None, gt=0, units="s",
        doc="step of the coarse screen, a whole multiple of integrator.dt (default 4 x "
        "integrator.dt)",
    )  # fmt: skip
    step_check: bool = key(
        True,
        doc="the coarse screen also integrates every point at 2 x screen_dt; where the verdict "
        "differs, the full model decides",
    )
    pilot_fraction: float = key(
        0.02, gt=0, le=1,
        doc="share of the points (drawn by grid index) the full model recomputes first, to "
        "measure the coarse screen's margin errors",
    )  # fmt: skip
    margin_quantile: float = key(
        0.99, gt=0, lt=1,
        doc="quantile of the pilot's margin errors below which a coarse verdict's margin is not "
        "trusted",
    )  # fmt: skip
    seed_dims: list[str] | None = key(
        None,
        doc="averaged screen: dimensions along which a neighbour with the other averaged "
        "success label makes a point untrusted (default: the initial-state dimensions E0, "
        "P0, Delta0 the grid sweeps)",
    )
    flood_dims: list[str] | None = key(
        None,
        doc="dimensions along which a point where the full model overturns the screen's "
        "verdict makes its neighbours untrusted too, until none is overturned (default: "
        "seed_dims, or E0, P0, Delta0; [] for no flood)",
    )
    batch_points: int | None = key(
        None, ge=1, le=1_000_000,
        doc="points per full-model task, padded with dead lanes (default: the chunk's capacity)",
    )  # fmt: skip
    checkpoint_s: float = key(
        60.0, ge=0, le=86_400, units="s",
        doc="time between two commits of the full pass's results (what a kill may cost of it; "
        "not in config_sha256)",
    )  # fmt: skip
