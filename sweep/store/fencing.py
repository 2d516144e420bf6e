"""Fenced, durable chunk commits: no task of a run whose lock is gone can write a chunk.

A store has two lock files (``sweep.store``): ``.sweep.lock``, held by one `sweep run` for its
whole life, and ``.sweep.epoch``, the *commit lock*, held for moments, whose content is the
*epoch*: a random token of the run that may commit chunks now.

- A run that has work takes a new epoch: holding the commit lock, it rewrites the token in place
  (never by replacing the file, so whoever waits on the lock reads the new token afterwards).
  Everything a run changes in the store besides chunk commits (clearing, a new template,
  repairs) happens in that same hold, after the new token.
- A task writes its chunk into a private staging folder (``.sweep.staging/``, on the store's
  file system), one zarr chunk file per variable, each fsynced. It then takes the commit lock
  and, only if the token is still its run's, renames the staged files into place (the data
  variables first, ``done`` last) and fsyncs every directory it touched before it renames
  ``done``. A task whose token is stale raises ``StoreFenced`` and leaves nothing.

So a task of a dead or replaced run either committed before the new run took its epoch (and
the new run then verifies, keeps or clears that chunk) or never commits at all: no chunk of a
run without the lock is ever visible, whatever the timing. A committed chunk is on disk
(fsync of files and directories) before its ``done`` block says so, and each file appears
whole or not at all (rename).
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
import shutil
import stat
import uuid
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..config import ConfigError

EPOCH_NAME = ".sweep.epoch"
STAGING_NAME = ".sweep.staging"
#: bytes of the token file read back (a token is 32 hex digits)
_TOKEN_BYTES = 64


class StoreFenced(RuntimeError):
    """The store's epoch is no longer this task's run: another run owns the store now."""


class UnsafeStore(ConfigError):
    """Something inside a store that the engine would delete or rename through is a symbolic
    link (or not a directory where one must be): refused, nothing followed."""


# -- nothing inside a store is followed through a link ----------------------------------------


def _kind(path: str | Path) -> str:
    """What ``path`` itself is, never following a final link: "absent", "link", "dir",
    "other"."""
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return "absent"
    if stat.S_ISLNK(st.st_mode):
        return "link"
    return "dir" if stat.S_ISDIR(st.st_mode) else "other"


def check_real_dirs(store: str | Path, path: str | Path) -> None:
    """Raise UnsafeStore unless every folder from ``store`` (excluded: the store path itself
    may be a link) down to ``path``'s parent is a real directory or absent."""
    store, path = Path(store), Path(path)
    rel = path.relative_to(store)
    d = store
    for part in rel.parts[:-1]:
        d = d / part
        kind = _kind(d)
        if kind == "absent":
            return
        if kind != "dir":
            what = "a symbolic link" if kind == "link" else "not a directory"
            raise UnsafeStore(
                f"store {str(store)!r}: {str(d.relative_to(store))!r} is {what}; the engine "
                "deletes and renames nothing through a link: make it a real folder of the store"
            )


def check_store_entries(store: str | Path) -> None:
    """Raise UnsafeStore if an entry at the top of ``store`` is a symbolic link (a variable
    folder, the lock files): a resume would delete or rename chunk files through it. The
    staging folder is exempt: ``clear_staging`` replaces a link there by removing the link."""
    store = Path(store)
    with os.scandir(store) as entries:
        links = [e for e in entries if e.name != STAGING_NAME and e.is_symlink()]
    if links:
        raise UnsafeStore(
            f"store {str(store)!r}: {links[0].name!r} is a symbolic link (to "
            f"{os.readlink(links[0].path)!r}); the engine deletes and renames nothing through "
            "a link: replace it with a real folder (copy its content) or use another store"
        )


def staging_root(store: str | Path) -> Path:
    """The store's staging folder, created if absent; UnsafeStore if it is a link or a file
    (a task then stages nothing: its files would land wherever the link points)."""
    root = Path(store) / STAGING_NAME
    try:
        os.mkdir(root)
    except FileExistsError:
        pass
    kind = _kind(root)
    if kind != "dir":
        what = "a symbolic link" if kind == "link" else "not a directory"
        raise UnsafeStore(
            f"store {str(store)!r}: {STAGING_NAME} is {what}; it must be a real directory "
            "of the store (the next `sweep run` of the store replaces it)"
        )
    return root


