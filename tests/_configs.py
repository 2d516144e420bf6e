"""The tests' configs in one place: the small 480-point sweep that the engine, reliability,
cluster and multi-fidelity tests share, as TOML text made by one factory."""

from __future__ import annotations

#: chunks of (1, 1, 3, 2, 2) at chunk_points = 12: Delta0 in blocks 3, 3, 3, 1 (an edge chunk)
N_POINTS = 4 * 3 * 10 * 2 * 2
N_CHUNKS = 4 * 3 * 4


#: the small sweep's grid, each value as TOML
SMALL_GRID = {
    "E0": "[8.0, 16.0, 24.0, 32.0]",
    "P0": "[-0.6, 0.0, 0.6]",
    "Delta0": "{start = 0.0, stop = 6.283185307179586, num = 10, endpoint = false}",
    "i0": "[0.1, 0.35]",
    "eta": "[0.2, 1.0]",
}


def small_sweep(
    kind: str = "full",
    *,
    t_end: float = 3.0,
    chunk_points: int = 12,
    grid: dict[str, str] | None = None,
    extra: str = "",
) -> str:
    """The 480-point sweep (4 E0 x 3 P0 x 10 Delta0 x 2 i0 x 2 eta, small magnets, the
    feedback_decay law) as TOML text, with model ``kind``, ``t_end`` in s, ``chunk_points``,
    ``grid`` (TOML values replacing those of SMALL_GRID) and ``extra`` TOML appended (more
    sections). With the defaults: 48 small chunks, so a run is under way long enough to be
    disturbed while each chunk is still cheap."""
    lines = "\n".join(f"{k} = {v}" for k, v in {**SMALL_GRID, **(grid or {})}.items())
    return f"""\
[model]
kind = "{kind}"
magnets = "small"

[control]
law = "feedback_decay"

[integrator]
dt = 1e-3
t_end = {t_end!r}

[grid]
{lines}

[run]
chunk_points = {chunk_points}
{extra}"""


#: the default small sweep
CONFIG = small_sweep()

#: 8 points (2 E0 x 4 Delta0, one P0, i0 and eta)
TINY_GRID = {
    "E0": "[8.0, 24.0]",
    "P0": "[0.0]",
    "Delta0": "{start = 0.0, stop = 6.283185307179586, num = 4, endpoint = false}",
    "i0": "[0.35]",
    "eta": "[0.2]",
}


def tiny_sweep(**kw) -> str:
    """The small sweep cut to 8 points in 4 chunks of 2 (``small_sweep``'s keywords): a resume
    that recomputes one chunk takes moments."""
    return small_sweep(**{"chunk_points": 2, "grid": TINY_GRID, **kw})
