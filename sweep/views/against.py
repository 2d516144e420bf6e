"""The difference map of two sides of a paired comparison (`sweep plot A --against B`).

Each cell is the mean over the dimensions not on the axes of the per-point difference A - B
of success (or success_prob): +1 where A succeeds and B does not, -1 the reverse. The title
names both sides (store, the values held fixed, the study) and states the difference over
all points with its paired 95 % interval and the points lost and gained."""

from __future__ import annotations

import textwrap

import numpy as np

from ..config import ConfigError, units_text

__all__ = ["difference_figure"]

#: characters per title line
TITLE_WIDTH = 100


def _axes(dims: list[str], x: str | None, y: str | None) -> tuple[str, str | None]:
    for flag, d in (("--x", x), ("--y", y)):
        if d is not None and d.lower() != "none" and d not in dims:
            raise ConfigError(
                f"{flag} {d!r}: not a dimension of both sides; allowed: {', '.join(dims)}"
            )
    if x is None:
        x = "E0" if "E0" in dims else dims[0]
    if y is not None and y.lower() == "none":
        return x, None
    if y is None:
        y = next((d for d in dims if d != x), None)
    if y == x:
        raise ConfigError(f"--y {y!r}: the same dimension as --x; pick another")
    return x, y


def _axis_label(values, d: str) -> str:
    units = units_text(values[d].attrs.get("units", ""))
    return f"{d} [{units}]" if units else d


def _ticks(ax, axis: str, values: np.ndarray) -> None:
    """Ticks at the grid's own values when there are few (each cell labelled)."""
    if values.size <= 12:
        (ax.set_xticks if axis == "x" else ax.set_yticks)(values)
        labels = [f"{v:.3g}" for v in values]
        (ax.set_xticklabels if axis == "x" else ax.set_yticklabels)(labels)


def _pts(v: float) -> str:
    return f"{100 * v:+.1f}"


def difference_figure(comp, *, x: str | None = None, y: str | None = None, title=None):
    """difference_figure(comp, x=None, y=None, title=None) -> matplotlib Figure of the
    Comparison ``comp`` (sweep.trust.against) over (x, y), or a profile along x (y "none")."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    a, b, r = comp.a, comp.b, comp.result
    diff = a.values - b.values.transpose(*a.values.dims)
    dims = [d for d in a.values.dims if d != "sample"]
    x, y = _axes(dims, x, y)
    on_axes = [d for d in (y, x) if d is not None]
    reduced = [d for d in dims if d not in on_axes]
    field = diff.mean(reduced, skipna=True) if reduced else diff
    fig, ax = plt.subplots(figsize=(7.5, 5.6), layout="constrained")
    xs = np.asarray(a.values[x].values, np.float64)
    if y is None:
        ax.axhline(0.0, color="0.6", lw=0.8)
        ax.plot(xs, 100 * np.asarray(field.values, np.float64), "o-", color="C3")
        ax.set_ylabel(f"A - B: {a.var} minus {b.var} [percentage points]")
    else:
        field = field.transpose(y, x)
        ys = np.asarray(a.values[y].values, np.float64)
        mesh = ax.pcolormesh(
            xs, ys, np.asarray(field.values, np.float64), cmap="RdBu", vmin=-1, vmax=1,
            shading="nearest",
        )  # fmt: skip
        bar = fig.colorbar(mesh, ax=ax)
        bar.set_label("A - B (+1: A succeeds, B does not)")
        ax.set_ylabel(_axis_label(a.values, y))
        _ticks(ax, "y", ys)
    ax.set_xlabel(_axis_label(a.values, x))
    _ticks(ax, "x", xs)
    lines = [
        f"A - B: {a.var} of {a.label()} minus {b.var} of {b.label()}",
        f"A: {a.study}",
        f"B: {b.study}",
    ]
    if reduced:
        lines.append("mean over " + ", ".join(f"{d} ({a.values.sizes[d]} values)" for d in reduced))
    lines.append(
        f"A - B = {_pts(r.diff)} points over {r.n} points, 95 % paired interval "
        f"[{_pts(r.lo)}, {_pts(r.hi)}]; lost {r.lost}, gained {r.gained}"
    )
    wrapped = [w for line in lines for w in textwrap.wrap(line, TITLE_WIDTH)]
    text = "\n".join(wrapped)
    if title:
        text = f"{title}\n{text}"
    ax.set_title(text, fontsize=8, loc="left")
    return fig
