"""Schema fields: a key with its units and one-line doc, its range rule, and the strict base
of every section."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

from pydantic import BaseModel, ConfigDict, Field

RANGE_KEYS = ("start", "stop", "num", "spacing", "endpoint")


def key(
    default: Any,
    *,
    units: str = "",
    doc: str = "",
    choices: Callable[[], Sequence[str]] | None = None,
    **constraints: Any,
) -> Any:
    """key(default, *, units="", doc="", choices=None, **constraints) -> a pydantic Field of a
    config key.

    ``constraints`` are pydantic's (gt, ge, lt, le); ``units`` (UDUNITS, "" for none) and
    ``doc`` (one line, with the paper's equation numbers) go into the schema, from which
    docs/CONFIG.md is generated (``sweep.config.reference``); ``choices`` returns the allowed
    values read from a registry at validation time (the section's validator checks them).
    """
    extra: dict[str, Any] = {}
    if units:
        extra["units"] = units
    if choices is not None:
        extra["choices"] = choices
    return Field(default, description=doc or None, json_schema_extra=extra or None, **constraints)


def field_choices(field: Any) -> tuple[str, ...] | None:
    """The registry-read choices of a field made by ``key(..., choices=...)``, or None."""
    extra = field.json_schema_extra
    choices = extra.get("choices") if isinstance(extra, dict) else None
    return tuple(choices()) if choices is not None else None


def field_bounds(field: Any) -> dict[str, float]:
    """field_bounds(field) -> {"gt"|"ge"|"lt"|"le": bound} of a schema field."""
    bounds: dict[str, float] = {}
    for m in getattr(field, "metadata", ()):
        for attr in ("gt", "ge", "lt", "le"):
            if getattr(m, attr, None) is not None:
                bounds[attr] = getattr(m, attr)
    return bounds


def field_violation(field: Any, value: float) -> bool:
    """True if ``value`` breaks the schema field's range (or is not finite)."""
    b = field_bounds(field)
    return (
        not math.isfinite(value)
        or ("gt" in b and not value > b["gt"])
        or ("ge" in b and not value >= b["ge"])
        or ("lt" in b and not value < b["lt"])
        or ("le" in b and not value <= b["le"])
    )


def field_rule(field: Any, name: str) -> str:
    """field_rule(field, name) -> the valid range of a schema field as text ("0 < dt <= 0.1",
    "e_floor >= 0"), or "" when it has none."""
    bounds = field_bounds(field)
    lo = next(((op, bounds[k]) for k, op in (("gt", "<"), ("ge", "<=")) if k in bounds), None)
    hi = next(((op, bounds[k]) for k, op in (("lt", "<"), ("le", "<=")) if k in bounds), None)
    if lo and hi:
        return f"{_bound(lo[1])} {lo[0]} {name} {hi[0]} {_bound(hi[1])}"
    if lo:
        return f"{name} {'>' if lo[0] == '<' else '>='} {_bound(lo[1])}"
    if hi:
        return f"{name} {hi[0]} {_bound(hi[1])}"
    return ""


def _bound(value: float) -> str:
    """A bound as a rule shows it: with :g (1e+07), an integer that :g would round in full
    (seed < 18446744073709551616)."""
    text = f"{value:g}"
    return str(value) if isinstance(value, int) and float(text) != value else text


def is_range_table(value: Any) -> bool:
    """is_range_table(value) -> True for a range table.

    The {start, stop, num} rule: a table (dict) with these keys is a range (RangeSpec),
    written inline and never flattened into keys; any other table is a section.
    """
    return isinstance(value, dict) and {"start", "stop", "num"} <= set(value)


class StrictSection(BaseModel):
    # strict: a float key takes a TOML float or integer, never a boolean or a string; an
    # integer key takes only an integer; a boolean only true or false. No inf or NaN
    # anywhere: every number of a config is finite (gains are checked by their records, grid
    # values by Config._grid_values, each with the value in the message)
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)


#: rig values that must be strictly positive, in [model.params] and as grid values (their
#: [model.params] fields say gt=0, which the grid check reads)
