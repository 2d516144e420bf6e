"""The config reference (docs/CONFIG.md) and the effective config, both generated.

``reference_markdown()`` writes every key of the TOML config from the pydantic schema of
``sweep.config.schema`` (type, default, valid range, units and description of each field, given
with ``sweep.config.schema.key``) and from the registries (``kernels.LAWS``: the laws with their
formulas, gains and options; ``sweep.config.schema.dim_attrs()``: the grid dimensions), so a new
law, gain or key appears in the reference without editing it. `sweep config --reference`
prints it; ``tests/config/test_reference.py`` checks that the committed docs/CONFIG.md is current.

``effective_toml(cfg, given)`` is what `sweep config CONFIG` prints: the validated config
with every default filled in, units and "default" marks as TOML comments (it loads back as
the same config).
"""

from __future__ import annotations

import json
import types
import typing
from statistics import NormalDist
from typing import Any

from pydantic import BaseModel
from pydantic_core import PydanticUndefined

import kernels as K

from .dims import INITIAL_DIMS, dim_attrs, extra_dims
from .fields import field_choices, field_rule, is_range_table
from .grid import RangeSpec
from .plausible import NEGATIVE_SHARE, RADIAN_DEGREES, typical_keys
from .schema import Config
from .studies import RealismSection, Spread
from .units import units_text

# -- the schema, read -------------------------------------------------------------------------


def section_model(ann: Any) -> type[BaseModel] | None:
    """The section (a pydantic model) a field's annotation holds, also when it is optional
    (``UncertaintySection | None``); None for a key."""
    if isinstance(ann, type) and issubclass(ann, BaseModel):
        return ann
    if typing.get_origin(ann) in (typing.Union, types.UnionType):
        inner = [a for a in typing.get_args(ann) if a is not type(None)]
        if len(inner) == 1 and isinstance(inner[0], type) and issubclass(inner[0], BaseModel):
            if inner[0] is not Spread:  # a spread is a value (an inline table), not a section
                return inner[0]
    return None


def _type_text(ann: Any) -> str:
    origin, args = typing.get_origin(ann), typing.get_args(ann)
    if origin is typing.Literal:
        return "string" if all(isinstance(a, str) for a in args) else "integer"
    if origin in (typing.Union, types.UnionType):
        inner = [a for a in args if a is not type(None)]
        text = " or ".join(_type_text(a) for a in inner)
        return f"{text} (optional)" if len(inner) < len(args) else text
    if origin is list:
        return f"list of {_type_text(args[0])}s" if args else "list"
    if origin is dict:
        return f"table of {_type_text(args[1])}s" if len(args) == 2 else "table"
    if isinstance(ann, type) and issubclass(ann, BaseModel):
        return "table"
    names = {float: "float", int: "integer", bool: "boolean", str: "string"}
    return names.get(ann, getattr(ann, "__name__", str(ann)))


def _default_text(value: Any) -> str:
    if value is PydanticUndefined:
        return "required"
    if value is None:
        return "unset"
    if isinstance(value, BaseModel):
        return "(table)"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, float):
        return repr(value)
    return str(value)


def _units(field: Any) -> str:
    extra = field.json_schema_extra if isinstance(field.json_schema_extra, dict) else {}
    return str(extra.get("units", ""))


def _code(text: str) -> str:
    return f"`{text}`" if text else ""


def _row(*cells: str) -> str:
    """A Markdown table row; a "|" inside a cell is escaped."""
    return "| " + " | ".join(c.replace("\n", " ").replace("|", "\\|") for c in cells) + " |"


def _choices(values: Any) -> str:
    return ", ".join(f"`{json.dumps(v)}`" for v in values)


def _section_table(model: type[BaseModel], unset: str = "unset") -> list[str]:
    out = [
        _row("key", "type", "default", "units", "allowed", "description"),
        _row(*["---"] * 6),
    ]
    for name, field in model.model_fields.items():
        ann = field.annotation
        if section_model(ann) is not None:
            continue  # a sub-table: its own section
        allowed = field_rule(field, name)
        choices = field_choices(field)
        if choices is not None:
            allowed = _choices(choices)
        elif typing.get_origin(ann) is typing.Literal:
            allowed = _choices(typing.get_args(ann))
        elif ann is bool:
            allowed = "`true`, `false`"
        default = _default_text(field.default)
        out.append(
            _row(
                _code(name),
                _type_text(ann),
                _code(default) if default != "unset" else unset,
                units_text(_units(field)),
                allowed,
                field.description or "",
            )
        )
    return out


