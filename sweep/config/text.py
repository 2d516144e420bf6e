"""A minimal TOML writer for the config's own shapes (tables, scalars, lists, inline range
tables): the effective config of ``Config.to_toml`` and the values in messages."""

from __future__ import annotations

import json
import math
from typing import Any

from .fields import is_range_table


def toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ("inf" if v > 0 else "-inf") if v == v else "nan"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {toml_value(x)}" for k, x in v.items()) + "}"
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
        lines.append(f"{k} = {toml_value(v)}")
    if lines:
        lines.append("")
    for k, v in tables.items():
        lines.append(dump_toml(v, f"{prefix}.{k}" if prefix else k))
    return "\n".join(lines)


def _is_table(key: str, value: dict) -> bool:
    # range tables and the spreads of [uncertainty.params] are written inline
    return not is_range_table(value) and "dist" not in value