# -- durable file system operations -----------------------------------------------------------


def fsync_file(path: str | Path) -> None:
    """Flush one file's data and metadata to disk."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def fsync_dir(path: str | Path) -> None:
    """Flush a directory's entries (a rename or a new file in it) to disk."""
    fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(fd)
    except OSError as err:  # some file systems cannot fsync a directory: nothing to flush
        if err.errno not in (errno.EINVAL, errno.ENOTSUP, errno.EBADF):
            raise
    finally:
        os.close(fd)


def makedirs_durable(path: str | Path) -> None:
    """mkdir -p that fsyncs the parent of every directory it creates."""
    path = Path(path)
    missing = []
    p = path
    while not p.exists():
        missing.append(p)
        p = p.parent
    for d in reversed(missing):
        try:
            d.mkdir()
        except FileExistsError:  # another task made it a moment ago
            continue
        fsync_dir(d.parent)


def fsync_tree(root: str | Path) -> None:
    """fsync every file and directory under ``root`` (and ``root`` itself), deepest first."""
    root = Path(root)
    for dirpath, _, files in os.walk(root, topdown=False):
        for name in files:
            fsync_file(Path(dirpath) / name)
        fsync_dir(dirpath)


def update_root_attrs(store: str | Path, update: Mapping[str, object]) -> None:
    """Set root attributes of a store (its ``zarr.json``), durably and atomically: the new
    document is written beside it, fsynced and renamed over it (the rename replaces a link
    there, never its target). Call it holding the store's lock."""
    path = Path(store) / "zarr.json"
    meta = json.loads(path.read_text())
    meta["attributes"] = {**meta.get("attributes", {}), **update}
    tmp = path.with_name(f".zarr.json.{uuid.uuid4().hex[:12]}.partial")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC | os.O_NOFOLLOW, 0o644)
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(meta, f, indent=2)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    fsync_dir(path.parent)


# -- the commit lock and the epoch ------------------------------------------------------------


@contextmanager
def commit_lock(store: str | Path, *, create: bool = True) -> Iterator[int | None]:
    """Hold the store's commit lock (blocking ``flock`` on ``.sweep.epoch``); yields its fd.

    Yields None when the file neither exists nor can be created (a read-only store of an older
    version): nothing can commit there anyway.
    """
    path = Path(store) / EPOCH_NAME
    fd = None
    try:
        flags = os.O_RDWR | os.O_CLOEXEC | os.O_NOFOLLOW | (os.O_CREAT if create else 0)
        fd = os.open(path, flags, 0o644)
    except OSError as err:
        if err.errno == errno.ELOOP:
            raise UnsafeStore(
                f"store {str(store)!r}: {EPOCH_NAME} is a symbolic link; the commit lock must "
                "be a file of the store (remove the link: the next run creates it)"
            ) from None
        if err.errno not in (errno.EACCES, errno.EROFS, errno.EPERM, errno.ENOENT):
            raise
        try:  # read-only: flock works on a read-only descriptor too
            fd = os.open(path, os.O_RDONLY | os.O_CLOEXEC | os.O_NOFOLLOW)
        except FileNotFoundError:
            fd = None
    try:
        if fd is not None:
            fcntl.flock(fd, fcntl.LOCK_EX)
        yield fd
    finally:
        if fd is not None:
            fcntl.flock(fd, fcntl.LOCK_UN)
            os.close(fd)


def read_epoch(fd: int | None) -> str:
    """The token in the commit-lock file ('' when empty or absent)."""
    if fd is None:
        return ""
    return os.pread(fd, _TOKEN_BYTES, 0).decode("ascii", "replace").strip()


def new_epoch(fd: int) -> str:
    """Write a fresh token into the commit-lock file, in place, durably; returns it.

    Call it holding ``commit_lock``: every task of an older run that commits afterwards reads
    the new token and is fenced. A crash half-way leaves a token no run holds (fencing all).
    """
    token = uuid.uuid4().hex
    os.ftruncate(fd, 0)
    os.pwrite(fd, f"{token}\n".encode("ascii"), 0)
    os.fsync(fd)
    return token


