"""The tests' configs in one place: the small 480-point sweep that the engine, reliability,
cluster and multi-fidelity tests share, as TOML text made by one factory."""

from __future__ import annotations

#: chunks of (1, 1, 3, 2, 2) at chunk_points = 12: Delta0 in blocks 3, 3, 3, 1 (an edge chunk)
N_POINTS = 4 * 3 * 10 * 2 * 2
N_CHUNKS = 4 * 3 * 4


def small_sweep(
    kind: str = "full", *, t_end: float = 3.0, chunk_points: int = 12, extra: str = ""
) -> str:
    """The 480-point sweep (4 E0 x 3 P0 x 10 Delta0 x 2 i0 x 2 eta, small magnets, the
    feedback_decay law) as TOML text, with model ``kind``, ``t_end`` in s, ``chunk_points``
    and ``extra`` TOML appended (more sections). With the defaults: 48 small chunks, so a run
    is under way long enough to be disturbed while each chunk is still cheap."""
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
E0 = [8.0, 16.0, 24.0, 32.0]
P0 = [-0.6, 0.0, 0.6]
Delta0 = {{start = 0.0, stop = 6.283185307179586, num = 10, endpoint = false}}
i0 = [0.1, 0.35]
eta = [0.2, 1.0]

[run]
chunk_points = {chunk_points}
{extra}"""


#: the default small sweep
CONFIG = small_sweep()


def tiny_sweep(**kw) -> str:
    """The small sweep cut to 8 points (2 E0 x 4 Delta0, one P0, i0, eta) in 4 chunks of 2
    (``small_sweep``'s keywords): a resume that recomputes one chunk takes moments."""
    text = small_sweep(**{"chunk_points": 2, **kw})
    for old, new in (
        ("E0 = [8.0, 16.0, 24.0, 32.0]", "E0 = [8.0, 24.0]"),
        ("P0 = [-0.6, 0.0, 0.6]", "P0 = [0.0]"),
        ("num = 10", "num = 4"),
        ("i0 = [0.1, 0.35]", "i0 = [0.35]"),
        ("eta = [0.2, 1.0]", "eta = [0.2]"),
    ):
        text = text.replace(old, new)
    return text
