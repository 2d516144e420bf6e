"""Damage: which chunks of a store are proven computed, which are damaged, and the repair.

A chunk is *proven* when every data variable's chunk file exists, is bound to its place (its
sha256 keyed by variable and chunk matches the chunk's digest file, ``sweep.store.manifest``;
a store of an earlier version has unbound chunks, reported apart), decodes (Blosc and the
CRC32C checksum of ``sweep.store``) and holds plausible values (flags among their
``flag_values``, ``t_stop`` finite within [0, t_end] of the store's config). Before any chunk,
the documents and coordinates are checked against the metadata manifest
(``manifest.check_metadata``): damage there makes ``verify_store`` raise ``StoreDamaged``
(a run refuses; `sweep repair` restores them first), or, with ``metadata="report"``, is
reported in ``Verification.metadata``. ``verify_store`` reads every chunk whose
``done`` block claims it computed, or whose ``done`` block is itself unreadable, or that has
data files without a ``done`` block, and sorts the chunks:

- sound: done and proven;
- damaged: ``done`` says computed (or cannot be read) but the data do not prove it: the chunk
  must be computed again;
- rebuilt: the ``done`` block is missing or unreadable but the data prove the chunk: its
  ``done`` block is written again (1) instead of recomputing;
- not done: nothing claims it and nothing proves it.

A store written in two passes (a multi-fidelity sweep: ``store.Layout.later``) has a third
state: *staged*, the first pass's variables proven while the later pass's variable is missing
or still holds its fill value at some point and ``done`` is not set: neither damaged nor
computed again by the chunk tasks; the later pass completes it. There a ``done`` block is only
rebuilt when the later variable is complete too.

*Annotations* (``sweep certify``'s variables) are optional: a chunk file may be missing (not
annotated there); one that is present must decode and hold plausible values, else it is
reported and deleted by the repair (its points then read as not annotated), and the chunk's
results stay as they are.

``apply_repair`` (under the commit lock, with a new epoch) deletes the damaged chunks' files
(their points then read as missing, not as wrong numbers) and rewrites the rebuilt ``done``
blocks; the engine then computes every chunk that is not proven. `sweep run` does this on
every resume, `sweep repair STORE` with the store's own config, `sweep status --verify` only
reports.
"""

from __future__ import annotations

import os
import shutil
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .digests import bound_required, check_file, file_key, read_digests, remove_digests
from .fencing import (
    array_rank,
    chunk_file,
    fsync_dir,
    install_staged,
    key_separator,
    stage_chunk,
)
from .grid import Grid
from .manifest import check_metadata


@dataclass
class ChunkCheck:
    """The verdict on one chunk: ``done`` is ``"yes"``, ``"no"`` (no block, or zeros) or
    ``"unreadable"``; ``problems`` lists what is wrong with its data (empty: proven)."""

    chunk: int
    done: str
    problems: list[str] = field(default_factory=list)
    checked: bool = False
    done_note: str = ""
    #: the later pass's variable is missing or holds its fill value somewhere in the chunk
    unfinished: bool = False
    #: damaged annotation files of the chunk: (variable, what is wrong)
    annotations: list[tuple[str, str]] = field(default_factory=list)
    #: chunk files without a digest of their place (a store of an earlier version)
    unbound: int = 0

    @property
    def proven(self) -> bool:
        """The data of the (first) pass prove the chunk computed."""
        return self.checked and not self.problems

    @property
    def final(self) -> bool:
        """Proven, and no later pass left to run on it."""
        return self.proven and not self.unfinished

    @property
    def damaged(self) -> bool:
        return self.done in ("yes", "unreadable") and not self.final

    @property
    def rebuilt(self) -> bool:
        return self.done != "yes" and self.final

    @property
    def staged(self) -> bool:
        """First pass proven, later pass not finished, ``done`` not claimed."""
        return self.done == "no" and self.proven and self.unfinished


@dataclass
class Verification:
    """verify_store's result: one ChunkCheck per chunk."""

    grid: Grid
    checks: list[ChunkCheck]
    variables: tuple[str, ...]
    #: damaged documents and coordinates (manifest.check_metadata), one line each
    metadata: list[str] = field(default_factory=list)

    @property
    def sound(self) -> list[int]:
        return [c.chunk for c in self.checks if c.done == "yes" and c.proven]

    @property
    def damaged(self) -> list[ChunkCheck]:
        return [c for c in self.checks if c.damaged]

    @property
    def rebuilt(self) -> list[ChunkCheck]:
        return [c for c in self.checks if c.rebuilt]

    @property
    def todo(self) -> list[int]:
        """Chunks to compute: every chunk the data do not prove, and every damaged one."""
        return [c.chunk for c in self.checks if not c.proven or c.damaged]

    @property
    def staged(self) -> list[int]:
        """Chunks whose first pass is proven and whose later pass is not finished."""
        return [c.chunk for c in self.checks if c.staged]

    @property
    def annotations(self) -> list[ChunkCheck]:
        """Chunks with damaged annotation files."""
        return [c for c in self.checks if c.annotations]

    @property
    def unbound(self) -> list[int]:
        """Chunks with files no digest binds to their place (written by an earlier version)."""
        return [c.chunk for c in self.checks if c.unbound]

    @property
    def clean(self) -> bool:
        return not self.damaged and not self.rebuilt and not self.annotations and not self.metadata


