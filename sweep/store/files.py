"""Files of a store and its outputs: the atomic write of a file or folder, removal, and
zarr's warnings silenced where the engine's own files sit beside zarr nodes."""

from __future__ import annotations

import os
import shutil
import warnings
from collections.abc import Callable
from contextlib import contextmanager
from pathlib import Path


def remove_path(path: Path) -> None:
    """Remove a file, link or folder tree; nothing if it is not there."""
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    elif path.exists() or path.is_symlink():
        path.unlink()


def atomic_write(path: str | os.PathLike, write: Callable[[Path], object]) -> Path:
    """atomic_write(path, write) -> path: ``write(tmp)`` to a temporary sibling, then rename.

    ``path`` is replaced only once ``write`` has finished, so a failed write leaves neither a
    partial file nor a temporary one. The temporary keeps the suffix (a figure's format, a
    .zarr folder). Parent folders are created.

    Parameters
    ----------
    path : str or PathLike
        A file or a folder (a zarr store) to create or replace.
    write : callable
        ``write(tmp_path)`` writes the content; whatever it raises propagates.

    Returns
    -------
    Path
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp-{os.getpid()}{path.suffix}")
    try:
        write(tmp)
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path)  # os.replace cannot replace a non-empty folder
        os.replace(tmp, path)
    finally:
        remove_path(tmp)
    return path


@contextmanager
def quiet_zarr():
    """zarr warns that consolidated metadata is not in the v3 spec (xarray reads it fine) and,
    when it lists the group, that the engine's files are not zarr nodes (they are not meant
    to be)."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Consolidated metadata is currently not part")
        warnings.filterwarnings("ignore", message=r"Object at \.sweep[.\w-]* is not recognized")
        yield
