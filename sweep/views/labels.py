"""Labels of figures and reports, in one place: units typeset from their UDUNITS strings,
values with their units, angles in multiples of pi, and the "fixed values" line of a title.

Every figure of ``sweep.views.plots`` (and any new figure kind) takes its axis labels, titles and
angle ticks from here, so a unit is written the same way everywhere. Nothing here imports
matplotlib at import time (the CLI's command modules import this module's users lazily).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from fractions import Fraction
from typing import Any

from ..config import units_tex, units_text


def pi_fraction(value: float, max_denominator: int = 12) -> Fraction | None:
    """pi_fraction(value) -> value / pi as a fraction with a denominator <= 12 when value is
    such a multiple of pi (to 1e-9), else None (3.1406 rad is not pi)."""
    if not math.isfinite(value):
        return None
    f = Fraction(value / math.pi).limit_denominator(max_denominator)
    return f if abs(float(f) * math.pi - value) <= 1e-9 * max(1.0, abs(value)) else None


def pi_text(f: Fraction, tex: bool = True) -> str:
    """pi_text(Fraction(3, 2)) -> "$3\\pi/2$" (tex) or "3π/2": a multiple of pi."""
    pi = r"\pi" if tex else "π"
    if f == 0:
        return "0"
    sign = "-" if f < 0 else ""
    n, d = abs(f.numerator), f.denominator
    body = (pi if n == 1 else f"{n}{pi}") + (f"/{d}" if d != 1 else "")
    return f"${sign}{body}$" if tex else f"{sign}{body}"


#: values closer to zero than this print as 0 (no quantity of the model is that small)
SNAP = 1e-12


def number_text(value: float, digits: int = 4) -> str:
    """number_text(0.350000001) -> "0.35": ``digits`` significant digits, no trailing zeros;
    a value within SNAP of zero (float noise such as -1.11e-16) is "0"."""
    if not math.isfinite(value):
        return str(value)
    if abs(value) < SNAP:
        return "0"
    return f"{value:.{digits}g}"


def value_text(value: float, units: str | None = "", tex: bool = True, digits: int = 4) -> str:
    """value_text(0.35, "A") -> "0.35 A"; an angle (units "rad") that is a simple multiple
    of pi is written so ("$\\pi/2$"); units typeset (``units_tex`` or ``units_text``)."""
    value = float(value)
    if units == "rad":
        f = pi_fraction(value)
        if f is not None:
            return pi_text(f, tex)
        digits = max(digits, 5)  # pi - 0.001 must not read as pi (3.141)
    u = units_tex(units) if tex else units_text(units)
    return f"{number_text(value, digits)} {u}".strip()


def fixed_text(
    values: Mapping[str, float], attrs: Mapping[str, tuple[str, str]], tex: bool = True
) -> str:
    """fixed_text({"i0": 0.35, "P0": 0.0}, attrs) -> "i0 = 0.35 A, P0 = 0": each name with
    its value and typeset units; ``attrs``: {name: (units, long_name)}
    (``sweep.config.dim_attrs()`` or a store's coordinate attributes)."""
    return ", ".join(
        f"{k} = {value_text(v, attrs.get(k, ('', ''))[0], tex)}" for k, v in values.items()
    )


def coord_attrs(ds: Any) -> dict[str, tuple[str, str]]:
    """coord_attrs(ds) -> {dim: (units, long_name)} of an xarray Dataset's coordinates."""
    return {
        str(d): (str(ds[d].attrs.get("units", "")), str(ds[d].attrs.get("long_name", d)))
        for d in ds.coords
    }


def with_units(text: str, units: str | None) -> str:
    """with_units("E0", "rad2 s-2") -> "E0 [rad$^2$ s$^{-2}$]"; ``text`` for unitless."""
    u = units_tex(units or "")
    return f"{text} [{u}]" if u else text


#: the shortest last line a wrapped label may have (no "(13)" or "[A]" alone on a line)
MIN_LAST_LINE = 12


def wrap_label(text: str, width: int) -> list[str]:
    """wrap_label(text, width) -> lines of at most ``width`` characters (a longer word
    stays whole), the last at least MIN_LAST_LINE long where a narrower wrap with as many
    lines gives that: the words are spread over the lines instead of leaving a fragment."""
    import textwrap

    lines = textwrap.wrap(text, width) or [text]
    if len(lines) < 2 or len(lines[-1]) >= MIN_LAST_LINE:
        return lines
    for w in range(width - 1, max(MIN_LAST_LINE, width // 2) - 1, -1):
        again = textwrap.wrap(text, w)
        if len(again) == len(lines) and len(again[-1]) >= MIN_LAST_LINE:
            return again
    return lines


def axis_label(ds: Any, dim: str, width: int = 60) -> str:
    """axis_label(ds, dim, width=60) -> "E0: initial excitation ... [rad$^2$ s$^{-2}$]": a
    coordinate's (or variable's) name, long_name and typeset units, wrapped at ``width``
    characters (the units kept whole)."""
    attrs = ds[dim].attrs
    long_name = str(attrs.get("long_name", dim))
    label = f"{dim}: {long_name}" if long_name != dim else dim
    units = units_tex(str(attrs.get("units", "")))
    plain = units_text(str(attrs.get("units", "")))
    # wrapped with the units as one word (plain text for its length), then typeset
    marker = "\x00" * (len(plain) + 2)
    lines = wrap_label(f"{label} {marker}" if units else label, width)
    return "\n".join(lines).replace(marker, f"[{units}]")


def is_angle(units: str) -> bool:
    """An axis in rad (ticks in multiples of pi)."""
    return (units or "").strip() == "rad"


def pi_axis(axis: Any, lo: float | None = None, hi: float | None = None) -> None:
    """pi_axis(ax.xaxis, lo=None, hi=None) -> None: an angle axis (rad) ticked at multiples
    of pi, labelled 0, pi/2, pi, 3pi/2, ...; the step is the finest of pi/8, pi/4, pi/2, pi,
    2 pi, ... with at most 5 steps over [lo, hi] (pi/2 when no range is given)."""
    from matplotlib.ticker import FuncFormatter, MultipleLocator

    span = abs(hi - lo) if lo is not None and hi is not None else 2 * math.pi
    base = math.pi / 8
    while span / base > 5:
        base *= 2
    axis.set_major_locator(MultipleLocator(base))

    def fmt(x: float, _pos: int) -> str:
        f = pi_fraction(x, 16)
        return pi_text(f) if f is not None else number_text(x)

    axis.set_major_formatter(FuncFormatter(fmt))


#: units of the angle form of an initial state (simulate.phi1, v1, phi2, v2)
STATE_UNITS = {"phi1": "rad", "v1": "rad s-1", "phi2": "rad", "v2": "rad s-1"}


def point_texts(attrs: Mapping[str, Any], tex: bool = True) -> tuple[str, str]:
    """point_texts(attrs) -> (initial state, gains) of a trajectory dataset as text:
    "E0 = 30 rad$^2$ s$^{-2}$, P0 = 0.02, Delta0 = $\\pi/2$" and "i0 = 0.2 A, eta = 0.5
    s$^2$ rad$^{-2}$" (rig values given in [model.params] follow the gains); read from the
    ``initial_*``, ``gain_*`` and ``rig_*`` attributes ``sweep.views.simulate.simulate`` writes."""
    from ..config import dim_attrs

    units = {k: u for k, (u, _) in dim_attrs().items()} | STATE_UNITS

    def part(prefix: str) -> list[str]:
        return [
            f"{k[len(prefix) :]} = {value_text(float(v), units.get(k[len(prefix) :], ''), tex)}"
            for k, v in attrs.items()
            if k.startswith(prefix)
        ]

    state = ", ".join(part("initial_"))
    gains = ", ".join(part("gain_") + part("rig_")) or "no gains"
    return state, gains
