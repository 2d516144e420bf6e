"""Labels beside markers that never overlap one another, the markers or the axes' edge.

``place_labels`` draws the figure once to fix its layout (the constrained layout engine is then
turned off, so that the positions found stay), measures each label once, and puts it at the
nearest free place of a lattice of offsets around its marker: its text box inside the axes
and clear of every label placed before it and of every marker. A label put away from its
marker gets a thin leader line. Where no place is free (more labels than room) the one of
least overlap is taken.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.text import Text

#: the lattice of label centres around a marker, points: horizontal and vertical steps, reach
_STEP_X, _STEP_Y, _REACH_X, _REACH_Y = 8.0, 4.0, 240.0, 160.0
#: half the side of a marker's box, and the gap kept around boxes, points
_MARKER, _PAD = 4.5, 1.0
#: a label farther than this from its marker (gap between box and marker, points) gets a leader
_LEADER = 6.0


def _lattice() -> np.ndarray:
    """(n, 2) offsets in points, nearest first (horizontal distance counts half: labels are
    wide)."""
    xs = np.arange(-_REACH_X, _REACH_X + 1e-9, _STEP_X)
    ys = np.arange(-_REACH_Y, _REACH_Y + 1e-9, _STEP_Y)
    grid = np.array(np.meshgrid(xs, ys)).reshape(2, -1).T
    order = np.argsort(np.hypot(0.5 * grid[:, 0], grid[:, 1]), kind="stable")
    return grid[order]


def _overlaps(boxes: np.ndarray, taken: np.ndarray) -> np.ndarray:
    """Total overlap area of each candidate box (n, 4: x0, y0, x1, y1) with the taken ones."""
    if not len(taken):
        return np.zeros(len(boxes))
    w = np.minimum(boxes[:, None, 2], taken[None, :, 2]) - np.maximum(
        boxes[:, None, 0], taken[None, :, 0]
    )
    h = np.minimum(boxes[:, None, 3], taken[None, :, 3]) - np.maximum(
        boxes[:, None, 1], taken[None, :, 1]
    )
    return (np.clip(w, 0, None) * np.clip(h, 0, None)).sum(axis=1)  # fmt: skip


def place_labels(ax, xy: Sequence[tuple[float, float]], labels: Sequence[str], **text_kw):
    """place_labels(ax, xy, labels, **text_kw) -> the annotations, one per (x, y) data
    point, placed without overlap where there is room (module docstring); ``text_kw`` goes
    to ``Axes.annotate`` (fontsize, colour)."""
    fig = ax.figure
    if not isinstance(fig.canvas, FigureCanvasAgg):
        FigureCanvasAgg(fig)
    fig.canvas.draw()  # the layout (constrained) decides the axes' place: fix it
    fig.set_layout_engine("none")
    renderer = fig.canvas.get_renderer()
    pt = fig.dpi / 72.0
    frame = ax.get_window_extent(renderer)
    centres = np.array([ax.transData.transform(p) for p in xy]).reshape(-1, 2)
    r = (_MARKER + _PAD) * pt
    taken = [np.array([x - r, y - r, x + r, y + r]) for x, y in centres]
    offsets = _lattice()
    out = []
    for (cx, cy), p, label in zip(centres, xy, labels, strict=True):
        probe = ax.annotate(label, p, xytext=(0, 0), textcoords="offset points",
                            ha="center", va="center", **text_kw)  # fmt: skip
        box = Text.get_window_extent(probe, renderer)
        probe.remove()
        hw, hh = 0.5 * box.width + _PAD * pt, 0.5 * box.height + _PAD * pt
        # a label never covers its own marker: its centre at least half its size away
        ok = (np.abs(offsets[:, 0]) * pt >= hw + r) | (np.abs(offsets[:, 1]) * pt >= hh + r)
        cand = offsets[ok]
        x, y = cx + cand[:, 0] * pt, cy + cand[:, 1] * pt
        boxes = np.stack([x - hw, y - hh, x + hw, y + hh], axis=1)
        inside = (
            (boxes[:, 0] >= frame.x0) & (boxes[:, 2] <= frame.x1)
            & (boxes[:, 1] >= frame.y0) & (boxes[:, 3] <= frame.y1)
        )  # fmt: skip
        cost = _overlaps(boxes, np.array(taken)) + np.where(inside, 0.0, 1e12)
        k = int(np.argmin(cost))  # the first (nearest) of the least overlap
        dx, dy = cand[k]
        gap = max(abs(dx) * pt - hw - r, abs(dy) * pt - hh - r)
        lead = {"arrowprops": {"arrowstyle": "-", "color": "0.5", "lw": 0.5}}
        ann = ax.annotate(
            label, p, xytext=(dx, dy), textcoords="offset points", ha="center", va="center",
            annotation_clip=False, **(lead if gap > _LEADER * pt else {}), **text_kw,
        )  # fmt: skip
        taken.append(boxes[k])
        out.append(ann)
    return out