def _used_by(name: str) -> str:
    laws = [law.name for law in K.LAWS.values() if name in (*law.gain_names, *law.option_names)]
    return ", ".join(f"`{n}`" for n in laws)


# -- the reference ----------------------------------------------------------------------------

_HEADER = """\
# Config reference

<!-- Generated by `sweep config --reference` from the schema (sweep/config/) and the
registries (kernels.LAWS, kernels.RIG_ATTRS); do not edit by hand: change the schema or a
record and run `make docs`. tests/config/test_reference.py fails when this file is out of date. -->

A config is a TOML file. Unknown keys are errors (the message suggests the closest key);
numbers are typed strictly: a float key takes a TOML float or integer, never `true` or a
string such as `"0.2"`; an integer key takes only an integer. Every key can be overridden on
the command line with `--set section.key=value` (the value is read as TOML). `sweep config
CONFIG` prints the effective config of a file, with every default filled in.

Units are UDUNITS strings in the stores (`rad2 s-2`) and written rad² s⁻² here. E is the
trace of the energy matrix (9) in rad² s⁻² (the paper's "J").
"""

_LAWS_INTRO = """\
## Control laws

The currents i1, i2 (A, positive repels) of each `control.law`, as functions of the observed
state: E (rad² s⁻², (9)), P (13) and the coherency Q = cos Delta (23). Each formula is
written for `target = 2` (the energy should move to pendulum 2, P -> -1); `target = 1`
mirrors the law (the coils swap: i1 <-> i2) and the success test (P -> +1).
"""

_GRID_INTRO = """\
## [grid]

Each entry is a sweep dimension, given as

- a number: one value;
- a list of numbers in increasing (or decreasing) order, each value once. The list's order is
  the store's axis order, so an unordered list is refused with the sorted list to copy. A
  list that looks like a range written as a list (`E0 = [5.0, 40.0, 36]`) is refused with
  the range spelled out;
- a range table `{start, stop, num[, spacing][, endpoint]}` (keys below), e.g.
  `E0 = {start = 5.0, stop = 40.0, num = 8}`; there is no `step`: give `num`.

The store's dimensions are E0, P0, Delta0, then the gains of the chosen law in its record's
order (`i0`, `eta` for `feedback_decay`; `i0` for `feedback`; `A`, `B`, `tk` for `open_loop`;
one the grid omits takes the value in the last column), then the other entries in the order
written. Stores written by earlier versions, whose dimensions were always E0, P0, Delta0, i0,
eta, keep opening and resuming.
"""


def reference_markdown() -> str:
    """reference_markdown() -> the text of docs/CONFIG.md (Markdown, ends with a newline)."""
    lines = [_HEADER]
    lines += [_LAWS_INTRO]
    for law in K.LAWS.values():
        lines.append(f"### `{law.name}`\n")
        lines.append(f"{law.description}\n")
        if law.formula:
            lines.append(f"$$\n{law.formula}\n$$\n")
        keys = [*law.gain_names, *law.option_names]
        lines.append(
            f"Keys: {', '.join(f'`control.{k}`' for k in keys)}.\n" if keys else "No keys.\n"
        )
    for name, field in Config.model_fields.items():
        model = section_model(field.annotation)
        if name == "control":
            lines += _control_section(model)
            continue
        if name == "grid":
            lines += _grid_section()
            continue
        lines.append(f"## [{name}]\n")
        if model is not field.annotation and field.description:  # an optional section
            lines.append(f"Optional: {field.description}.\n")
        lines += [*_section_table(model), ""]
        for sub, sub_field in model.model_fields.items():
            ann = section_model(sub_field.annotation)
            if ann is None:
                continue
            lines.append(f"### [{name}.{sub}]\n")
            left_out, unset = _SUBSECTION_RULES.get(f"{name}.{sub}", _SUBSECTION_RULES[""])
            if sub_field.description:
                lines.append(f"{sub_field.description}; {left_out}.\n")
            lines += [*_section_table(ann, unset=unset), ""]
            if any(_holds_spread(f.annotation) for f in ann.model_fields.values()):
                lines += [_SPREAD_INTRO, *_section_table(Spread), ""]
    lines += _typical_section()
    return "\n".join(lines).rstrip() + "\n"


