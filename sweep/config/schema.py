"""The whole validated config (SPEC section 4): ``Config``."""

from __future__ import annotations

import hashlib
import json
import math
from typing import Any, get_args

import numpy as np
from pydantic import BaseModel, ValidationError, model_validator

import kernels as K

from .cluster import ClusterSection
from .dims import INITIAL_DIMS, core_dims, law_dims
from .errors import (
    ConfigError,
    closest,
    number_error,
    toml_text,
    type_name,
    unknown_key_message,
    with_reference,
)
from .fields import StrictSection, field_rule, field_violation, key
from .grid import EXPECTED_TYPES, RANGE_ERRORS, GridSection, grid_length, grid_values
from .plausible import check_meaningful
from .sampling import SamplingSection, check_sampling
from .sections import (
    MULTIFIDELITY,
    SCREEN_KINDS,
    ControlSection,
    IntegratorSection,
    LimitsSection,
    ModelSection,
    MultifidelitySection,
    RigOverrides,
    RunSection,
    SimulateSection,
    SuccessSection,
)
from .shock import ShockSection
from .studies import RealismSection, UncertaintySection, check_studies
from .text import dump_toml
from .validity import check_initial_amplitude

NON_RESULT_KEYS: dict[str, tuple[str, ...] | None] = {
    "run": ("workers", "retries", "retry_backoff"),
    "limits": None,
    "cluster": None,
    "multifidelity": ("checkpoint_s",),
}


#: keys added after stores were made, whose unset value computes what those stores hold: left
#: out of the fingerprint while unset, so every earlier store keeps its config_sha256
LATER_KEYS = {"realism": ("daq_period",)}
#: sections added after stores were made, left out of the fingerprint while absent (the same
#: rule for whole sections)
LATER_SECTIONS = ("sampling", "shock")
#: [multifidelity] keys added with the coarse screen: left out of the fingerprint when the
#: screen is the averaged model (every earlier multi-fidelity store's), on which they act not
COARSE_SCREEN_KEYS = ("screen", "screen_dt", "step_check", "pilot_fraction", "margin_quantile")


def result_settings(data: dict) -> dict:
    """A config's model_dump without the NON_RESULT_KEYS, the unset LATER_KEYS and the absent
    LATER_SECTIONS (a new dict)."""
    out = {k: dict(v) if isinstance(v, dict) else v for k, v in data.items()}
    for section in LATER_SECTIONS:
        if out.get(section, 0) is None:
            out.pop(section)
    for section, keys in LATER_KEYS.items():
        if isinstance(out.get(section), dict):
            for k in keys:
                if out[section].get(k, 0) is None:
                    out[section].pop(k)
    for section, keys in NON_RESULT_KEYS.items():
        if keys is None:
            out.pop(section, None)
        elif isinstance(out.get(section), dict):
            for k in keys:
                out[section].pop(k, None)
    return out


