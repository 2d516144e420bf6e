"""[grid]: numbers, ordered lists and range tables, checked with messages that say what was
meant."""

from __future__ import annotations

from typing import Any, Literal

import numpy as np
from pydantic import (
    BaseModel,
    ConfigDict,
    TypeAdapter,
    ValidationError,
    model_serializer,
    model_validator,
)

import kernels as K

from .dims import INITIAL_DIMS, LEGACY_CORE_DIMS, extra_dims
from .errors import is_number, number_error, toml_text, type_name, unknown_key_message
from .fields import RANGE_KEYS, StrictSection, field_rule, key


class RangeSpec(StrictSection):
    """A grid range {start, stop, num[, spacing = "linear"|"log"][, endpoint = true]}."""

    start: float = key(..., doc="first value")
    stop: float = key(..., doc="last value (excluded with endpoint = false)")
    num: int = key(..., ge=1, le=10_000_000, doc="number of values")
    spacing: Literal["linear", "log"] = key("linear", doc="even steps of the value or of its log")
    endpoint: bool = key(True, doc="include stop")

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


def _range_hint(name: str, values: list) -> str:
    """A hint when a 3-value list looks like a range written as a list ([start, stop, num])."""
    if len(values) != 3:
        return ""
    a, b, n = values
    if not (float(n).is_integer() and n >= 2 and (isinstance(n, int) or not a < b < n)):
        return ""
    return (
        f"; a range of {int(n)} values from {a:g} to {b:g} is written "
        f"{{start = {float(a)!r}, stop = {float(b)!r}, num = {int(n)}}}"
    )


def _step_hint(value: dict) -> str:
    """For a range given with ``step``: the num that gives that step, when it fits."""
    start, stop, step = (value.get(k) for k in ("start", "stop", "step"))
    if not all(is_number(v) for v in (start, stop, step)) or step == 0:
        return ""
    n = (stop - start) / step
    if n >= 0 and abs(n - round(n)) < 1e-9 * max(1.0, abs(n)):
        return f"; for a step of {step:g} write num = {round(n) + 1}"
    return f"; (stop - start) / step = {n:.4g} is no whole number of steps"


def check_grid_entry(name: str, value: Any) -> Any:
    """check_grid_entry(name, value) -> value, if it is a grid entry of dimension ``name``.

    A number; a list of numbers in increasing or decreasing order (the store's coordinates
    follow the list as written: positional indices and nearest selection need an ordered
    axis, so an unordered list is refused with the sorted one to copy, never re-ordered
    behind the user's back); or a range table with the keys of RANGE_KEYS. Numbers are TOML
    floats or integers, never booleans or strings.

    Raises
    ------
    ValueError
        One line naming grid.NAME, the value and what is allowed (a list that looks like
        [start, stop, num] gets the range spelled out, a range with ``step`` the num to use).
    """
    k = f"grid.{name}"
    if is_number(value):
        return value
    if isinstance(value, list):
        if not value:
            raise ValueError(f"{k} = []: an empty list has no values; give at least one")
        for i, v in enumerate(value):
            if not is_number(v):
                raise ValueError(number_error(f"{k}[{i}]", v))
        arr = np.asarray(value, np.float64)
        with np.errstate(over="ignore"):  # -max to +max overflows to inf: its sign holds
            d = np.diff(arr)
        if arr.size > 2 and not (np.all(d > 0) or np.all(d < 0)) and not np.any(d == 0):
            sorted_list = toml_text(sorted(float(v) for v in value))
            raise ValueError(
                f"{k} = {toml_text(value)} is not in order; write it sorted, {sorted_list} (a "
                f"list's order is the store's axis order){_range_hint(name, value)}"
            )
        return value
    if isinstance(value, dict):
        unknown = [x for x in value if x not in RANGE_KEYS]
        if unknown:
            hint = _step_hint(value) if "step" in unknown else ""
            raise ValueError(
                f"{k} = {toml_text(value)}: unknown key {unknown[0]} in a range; a range takes "
                'start, stop, num and optionally spacing ("linear" | "log") and endpoint '
                f"(true | false){hint}"
            )
        try:
            RangeSpec.model_validate(value)
        except ValidationError as err:
            raise ValueError(_range_error(k, err)) from None
        return value
    raise ValueError(
        f"{k} = {toml_text(value)}: expected a number, a list of numbers or a range "
        f"{{start, stop, num}}, got {type_name(value)}"
    )


