"""Figure paths: the formats matplotlib writes, checked before anything is computed."""

from __future__ import annotations

import os
from pathlib import Path

from ..config import ConfigError


def figure_formats() -> dict[str, str]:
    """figure_formats() -> {extension: description} of the formats matplotlib can write."""
    from matplotlib.figure import Figure

    return Figure().canvas.get_supported_filetypes()


def check_figure_path(path: str | os.PathLike, option: str) -> Path:
    """check_figure_path(path, option) -> Path(path), or ConfigError naming ``option`` when
    its extension is not a figure format matplotlib writes (png, svg, pdf, ...)."""
    path = Path(path)
    allowed = figure_formats()
    ext = path.suffix.lstrip(".").lower()
    if ext not in allowed:
        raise ConfigError(
            f"{option} {str(path)!r}: unknown figure format {ext or '(none)'!r}; "
            f"allowed: {', '.join(sorted(allowed))}"
        )
    return path