def _plausible(name: str, values: np.ndarray, attrs: dict, fill, t_end: float) -> str | None:
    """Why ``values`` cannot be a computed chunk of variable ``name``, or None (a flag's
    fill value marks a point where the flag is undefined, not damage)."""
    flags = attrs.get("flag_values")
    if flags is not None:
        allowed = np.asarray([*flags, *([fill] if fill is not None else [])])
        ok = np.isin(values, allowed)
        if not ok.all():
            return f"value {values[~ok].flat[0]} not among flag_values {list(flags)}"
    if name == "t_stop":
        ok = np.isfinite(values) & (values >= 0) & (values <= t_end * (1 + 1e-9))
        if not ok.all():
            return f"value {values[~ok].flat[0]} is not a stop time in [0, {t_end}] s"
    return None


def _read_block(arr, region) -> np.ndarray:
    return np.asarray(arr[region])


def verify_store(
    store: str | Path,
    grid: Grid,
    variables: tuple[str, ...],
    *,
    later: str | None = None,
    optional: tuple[str, ...] = (),
    threads: int = 0,
    metadata: str = "raise",
):
    """verify_store(store, grid, variables, *, later=None, optional=(), metadata="raise") ->
    Verification (reads, never writes).

    ``variables``: the data variables (the ``done`` mask is read separately); ``later``: the
    one of them a later pass completes (staged chunks, module doc); ``optional``: annotation
    variables, checked where their chunk files exist. ``threads``: parallel readers (0: up to
    8, one per core). ``metadata``: "raise" (damaged documents or coordinates raise
    StoreDamaged before any chunk is read) or "report" (listed in ``Verification.metadata``;
    the chunks are read with the documents as they are).
    """
    from .files import quiet_zarr
    from .inspect import open_group, store_t_end

    store = Path(store)
    meta = check_metadata(store)
    if metadata == "raise":
        meta.require()
    with quiet_zarr():
        group = open_group(store, check=False)
        arrays = {name: group[name] for name in (*variables, *optional, "done")}
    attrs = {name: dict(arrays[name].attrs) for name in (*variables, *optional)}
    fills = {name: arrays[name].fill_value for name in (*variables, *optional)}
    root = dict(group.attrs)
    t_end = store_t_end(root)
    required = bound_required(root)
    seps = {name: _separator(arrays[name]) for name in arrays}
    ranks = {name: arrays[name].ndim for name in arrays}

    def path(name: str, block) -> Path:
        return chunk_file(store, name, block, seps[name], ranks[name])

    def check(chunk: int) -> ChunkCheck:
        block = grid.block_index(chunk)
        region = grid.region(chunk)
        entries, entry_problem = read_digests(store, block)
        unbound: list[str] = []

        def placed(name: str) -> str | None:
            """What is wrong with the place of a chunk file's bytes, or None."""
            p = path(name, block)
            try:
                data = p.read_bytes()
            except OSError as err:
                return f"unreadable ({_why(err)})"
            how = check_file(entries, file_key(store, p), data)
            if how == "moved":
                return (
                    "bytes of another place (its digest keyed by variable and chunk does "
                    "not match: a moved or copied chunk file)"
                )
            if how == "unbound":
                if required or entry_problem:
                    return entry_problem or "no digest binds it to its place"
                unbound.append(name)
            return None

        state, note = "no", ""
        if path("done", block).exists():
            try:
                d = _read_block(arrays["done"], region)
                why = placed("done")
                if why:
                    state, note = "unreadable", f"done: {why}"
                elif np.all(d == 1):
                    state = "yes"
                elif np.any(d != 0):
                    state, note = "unreadable", f"done: values {np.unique(d).tolist()}"
            except Exception as err:  # a damaged file: any decoding error
                state, note = "unreadable", f"done: unreadable ({_why(err)})"

        def placed_annotation(name: str) -> str | None:
            """An annotation's file: written as a unit by its swap, not by the chunk commit,
            so no digest binds it (its checksum and values are checked)."""
            why = placed(name)
            if name in unbound:
                unbound.remove(name)
            return None if why == "no digest binds it to its place" else why

        notes = []
        for name in optional:
            if not path(name, block).exists():
                continue
            why = _problem(name, block, region, placed_annotation)
            if why:
                notes.append((name, why))
        if state == "no" and not any(path(v, block).exists() for v in variables):
            return ChunkCheck(chunk, "no", annotations=notes)  # nothing written: not done
        problems: list[str] = []
        is_open = False
        for name in variables:
            if name == later and not path(name, block).is_file():
                is_open = True  # the later pass has not reached this chunk
                continue
            why = _problem(name, block, region, placed)
            if why == "open":
                is_open = True
            elif why:
                problems.append(f"{name}: {why}")
        return ChunkCheck(
            chunk,
            state,
            problems,
            checked=True,
            done_note=note,
            unfinished=is_open,
            annotations=notes,
            unbound=len(unbound),
        )

    def _problem(name: str, block, region, placed) -> str | None:
        """What is wrong with one chunk file ("open": the later variable's fill values)."""
        if not path(name, block).is_file():
            return "chunk file missing"
        try:
            values = _read_block(arrays[name], region)
        except Exception as err:
            return f"unreadable ({_why(err)})"
        why = placed(name) or _plausible(name, values, attrs[name], fills[name], t_end)
        if why:
            return why
        if name == later and np.any(values == fills[name]):
            return "open"
        return None

    n = threads or min(8, os.cpu_count() or 1)
    with ThreadPoolExecutor(max_workers=n) as pool:
        checks = list(pool.map(check, grid.chunk_ids()))
    return Verification(grid, checks, tuple(variables), list(meta.problems))


