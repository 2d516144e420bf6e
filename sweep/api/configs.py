"""A config given to the Python API as a path, TOML text, a mapping or a ``Config``, with the
CLI's ``--set`` keys as keyword overrides (``grid__E0=[...]``) or a ``set={...}`` mapping."""

from __future__ import annotations

import copy
import json
import os
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ..config import Config, ConfigError, config_from_dict, read_config_data, set_key

#: the name recorded in a store's history for a config that is no file
PYTHON_NAME = "<python>"


def _plain(value: Any) -> Any:
    """A value as TOML data: arrays and tuples as lists, numpy scalars as Python numbers."""
    if isinstance(value, np.ndarray | tuple | list):
        return [_plain(v) for v in (value.tolist() if isinstance(value, np.ndarray) else value)]
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    return value


def config_data(config: Any) -> tuple[dict, str]:
    """config_data(config) -> (the TOML data, the name a store's history records).

    ``config``: a ``Config``; a mapping of TOML data; a path (``str`` or ``os.PathLike``) of a
    TOML file; or TOML text (a ``str`` with a newline or an ``=``).

    Raises
    ------
    ConfigError
        Another type, an unreadable file or invalid TOML.
    """
    if isinstance(config, Config):
        return tomllib.loads(config.to_toml()), PYTHON_NAME
    if isinstance(config, Mapping):
        return json.loads(json.dumps(_plain(config))), PYTHON_NAME
    if isinstance(config, os.PathLike) or (
        isinstance(config, str) and "\n" not in config and "=" not in config
    ):
        return read_config_data(config), Path(config).name
    if isinstance(config, str):
        try:
            return tomllib.loads(config), PYTHON_NAME
        except tomllib.TOMLDecodeError as err:
            raise ConfigError(f"config: the TOML text is not valid TOML ({err})") from None
    raise ConfigError(
        f"config {type(config).__name__}: allowed: a path, TOML text, a dict or a sweep.Config"
    )


def override_items(set_: Mapping[str, Any] | None, overrides: Mapping[str, Any]) -> list:
    """The (dotted key, value) pairs of ``set={...}`` then of the keywords, whose ``__`` is
    the dot (``grid__E0`` is ``grid.E0``); each value is Python data (a str stays a str)."""
    if set_ is not None and not isinstance(set_, Mapping):
        raise ConfigError(
            f"set={set_!r}: expected a mapping of --set keys, e.g. {{'grid.E0': [8.0]}}"
        )
    items = [*(set_ or {}).items(), *((k.replace("__", "."), v) for k, v in overrides.items())]
    return [(str(k), _plain(v)) for k, v in items]


def apply_items(data: dict, items: list) -> dict:
    """A copy of ``data`` with each (dotted key, value) set, as ``--set KEY=VALUE`` does.

    Raises
    ------
    ConfigError
        An empty key or a path through a value that is not a table.
    """
    data = copy.deepcopy(data)  # TOML data: tables, lists, scalars, dates and times
    for key, value in items:
        path = [p for p in key.split(".") if p]
        if not path:
            raise ConfigError(f"override {key!r}: the key is empty; e.g. grid__E0=[8, 16]")
        set_key(data, path, value, f"override {key!r}")
    return data


def resolve(config: Any, set_: Mapping[str, Any] | None, overrides: Mapping[str, Any]):
    """resolve(config, set, overrides) -> (Config, TOML data after the overrides, name).

    Raises
    ------
    ConfigError
        A bad config or override (one line naming the key, the value and what is allowed).
    """
    data, name = config_data(config)
    data = apply_items(data, override_items(set_, overrides))
    return config_from_dict(data), data, name
