"""What study a store is, as a figure title says it: the spreads with their distributions,
the sampled rigs per point and the realism settings (the model and law are in
``maps.run_text``, the gains in the selection).

Read from the store's own ``config`` attribute (the config that made it); numbers with
``number_text`` (four significant digits, float noise as 0).
"""

from __future__ import annotations

import tomllib
from collections.abc import Mapping
from typing import Any

from ..config import REALISM_DIMS, ConfigError, config_from_dict, realism_of, spread_dims
from .labels import number_text, value_text


def store_config(attrs: Mapping[str, Any]):
    """The Config of a store's ``config`` attribute, or None (none, or not a valid one)."""
    try:
        return config_from_dict(tomllib.loads(str(attrs.get("config", ""))))
    except (ConfigError, tomllib.TOMLDecodeError):
        return None


def _spread(s) -> str:
    if s.kind == "rel":
        return f"{s.dist} ±{number_text(100 * s.value)} %"
    return f"{s.dist} ±{number_text(s.value)}"


def spreads_text(cfg) -> str:
    """ "J, ke normal ±10 %, a uniform ±5 %; 64 rigs per point" (parameters of one spread
    together), or "" for a nominal sweep."""
    unc = cfg.uncertainty
    if unc is None:
        return ""
    swept = {d.rsplit("_", 1)[0] for d in cfg.grid.entries() if d in spread_dims()}
    groups: dict[str, list[str]] = {}
    for name, s in unc.params.items():
        text = f"{s.dist} {s.kind} swept" if name in swept else _spread(s)
        groups.setdefault(text, []).append(name)
    spreads = "; ".join(f"{', '.join(names)} {text}" for text, names in groups.items())
    rigs = f"{unc.samples} rigs per point"
    if unc.controller != "nominal":
        rigs += ", the controller knows the sampled rig"
    return f"spreads: {spreads or 'none'} ({rigs})"


def realism_text(cfg) -> str:
    """ "encoder 0.36 degree, update period 0.05 s, i_max 1 A", or "" for the ideal loop."""
    r = realism_of(cfg)
    entries = cfg.grid.entries()
    parts = []
    for name, (units, _) in REALISM_DIMS.items():
        shown = name.replace("_", " ").replace("encoder step", "encoder")
        if name in entries:
            parts.append(f"{shown} swept")
        elif getattr(r, name) is not None:
            parts.append(f"{shown} {value_text(getattr(r, name), units)}")
    if r.coil_dynamics:
        parts.append("coil dynamics")
    return f"realism: {', '.join(parts)}" if parts else ""


def study_lines(attrs: Mapping[str, Any]) -> list[str]:
    """The lines of a figure title that name a robustness study (spreads, rigs, realism),
    none for a nominal, ideal sweep."""
    cfg = store_config(attrs)
    if cfg is None:
        return []
    out = [t for t in (spreads_text(cfg), realism_text(cfg)) if t]
    return out
