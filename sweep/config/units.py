"""UDUNITS strings as text: "rad2 s-2" as "rad² s⁻²" (Markdown, the console) or as TeX for
figures; the one place both the config reference and the figures read."""

from __future__ import annotations

import re

_TOKEN = re.compile(r"^([A-Za-z]+)(-?\d+)?$")
_SUPERSCRIPT = str.maketrans("-0123456789", "⁻⁰¹²³⁴⁵⁶⁷⁸⁹")


def _tokens(units: str) -> list[tuple[str, str]] | None:
    out = []
    for tok in units.split():
        m = _TOKEN.match(tok)
        if m is None:
            return None
        out.append((m[1], m[2] or ""))
    return out


def units_tex(units: str | None) -> str:
    """units_tex("rad2 s-2") -> "rad$^2$ s$^{-2}$": UDUNITS powers as matplotlib mathtext
    superscripts; "" for the dimensionless "1" (and for ""); a string that is not a product
    of powers is returned as it is."""
    units = (units or "").strip()
    if units in ("", "1"):
        return ""
    toks = _tokens(units)
    if toks is None:
        return units
    return " ".join(f"{u}$^{{{p}}}$" if len(p) > 1 else (f"{u}$^{p}$" if p else u) for u, p in toks)


def units_text(units: str | None) -> str:
    """units_text("rad2 s-2") -> "rad² s⁻²": the same with Unicode superscripts (for
    Markdown and the console); "" for "1"."""
    units = (units or "").strip()
    if units in ("", "1"):
        return ""
    toks = _tokens(units)
    if toks is None:
        return units
    return " ".join(u + p.translate(_SUPERSCRIPT) for u, p in toks)