class Config(StrictSection):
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
    #: parameter uncertainty (sweep.config.studies, sweep.engine.lanes): None, a nominal sweep
    uncertainty: UncertaintySection | None = key(
        None,
        doc="parameter uncertainty: every grid point is integrated for `samples` rigs drawn "
        "around the nominal one, and the store holds success_prob with its 95 % Wilson "
        "interval, t_reach_mean, t_reach_std and coil_energy_mean (docs/ROBUSTNESS.md); "
        "without it, a nominal sweep",
    )
    #: basin stability by sampling initial states (sweep.config.sampling, sweep.studies.sampling)
    sampling: SamplingSection | None = key(
        None,
        doc="basin stability by sampling: n initial states drawn in a region of E0, P0, Delta0 "
        "at every grid point (the gains stay axes); the store holds them on a `sample` "
        "dimension and success_prob with its 95 % Wilson interval and standard error",
    )
    #: sensor and actuator realism (sweep.config.studies, sweep.engine.lanes): None, the ideal loop
    realism: RealismSection | None = key(
        None,
        doc="sensor and actuator realism, each stage off unless given (docs/ROBUSTNESS.md); "
        "without it (and without a realism grid dimension), the ideal loop, computed exactly "
        "as the model alone",
    )
    #: [shock]: the minimal fatal shock search of `sweep shock` (sweep.studies.shock); None:
    #: its defaults there, and no effect on any other command
    shock: ShockSection | None = key(
        None,
        doc="the minimal fatal shock search of `sweep shock` (docs/ROBUSTNESS.md): when the "
        "kick comes, its norm, the magnitudes and directions tried; other commands ignore it",
    )
    #: [multifidelity]: acts (and enters the fingerprint) only for model.kind =
    #: "multifidelity"
    multifidelity: MultifidelitySection = MultifidelitySection()

    @model_validator(mode="after")
    def _screen(self):
        # first: a multi-fidelity run's kinds, and so its steps, depend on its screen
        self.model._screen_kind = SCREEN_KINDS[self.multifidelity.screen]
        if self.model.kind != MULTIFIDELITY or self.multifidelity.screen != "coarse":
            return self
        dt, screen = self.integrator.dt, self.screen_dt
        k = screen / dt
        if round(k) < 2 or abs(round(k) * dt - screen) > 1e-9 * screen:
            near = ", ".join(f"{n * dt:g}" for n in (2, 4, 8) if n * dt != screen)
            raise ValueError(
                f"multifidelity.screen_dt = {screen:g} s: must be a whole multiple (at least 2) "
                f"of integrator.dt = {dt:g} s, e.g. {near}"
            )
        coarsest = 2 * screen if self.multifidelity.step_check else screen
        n = round(self.integrator.t_end / coarsest)
        if n < 1 or abs(n * coarsest - self.integrator.t_end) > 1e-9 * max(1.0, coarsest):
            what = "2 x multifidelity.screen_dt" if self.multifidelity.step_check else (
                "multifidelity.screen_dt")  # fmt: skip
            raise ValueError(
                f"integrator.t_end = {self.integrator.t_end:g} s must be a whole multiple of "
                f"{what} = {coarsest:g} s (multifidelity.screen_dt = {screen:g} s)"
            )
        return self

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
        lengths = {k: grid_length(v) for k, v in self.grid.entries().items()}
        points = math.prod(lengths.values())
        if points > self.limits.max_points:
            shape = " x ".join(f"{k} {n}" for k, n in lengths.items())
            raise ValueError(
                f"grid = {shape}: {points:.3g} points, more than limits.max_points = "
                f"{self.limits.max_points}; make the grid coarser or raise the limit"
            )
        return self

    @model_validator(mode="after")
    def _steps_of_the_forms(self):
        for step in self.step_keys:  # "dt" is checked by [integrator] itself
            if step != "dt":
                self.integrator.check_step(step)
        return self

    @model_validator(mode="after")
    def _multifidelity_dims(self):
        mf = self.multifidelity
        dims = list(self.dims)
        for section_key in ("seed_dims", "flood_dims"):
            for name in getattr(mf, section_key) or []:
                if name not in dims:
                    raise ValueError(
                        f"multifidelity.{section_key} = {getattr(mf, section_key)!r}: {name!r} "
                        f"is no grid dimension; allowed: {', '.join(dims)}"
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
            if name in INITIAL_DIMS:
                _, _, lo, hi, rule = INITIAL_DIMS[name]
                bad = vals[(vals < lo) | (vals > hi) | ((name == "E0") & (vals == 0))]
                if bad.size:
                    raise ValueError(f"grid.{name} = {bad[0]:g} is out of range; allowed: {rule}")
            elif name in gains:
                for v in vals:
                    if gains[name].violation(v):
                        raise ValueError(
                            f"grid.{name} = {v:g} is out of range; allowed: {gains[name].rule}"
                        )
            elif name in K.RIG_FIELDS:  # the [model.params] field's range
                field = RigOverrides.model_fields[name]
                bad = [v for v in vals if field_violation(field, v)]
                if bad:
                    raise ValueError(
                        f"grid.{name} = {bad[0]:g} is out of range; allowed: "
                        f"{field_rule(field, name)}"
                    )
            uniq, counts = np.unique(vals, return_counts=True)
            if uniq.size != vals.size:
                twice = ", ".join(f"{v:g}" for v in uniq[counts > 1])
                raise ValueError(
                    f"grid.{name} has repeated values ({twice}); each value must be unique"
                )
            if name in gains and name not in law.gain_names and len(vals) > 1:
                raise ValueError(
                    f"grid.{name} sweeps {len(vals)} values but control.law = {law.name!r} "
                    f"ignores {name}; give one value or change the law"
                )
        return self

    @model_validator(mode="after")
    def _initial_amplitude(self):
        # after the grid's own checks: its values are finite and in range here
        check_initial_amplitude(self)
        return self

    @model_validator(mode="after")
    def _robustness(self):
        check_studies(self)
        check_sampling(self)
        check_meaningful(self)  # after the studies' own checks: their values are in range
        return self

    # -- derived views ---------------------------------------------------------------------
    @property
    def step_keys(self) -> tuple[str, ...]:
        """The [integrator] keys of the steps of the forms a run integrates (its kinds'
        records' ``step``), in the order it runs them."""
        return tuple(K.MODELS[f].step for f in self.model.forms)

    @property
    def screen_dt(self) -> float:
        """The coarse screen's step (s): multifidelity.screen_dt, by default 4 x integrator.dt."""
        given = self.multifidelity.screen_dt
        return 4 * self.integrator.dt if given is None else given

    @property
    def coarse_screen(self) -> bool:
        """A multi-fidelity run whose screen is the full model at a coarse step."""
        return self.model.kind == MULTIFIDELITY and self.multifidelity.screen == "coarse"

    @property
    def model_dt(self) -> float:
        """The step the chosen model takes (s): integrator.dt for the full model,
        integrator.averaged_dt for the averaged one (its record's ``step``)."""
        return getattr(self.integrator, self.model_dt_key)

    @property
    def model_dt_key(self) -> str:
        """The [integrator] key of that step, of the first form the run integrates ("dt", or
        "averaged_dt" for the averaged model and the first pass of "multifidelity")."""
        return self.step_keys[0]

    @property
    def finest_dt_key(self) -> str:
        """The [integrator] key of the smallest step a run of this config takes (the full
        model's "dt" where it runs, as in a multi-fidelity sweep's full pass)."""
        return min(self.step_keys, key=lambda k: getattr(self.integrator, k))

    @property
    def law_dims(self) -> tuple[str, ...]:
        """The dimensions of the chosen law's gains (``sweep.config.dims.law_dims``)."""
        return law_dims(self.control.law)

    @property
    def dims(self) -> tuple[str, ...]:
        """The sweep's dimensions in store order: E0, P0, Delta0, the law's gains, then the
        other grid entries as written."""
        core = core_dims(self.control.law)
        return (*core, *(k for k in self.grid.entries() if k not in core))

    def with_model(self, kind: str, **changes: Any) -> Config:
        """with_model(kind, **changes) -> this config with ``model.kind = kind`` and other
        values replaced by dotted keys (``with_model("full", **{"integrator.dt": 5e-4})``),
        validated (ConfigError); [multifidelity] is kept (it only acts for that kind); a
        [model] option the new kind's forms lack goes back to its default."""
        data = self.model_dump(mode="json", exclude_none=True)
        data["model"]["kind"] = kind
        forms = [K.MODELS[f] for f in K.forms_of(kind)] if kind in K.model_kinds() else []
        own = {n for m in forms for n in m.option_names}
        for m in K.MODELS.values():
            for name in m.option_names:
                if forms and name not in own:
                    data["model"].pop(name, None)
        for dotted, value in changes.items():
            node = data
            *path, last = dotted.split(".")
            for part in path:
                node = node.setdefault(part, {})
            node[last] = value
        return config_from_dict(data)

    def grid_coords(self, core: tuple[str, ...] | None = None) -> dict[str, np.ndarray]:
        """grid_coords(core=None) -> every sweep dimension with its values, in store order.

        Parameters
        ----------
        core : tuple of str, optional
            The dimensions every store has, before the other grid entries (default
            ``core_dims`` of the law: E0, P0, Delta0 and the law's gains; a store of an
            earlier version has ``LEGACY_CORE_DIMS``).

        Returns
        -------
        dict of str to numpy.ndarray of float64
            The core dimensions (always present: one the grid omits takes the [simulate]
            value or the [control] gain), then the other entries as written.

        Raises
        ------
        ConfigError
            An initial-state dimension is neither in [grid] nor has a fallback (E0, P0 or
            Delta0 with [simulate] in the angle form).
        """
        entries = self.grid.entries()
        core = core_dims(self.control.law) if core is None else core
        coords: dict[str, np.ndarray] = {}
        for name in core:
            if name in entries:
                coords[name] = grid_values(name, entries[name])
                continue
            fallback = getattr(self.simulate, name, None) if name in INITIAL_DIMS else None
            if name not in INITIAL_DIMS:
                fallback = self.control.value(name)
            if fallback is None:
                raise ConfigError(f"grid.{name} is missing; give a number, a list or a range")
            coords[name] = np.array([float(fallback)])
        for name, spec in entries.items():
            if name not in coords:
                coords[name] = grid_values(name, spec)
        return coords

    def fingerprint(self) -> str:
        """fingerprint() -> hex sha256 of the canonical config minus settings that cannot
        change results (NON_RESULT_KEYS: workers, retries, limits, cluster, the multi-fidelity
        checkpoint interval; [multifidelity] unless model.kind is "multifidelity"): two configs
        with equal fingerprints give the same store."""
        data = result_settings(self.model_dump(mode="json"))
        if self.model.kind != MULTIFIDELITY:  # [multifidelity] changes nothing then
            data.pop("multifidelity", None)
        elif self.multifidelity.screen == "averaged":
            for k in COARSE_SCREEN_KEYS:
                data["multifidelity"].pop(k, None)
        blob = json.dumps(data, sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(blob.encode()).hexdigest()

    def to_toml(self) -> str:
        """to_toml() -> the effective config (after --set overrides, defaults filled) as TOML
        text; ``load_config`` of it gives this config back (tested)."""
        return dump_toml(self.model_dump(mode="json", exclude_none=True))


# -- validation of a whole config -------------------------------------------------------


def _section(path: list[str]) -> type[BaseModel] | None:
    """The schema model of the table at ``path`` (e.g. ["model", "params"]), or None."""
    model: Any = Config
    for part in path:
        field = model.model_fields.get(part)
        ann = getattr(field, "annotation", None)
        # an optional section ([uncertainty], [shock]: `Section | None`) is its section
        kinds = [
            a for a in (ann, *get_args(ann)) if isinstance(a, type) and issubclass(a, BaseModel)
        ]
        if len(kinds) != 1:
            return None
        model = kinds[0]
    return model


def _section_keys(path: list[str]) -> list[str]:
    """The keys allowed in the table at ``path`` of the schema."""
    model = _section(path)
    return list(model.model_fields) if model is not None else []


def format_error(err: ValidationError) -> str:
    errors = err.errors()
    e = errors[0]
    if isinstance(e.get("input"), dict):  # a range table: report the RangeSpec member's error
        e = next((x for x in errors if any("RangeSpec" in str(p) for p in x["loc"])), e)
    tags = ("float", "int", "bool", "str", "list[float]")
    parts = [str(p) for p in e["loc"] if str(p) not in tags and "RangeSpec" not in str(p)]
    loc = ".".join(parts)
    msg = e["msg"].removeprefix("Value error, ")
    if e["type"] == "extra_forbidden":
        return unknown_key_message(loc, e.get("input"), _section_keys(parts[:-1]))
    if e["type"] == "missing":
        return f"{loc} is missing; it is required here"
    if e["type"] == "value_error":
        return msg if (not loc or loc.split(".")[0] in msg) else f"{loc}: {msg}"
    value = e.get("input")
    if e["type"] in EXPECTED_TYPES and loc:
        return number_error(loc, value, EXPECTED_TYPES[e["type"]])
    if e["type"] in RANGE_ERRORS and parts:
        model = _section(parts[:-1])
        field = model.model_fields.get(parts[-1]) if model is not None else None
        rule = field_rule(field, parts[-1]) if field is not None else ""
        if rule:
            return f"{loc} = {toml_text(value)} is out of range; allowed: {rule}"
    if e["type"] == "literal_error" and loc:
        # pydantic's "'a', 'b' or 'c'": split on " or " and ", " first, then unquote
        listed = str(e.get("ctx", {}).get("expected", "")).split(" or ")
        choices = [c.strip(" '") for part in listed for c in part.split(", ")]
        choices = [c for c in choices if c]
        guess = closest(value, choices) if isinstance(value, str) else None
        hint = f"; did you mean {guess!r}?" if guess else ""
        allowed = ", ".join(repr(c) for c in choices)
        return f"{loc} = {toml_text(value)}: allowed: {allowed}{hint}"
    if e["type"] == "model_type" and loc:
        return f"{loc} = {toml_text(value)}: expected a table [{loc}], got {type_name(value)}"
    return f"{loc} = {toml_text(value)}: {msg}" if loc else f"value {toml_text(value)}: {msg}"


def config_from_dict(data: dict) -> Config:
    """config_from_dict(data) -> Config, validated; ConfigError (one line: key, value, what
    is allowed) for any problem."""
    try:
        return Config.model_validate(data)
    except ValidationError as err:
        raise ConfigError(with_reference(format_error(err))) from None
