"""Reading a config: TOML text or file, ``--set`` overrides, errors as one line; the TOML
writer of the config's own shapes."""

from __future__ import annotations

import copy
import tomllib
from pathlib import Path
from typing import Any

from .errors import (
    ConfigError,
)
from .schema import Config, config_from_dict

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
    data = copy.deepcopy(data)  # TOML data: tables, lists, scalars, dates and times
    for item in overrides:
        path, value = parse_override(item)
        set_key(data, path, value, f"--set {item!r}")
    return data


def set_key(data: dict, path: list[str], value: Any, what: str) -> None:
    """data[path[0]]...[path[-1]] = value in place, making the tables on the way (one
    override: ``--set`` or a keyword of ``sweep.run``).

    Raises
    ------
    ConfigError
        A path through a value that is not a table; the message starts with ``what``.
    """
    node = data
    for part in path[:-1]:
        nxt = node.setdefault(part, {})
        if not isinstance(nxt, dict):
            raise ConfigError(f"{what}: {part} is a value, not a table")
        node = nxt
    node[path[-1]] = value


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
    return config_from_dict(read_config_data(path, overrides))


def read_config_data(path: str | Path, overrides: list[str] | None = None) -> dict:
    """read_config_data(path, overrides=None) -> the TOML data of ``path`` with the --set
    overrides applied, not validated (``config_from_dict`` validates it).

    Raises
    ------
    ConfigError
        An unreadable file, invalid TOML or a bad override.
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
    return apply_overrides(data, overrides or [])