def _typical_section() -> list[str]:
    """The typical range of every key that has one (``sweep.config.plausible``)."""
    out = [
        "## Typical ranges\n",
        "A value inside the allowed range but outside the typical one runs, with one warning "
        "line on stderr naming the key, the value and the likely unit mistake; the store "
        "records the warning in its `history`. Refused (exit 2) as meaningless: an update "
        "period at or above `integrator.t_end`, an encoder step above one radian "
        f"({RADIAN_DEGREES:.4g} degree), a normal spread under which the parameter is at or "
        f"below zero with a probability above {100 * NEGATIVE_SHARE:g} % (rel above "
        f"{1 / -NormalDist().inv_cdf(NEGATIVE_SHARE):.3g}).\n",
        _row("key", "units", "typical", "outside it, likely"),
        _row(*["---"] * 4),
    ]
    for dotted, t in typical_keys():
        hint = t.above if t.above == t.below or not t.below else f"{t.below} / {t.above}"
        out.append(_row(_code(dotted), units_text(t.units), t.rule, hint))
    return [*out, ""]


#: what a key left out of a sub-table means, and the "default" cell of such a key
_SUBSECTION_RULES = {
    "": ("a key left out keeps the preset's value", "the preset's"),
    "uncertainty.params": ("a parameter left out is not sampled (its value is exact)", "unsampled"),
}

_SPREAD_INTRO = """\
#### Spread table

Each uncertain parameter is an inline table, e.g. `J = {dist = "uniform", rel = 0.1}` (J times
1 + 0.1 U(-1, 1)), `ke = {dist = "normal", rel = 0.2}` (ke times 1 + 0.2 N(0, 1), redrawn until
positive) or `a = {dist = "normal", abs = 1e-4}` (a + 1e-4 N(0, 1)). The draws are keyed by
(uncertainty.seed, the point's grid index, the sample index, the parameter): they do not
depend on chunking, workers or resumption, and every spread or realism value of a grid sees
the same rigs' standard draws.
"""


def _holds_spread(ann: Any) -> bool:
    return Spread in typing.get_args(ann)


def _control_section(model: type[BaseModel]) -> list[str]:
    out = ["## [control]\n"]
    out.append(
        "`law` and `target`, then the gains and options of the registered laws. The section "
        "keeps the chosen law's keys (a key left out takes its default); a key of another law "
        "may be given and is ignored by this one.\n"
    )
    out += [_row("key", "type", "default", "units", "allowed", "used by", "description")]
    out += [_row(*["---"] * 7)]
    law_f, target_f = model.model_fields["law"], model.model_fields["target"]
    out.append(
        _row(
            "`law`",
            "string",
            _code(_default_text(law_f.default)),
            "",
            _choices(K.LAWS),
            "",
            law_f.description or "",
        )
    )
    out.append(
        _row(
            "`target`",
            _type_text(target_f.annotation),
            _code(_default_text(target_f.default)),
            "",
            "`1`, `2`",
            "all",
            target_f.description or "",
        )
    )
    for name, g in K.gain_specs().items():
        what = g.long_name + ("; also a [grid] dimension" if g.sweepable else "")
        out.append(
            _row(
                _code(name),
                "float",
                _code(repr(float(g.default))),
                units_text(g.units),
                g.rule,
                _used_by(name),
                what,
            )
        )
    for name, o in K.option_specs().items():
        out.append(
            _row(
                _code(name),
                "string",
                _code(json.dumps(o.default)),
                "",
                _choices(o.choices),
                _used_by(name),
                o.long_name,
            )
        )
    return [*out, ""]