def write_epoch_file(path: str | Path, token: str) -> None:
    """Create the commit-lock file of a new store (before it is renamed into place)."""
    flags = os.O_RDWR | os.O_CREAT | os.O_CLOEXEC | os.O_NOFOLLOW
    fd = os.open(Path(path) / EPOCH_NAME, flags, 0o644)
    try:
        os.pwrite(fd, f"{token}\n".encode("ascii"), 0)
        os.fsync(fd)
    finally:
        os.close(fd)


# -- staging and committing one chunk ---------------------------------------------------------


@dataclass(frozen=True)
class StagedChunk:
    """The staged files of one chunk: ``files`` maps each variable to (staged, final) paths;
    ``block``: the chunk's grid block, whose digests the commit writes (``manifest``)."""

    folder: Path
    files: dict[str, tuple[Path, Path]]
    block: tuple[int, ...] | None = None


def key_separator(store: str | Path, name: str) -> str:
    """The separator of variable ``name``'s chunk keys ("." for stores written since chunk
    files are flat, "/" for earlier ones), from its array metadata."""
    meta = json.loads((Path(store) / name / "zarr.json").read_text())
    enc = meta.get("chunk_key_encoding") or {}
    return (enc.get("configuration") or {}).get("separator", "/")


def array_rank(store: str | Path, name: str) -> int:
    """The number of dimensions of variable ``name``, from its array metadata (more than the
    grid's for a variable with trailing dimensions held whole in every chunk: ``sample``)."""
    meta = json.loads((Path(store) / name / "zarr.json").read_text())
    return len(meta.get("shape", ()))


def full_block(block: tuple[int, ...], rank: int | None) -> tuple[int, ...]:
    """``block`` of the grid extended with index 0 over an array's trailing dimensions
    (held whole in one chunk); ``rank`` None or the grid's: ``block`` itself."""
    if rank is None or rank <= len(block):
        return tuple(block)
    return (*block, *(0,) * (rank - len(block)))


def chunk_file(
    store: str | Path,
    name: str,
    block: tuple[int, ...],
    separator: str | None = None,
    rank: int | None = None,
) -> Path:
    """Path of the zarr chunk file of variable ``name`` at block coordinates ``block``
    (zarr v3 default chunk key encoding: "c" + separator + indices joined by it); ``rank``:
    the variable's number of dimensions when it has trailing ones (``full_block``)."""
    sep = separator or key_separator(store, name)
    key = sep.join(["c", *(str(i) for i in full_block(block, rank))])
    return Path(store, name, *key.split("/"))


def stage_chunk(
    store: str | Path,
    block: tuple[int, ...],
    region: tuple[slice, ...],
    values: Mapping[str, np.ndarray],
    *,
    check=None,
) -> StagedChunk:
    """Write one chunk of every variable in ``values`` into a new staging folder.

    The folder holds a copy of each variable's array metadata, so zarr encodes the chunk
    exactly as the store's array would (codecs, fill value, key); empty chunks are written
    too (every committed chunk has a file per variable). ``check(region, chunks, shape,
    name)`` validates the region against each array first. Every staged file is fsynced.
    The staging folder must be a real directory of the store (``staging_root``).
    """
    import zarr

    store = Path(store)
    folder = staging_root(store) / f"{uuid.uuid4().hex}"
    files: dict[str, tuple[Path, Path]] = {}
    try:
        folder.mkdir()
        for name, value in values.items():
            meta = store / name / "zarr.json"
            (folder / name).mkdir(parents=True)
            shutil.copyfile(meta, folder / name / "zarr.json")
            with zarr.config.set({"array.write_empty_chunks": True}):
                arr = zarr.open_array(str(folder / name), mode="r+", zarr_format=3)
                # trailing dimensions beyond the grid's (a per-sample variable) are whole
                r = (*region, *(slice(0, n) for n in arr.shape[len(region) :]))
                if check is not None:
                    check(r, tuple(arr.chunks), tuple(arr.shape), name)
                arr[r] = value
            key = arr.metadata.encode_chunk_key(full_block(block, arr.ndim)).split("/")
            staged = Path(folder, name, *key)
            if not staged.is_file():
                raise RuntimeError(f"staging {name}: zarr wrote no chunk file at {staged}")
            fsync_file(staged)
            files[name] = (staged, Path(store, name, *key))
    except BaseException:
        shutil.rmtree(folder, ignore_errors=True)
        raise
    return StagedChunk(folder, files, tuple(block))