def _range_error(k: str, err: ValidationError) -> str:
    """The one-line message of a range table that RangeSpec refuses."""
    e = err.errors()[0]
    member = ".".join(str(x) for x in e["loc"])
    if e["type"] == "missing":
        return (
            f"{k}.{member} is missing; a range takes start, stop and num, e.g. "
            "{start = 5.0, stop = 40.0, num = 8}"
        )
    if e["type"] in EXPECTED_TYPES and member:
        return number_error(f"{k}.{member}", e["input"], EXPECTED_TYPES[e["type"]])
    field = RangeSpec.model_fields.get(member)
    if e["type"] in RANGE_ERRORS and field is not None:
        rule = field_rule(field, member)
        return f"{k}.{member} = {toml_text(e['input'])} is out of range; allowed: {rule}"
    msg = e["msg"].removeprefix("Value error, ")
    if not member:
        return f"{k} = {toml_text(e.get('input'))}: {msg}"
    return f"{k}.{member} = {toml_text(e.get('input'))}: {msg}"


#: pydantic's range-error kinds (gt, ge, lt, le)
RANGE_ERRORS = ("greater_than", "greater_than_equal", "less_than", "less_than_equal")
#: pydantic's type-error kinds -> what the key expects, in words
EXPECTED_TYPES = {
    "float_type": "a number",
    "int_type": "an integer",
    "bool_type": "true or false",
    "string_type": "a string",
}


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
    """[grid]: the initial state E0, P0, Delta0 and any dimension of ``extra_dims()`` (the
    gains of the laws, rig values, spreads, realism settings), each a number, an ordered list
    or a range table."""

    model_config = ConfigDict(extra="allow", frozen=True)

    E0: GridValue | None = None
    P0: GridValue | None = None
    Delta0: GridValue | None = None

    @model_validator(mode="before")
    @classmethod
    def _known_entries(cls, data: Any):
        if isinstance(data, dict):
            extra = extra_dims()
            for name, value in data.items():
                if name not in INITIAL_DIMS and name not in extra:
                    gain = K.gain_specs().get(name)
                    if gain is not None:
                        raise ValueError(
                            f"grid.{name}: the gain {name} is not sweepable; give it in [control]"
                        )
                    raise ValueError(
                        unknown_key_message(f"grid.{name}", value, (*INITIAL_DIMS, *extra)).replace(
                            "unknown key", "unknown grid dimension", 1
                        )
                    )
                check_grid_entry(name, value)
        return data

    @model_serializer(mode="wrap")
    def _canonical(self, handler, info):
        # The canonical form of the first versions, whose config_sha256 every store written
        # since carries: E0, P0, Delta0, i0 and eta first, as typed values (null when absent),
        # then the other entries as written. Written so, the fingerprint and the config text
        # of a config never change with the schema.
        data = handler(self)
        extra = self.model_extra or {}
        out = {k: data.get(k) for k in INITIAL_DIMS}
        for name in LEGACY_CORE_DIMS[len(INITIAL_DIMS) :]:
            value = extra.get(name)
            out[name] = (
                None
                if value is None
                else _TYPED.dump_python(_TYPED.validate_python(value), mode="json")
            )
        out.update({k: v for k, v in data.items() if k not in out})
        return {k: v for k, v in out.items() if v is not None} if info.exclude_none else out

    def entries(self) -> dict[str, GridValue]:
        """entries() -> {dim: spec}: E0, P0, Delta0, then the others as written (range tables
        as RangeSpec)."""
        out = {k: getattr(self, k) for k in INITIAL_DIMS if getattr(self, k) is not None}
        for k, v in (self.model_extra or {}).items():
            out[k] = RangeSpec(**v) if isinstance(v, dict) else v
        return out


#: a grid entry's value as a typed field holds it (lists of floats, RangeSpec)
_TYPED = TypeAdapter(GridValue)


def grid_length(spec) -> int:
    """Number of values of a grid entry without building them."""
    if isinstance(spec, RangeSpec):
        return spec.num
    if isinstance(spec, list | tuple):
        return len(spec)
    return 1