def _grid_section() -> list[str]:
    out = [_GRID_INTRO, "### Range table\n", *_section_table(RangeSpec), ""]
    out.append("### Dimensions\n")
    out += [_row("dimension", "units", "allowed", "used by", "when omitted", "description")]
    out += [_row(*["---"] * 6)]
    attrs = dim_attrs()
    gains = K.gain_specs()
    rig = Config.model_fields["model"].annotation.model_fields["params"].annotation
    omitted = {d: f"`simulate.{d}`" for d in INITIAL_DIMS}
    # a law's gains are dimensions of its sweeps: one the grid omits takes [control]'s value
    omitted.update({g: f"`control.{g}` (a dimension of its laws' sweeps)" for g in gains})
    realism = RealismSection.model_fields
    for dim in (*INITIAL_DIMS, *extra_dims()):
        units, long_name = attrs[dim]
        when = omitted.get(dim, "not swept")
        if dim in INITIAL_DIMS:
            allowed, used = INITIAL_DIMS[dim][4] or "any real number", "all"
        elif dim in gains:
            allowed, used = gains[dim].rule, _used_by(dim)
        elif dim in rig.model_fields:
            allowed = field_rule(rig.model_fields[dim], dim)
            used = "all (replaces the rig value)"
        elif dim in realism:
            allowed = field_rule(realism[dim], dim)
            used = f"all (turns the stage on; replaces `realism.{dim}`)"
            when = f"`realism.{dim}`"
        else:  # the spread of an uncertain parameter: <param>_rel or <param>_abs
            param, kind = dim.rsplit("_", 1)
            allowed = f"{dim} >= 0" + (" (uniform: < 1; normal: <= 1)" if kind == "rel" else "")
            article = "an" if kind == "abs" else "a"
            used = f"`uncertainty.params.{param}` with {article} {kind} spread (replaces its width)"
            when = f"`uncertainty.params.{param}.{kind}`"
        out.append(_row(_code(dim), units_text(units), allowed, used, when, long_name))
    return [*out, ""]


# -- the effective config ---------------------------------------------------------------------


def _flat(data: dict, prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in data.items():
        if isinstance(v, dict) and not is_range_table(v):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def _was_given(full: str, flat_given: dict[str, Any]) -> bool:
    """A key of the effective config was given: itself, or a key inside it (an inline table
    such as a spread, ``ke = {dist = "normal", rel = 0.15}``, is given by its members)."""
    return full in flat_given or any(k.startswith(f"{full}.") for k in flat_given)


def key_units() -> dict[str, str]:
    """key_units() -> {"section.key": units} of every key that has units (schema fields,
    [control] gains, [grid] dimensions)."""
    out: dict[str, str] = {}

    def walk(model: type[BaseModel], prefix: str) -> None:
        for name, field in model.model_fields.items():
            ann = section_model(field.annotation)
            if ann is not None:
                walk(ann, f"{prefix}{name}.")
            elif _units(field):
                out[f"{prefix}{name}"] = _units(field)

    walk(Config, "")
    for name, g in K.gain_specs().items():
        out[f"control.{name}"] = g.units
    for dim, (units, _) in dim_attrs().items():
        out[f"grid.{dim}"] = units
    return {k: v for k, v in out.items() if v and v != "1"}


def effective_toml(cfg: Config, given: dict | None = None, source: str = "") -> str:
    """effective_toml(cfg, given=None, source="") -> the effective config as TOML text.

    Every key with its value after validation (defaults filled in, --set applied), units as
    a trailing comment and ``default`` where the key is not in ``given`` (the TOML data as
    read, after --set); ``load_config`` of the text gives ``cfg`` back.
    """
    text = cfg.to_toml()
    units = key_units()
    flat_given = _flat(given) if given is not None else None
    out = []
    if source:
        out.append(f"# effective config of {source}: defaults filled in, --set applied")
    out.append(f"# config_sha256 = {cfg.fingerprint()}")
    table = ""
    for line in text.splitlines():
        if line.startswith("[") and line.endswith("]"):
            table = line[1:-1]
            out.append(line)
            continue
        if " = " not in line:
            out.append(line)
            continue
        name = line.split(" = ", 1)[0]
        full = f"{table}.{name}" if table else name
        notes = []
        if full in units:
            notes.append(units_text(units[full]))
        if flat_given is not None and not _was_given(full, flat_given):
            notes.append("default")
        out.append(f"{line:<32}  # {', '.join(notes)}" if notes else line)
    return "\n".join(out).rstrip() + "\n"