def install_staged(staged: StagedChunk, *, last: str) -> None:
    """Rename the staged files into place: every file but ``last`` (the ``done`` variable),
    fsync of their directories, then ``last`` and its directory. The caller holds the commit
    lock and has checked the epoch (``commit_staged``). UnsafeStore, renaming nothing, when a
    folder on the way is a symbolic link (``check_real_dirs``).

    Before any of them, the chunk's digest file (``digests``: each file's digest keyed by its
    place, the one of the file it replaces kept as prior) is renamed into place, so every file
    the chunk holds at any moment matches a digest of its place; its folder is fsynced with
    the others before ``last`` (a power cut that loses the digest file and keeps a data file
    leaves that chunk unproven: computed again, never taken as proven)."""
    order = [n for n in staged.files if n != last] + ([last] if last in staged.files else [])
    store = staged.folder.parent.parent  # STORE/.sweep.staging/FOLDER
    for name in order:  # nothing renamed through a linked variable folder
        check_real_dirs(store, staged.files[name][1])
    dirs: list[Path] = []
    if staged.block is not None:
        dirs.append(_install_digests(staged))
    for name in order:
        src, dst = staged.files[name]
        if name == last:
            for d in dict.fromkeys(dirs):
                fsync_dir(d)
        makedirs_durable(dst.parent)
        os.replace(src, dst)
        dirs.append(dst.parent)
    fsync_dir(dirs[-1])


def _install_digests(staged: StagedChunk) -> Path:
    """The chunk's new digest file into ``.sweep.manifest/`` (digests.stage_digests);
    returns that folder (fsynced by the caller)."""
    from .digests import MANIFEST_NAME, stage_digests

    store = staged.folder.parent.parent
    src = stage_digests(store, staged.block or (), staged.files, staged.folder)
    makedirs_durable(store / MANIFEST_NAME)
    os.replace(src, store / MANIFEST_NAME / src.name)
    return store / MANIFEST_NAME


def commit_staged(store: str | Path, staged: StagedChunk, epoch: str, *, last: str) -> None:
    """Under the commit lock: if ``epoch`` still owns the store, ``install_staged``; else
    raise StoreFenced, renaming nothing."""
    with commit_lock(store, create=False) as fd:
        current = read_epoch(fd)
        if current != epoch:
            raise StoreFenced(
                f"store {str(store)!r} now belongs to another run (epoch {current[:8] or '-'}, "
                f"this task's {epoch[:8]}); its chunk is discarded"
            )
        install_staged(staged, last=last)


def write_chunk_fenced(
    store: str | Path,
    block: tuple[int, ...],
    region: tuple[slice, ...],
    values: Mapping[str, np.ndarray],
    epoch: str,
    *,
    last: str = "done",
    check=None,
) -> None:
    """Stage then commit one chunk (``values`` must include ``last``); see the module doc."""
    staged = stage_chunk(store, block, region, values, check=check)
    try:
        commit_staged(store, staged, epoch, last=last)
    finally:
        shutil.rmtree(staged.folder, ignore_errors=True)


def clear_staging(store: str | Path) -> int:
    """Remove every staging folder (call it holding the commit lock with a new epoch: what is
    left there belongs to tasks that can no longer commit). Returns how many were removed.

    Nothing is followed through a link: a staging folder that is a symbolic link (or a file)
    is removed itself, its target untouched, and the next task creates a real one; a link
    inside it is unlinked, never descended into."""
    store = Path(store)
    root = store / STAGING_NAME
    kind = _kind(root)
    if kind == "absent":
        return 0
    if kind != "dir":
        os.unlink(root)
        fsync_dir(store)
        return 1
    n = 0
    with os.scandir(root) as entries:
        for entry in list(entries):
            if entry.is_dir(follow_symlinks=False):
                shutil.rmtree(entry.path, ignore_errors=True)  # never follows a link inside
            else:
                try:
                    os.unlink(entry.path)
                except FileNotFoundError:
                    pass
            n += 1
    return n