def _separator(arr) -> str:
    """The separator of an array's chunk keys, from its metadata (as ``key_separator``)."""
    enc = getattr(arr.metadata, "chunk_key_encoding", None)
    return str(getattr(enc, "separator", "/"))


def _why(err: BaseException) -> str:
    text = str(err).splitlines()[0] if str(err) else ""
    text = text.split(". Stored:")[0]  # zarr's checksum message goes on with raw bytes
    return f"{type(err).__name__}: {text[:120]}" if text else type(err).__name__


def describe(check: ChunkCheck, grid: Grid) -> str:
    """One line for one chunk: its number, its block of the grid, what is wrong."""
    where = " ".join(
        f"{d}[{s.start}:{s.stop}]" for d, s in zip(grid.dims, grid.region(check.chunk), strict=True)
    )
    if check.annotations and not check.damaged and not check.rebuilt:
        what = "; ".join(f"{n}: {why}" for n, why in check.annotations)
        return f"chunk {check.chunk} ({where}): annotation {what}; deleted by the repair"
    if check.rebuilt:
        what = check.done_note or "done block missing"
        return f"chunk {check.chunk} ({where}): {what}; the data prove it computed: done rebuilt"
    notes = [check.done_note] if check.done_note else []
    if check.proven and check.unfinished:
        notes.append("done is set but the later pass has not finished the chunk")
    return f"chunk {check.chunk} ({where}): " + "; ".join([*notes, *check.problems])


def apply_repair(
    store: str | Path,
    result: Verification,
    variables: tuple[str, ...],
    optional: tuple[str, ...] = (),
) -> None:
    """Make the store say what its data prove (call it holding the commit lock, new epoch).

    Damaged chunks: the ``done`` file first, then every data file of the chunk is deleted (a
    damaged file would make its whole variable unreadable), then its digest file; their
    annotations go too (they describe results that are computed again). Damaged annotation
    files alone: deleted.
    Rebuilt chunks: a ``done`` block of ones is written (staged and renamed, fsynced).
    """
    store = Path(store)
    grid = result.grid
    names = ("done", *variables, *optional)
    seps = {name: key_separator(store, name) for name in names}
    ranks = {name: array_rank(store, name) for name in names}
    for c in result.annotations:
        for name, _ in c.annotations:
            path = chunk_file(store, name, grid.block_index(c.chunk), seps[name], ranks[name])
            if path.is_file() or path.is_symlink():
                path.unlink()
                fsync_dir(path.parent)
    for c in result.damaged:
        block = grid.block_index(c.chunk)
        for name in names:
            path = chunk_file(store, name, block, seps[name], ranks[name])
            if path.is_file() or path.is_symlink():
                path.unlink()
                fsync_dir(path.parent)
            elif path.is_dir():  # not a chunk file at all
                shutil.rmtree(path)
        remove_digests(store, block)  # nothing of the chunk is left to bind
    for c in result.rebuilt:
        block = grid.block_index(c.chunk)
        ones = np.ones(grid.chunk_shape(c.chunk), np.uint8)
        staged = stage_chunk(store, block, grid.region(c.chunk), {"done": ones})
        try:
            install_staged(staged, last="done")
        finally:
            shutil.rmtree(staged.folder, ignore_errors=True)


def quick_check(store: str | Path, grid: Grid, done: np.ndarray, variables) -> list[int]:
    """Chunks whose ``done`` block says computed but lack a data chunk file (one stat per
    file, no reading): the cheap part of ``verify_store`` that `sweep status` runs."""
    store = Path(store)
    seps, ranks = {}, {}
    for name in variables:
        try:
            seps[name], ranks[name] = key_separator(store, name), array_rank(store, name)
        except (OSError, ValueError):  # a missing or damaged variable folder
            return [c for c, region in grid.iter_regions() if np.all(done[region] == 1)]
    bad = []
    for chunk, region in grid.iter_regions():
        if np.all(done[region] == 1):
            block = grid.block_index(chunk)
            files = (chunk_file(store, v, block, seps[v], ranks[v]) for v in variables)
            if not all(f.is_file() for f in files):
                bad.append(chunk)
    return bad
