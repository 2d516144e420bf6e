"""What `sweep status` and an interrupted `sweep run` say of a multi-fidelity store: each
pass's progress, how often the full model changed the screen's verdict and, for the coarse
screen, the certified and unsettled points and the margin errors its pilot measured."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..store import DONE, Grid, open_group
from .confirm import FULL, UNSET
from .screen import read_whole


def screen_name(g) -> str:
    """The store's screen: "coarse" (it holds success_screen) or "averaged"."""
    return "coarse" if "success_screen" in g else "averaged"


def status_lines(g, grid: Grid, done: np.ndarray) -> list[str]:
    """The multi-fidelity lines of `sweep status`: progress of each pass and how often the
    full model changed the screen's verdict (coarse screen: certified and unsettled points)."""
    coarse = screen_name(g) == "coarse"
    screen = read_whole(g, "success_screen" if coarse else "success_averaged", grid, UNSET)
    decided = read_whole(g, "decided_by", grid, UNSET)
    success = read_whole(g, "success", grid, 0)
    n = screen.size
    n_screen = int(np.count_nonzero(screen != UNSET))
    full = decided == FULL
    n_full = int(full.sum())
    changed = int(np.count_nonzero(full & (success != screen)))
    if coarse:
        step = f"screen_dt = {g.attrs.get('screen_dt')} s (coarse screen)"
        first = "screen pass     "
    else:
        step = f"averaged_dt = {g.attrs.get('averaged_dt')} s"
        first = "averaged pass   "
    lines = [
        f"{first} {n_screen:,} / {n:,} points ({100 * n_screen / n:.1f} %), {step}",
        f"full pass        {n_full:,} points decided by the full model at dt = "
        f"{g.attrs.get('dt')} s ({100 * n_full / n:.1f} % of the grid); it changed the "
        f"screen's verdict at {changed:,} of them",
    ]
    if coarse and bool(np.all(done)):
        errors = _margin_errors(g, grid, decided)
        if errors is not None:
            lines.append(f"trust rule       {errors.line()}")
        cert = read_whole(g, "step_certified", grid, UNSET)
        n_cert = int(np.count_nonzero(cert == 1))
        n_uns = int(np.count_nonzero(cert == 0))
        lines.append(
            f"certified        {n_cert:,} points ({100 * n_cert / n:.1f} %) the same at their "
            f"two steps; {n_uns:,} unsettled (`sweep plot --var step_certified` shows where)"
        )
    if n_screen and not bool(np.all(done)):
        lines.append("                 (the full pass is not finished: run `sweep run` again)")
    return lines


def _margin_errors(g, grid: Grid, decided: np.ndarray):
    """The margin errors the run's pilot measured, from the store (its config, the screen's
    margins and the full model's metrics at the pilot points); None if it cannot be read."""
    import tomllib

    from ..config import config_from_dict
    from .screen import MarginErrors, pilot_mask, screen_margins, stored_margins

    try:
        cfg = config_from_dict(tomllib.loads(g.attrs["config"]))
        pilot = pilot_mask(grid.shape, cfg.multifidelity.pilot_fraction) & (decided == FULL)
        fine = stored_margins(g, grid, cfg, pilot)
        screen = {k: v[pilot] for k, v in screen_margins(g, grid).items()}
        return MarginErrors.measure(screen, fine, cfg.multifidelity.margin_quantile)
    except Exception:  # an older or damaged store: the other lines still say what it holds
        return None


def saved_line(store: Path, grid: Grid) -> str:
    """The line of an interrupted multi-fidelity run: what each pass has saved."""
    try:
        g = open_group(store)
        coarse = screen_name(g) == "coarse"
        screen = read_whole(g, "success_screen" if coarse else "success_averaged", grid, UNSET)
        n_screen = sum(bool(np.all(screen[r] != UNSET)) for _, r in grid.iter_regions())
        n_full = int(np.count_nonzero(read_whole(g, "decided_by", grid, UNSET) == FULL))
        done = read_whole(g, DONE, grid, 0)
        n_done = sum(bool(np.all(done[r] == 1)) for _, r in grid.iter_regions())
    except Exception:
        coarse, n_screen, n_full, n_done = False, 0, 0, 0
    first = "screen" if coarse else "averaged"
    return (
        f"interrupted: {first} pass {n_screen} of {grid.n_chunks} chunks saved, {n_full:,} "
        f"full-model points saved, {n_done} of {grid.n_chunks} chunks final; run the same "
        "command to resume"
    )


__all__ = ["saved_line", "screen_name", "status_lines"]
