"""Chunk digests: each chunk file bound to its place (``.sweep.manifest/c.0.1.2.json``).

One small JSON file per chunk holds, for each of its chunk files, the sha256 of the file's
key (its path in the store, ``t_reach/c.0.1.2.0.0``) and its bytes, and the previous digest
of that place as prior (``sweep.store.manifest``). The commit writes it first, under the
commit lock (``fencing.install_staged``). This module needs nothing of the store's others.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

MANIFEST_NAME = ".sweep.manifest"
#: the root attribute of a store whose every chunk and document the manifest binds
INTEGRITY_ATTR = "integrity"
INTEGRITY = "sha256 manifest of every chunk (keyed by its place) and document (.sweep.manifest)"


def canonical(value: Any) -> str:
    """Canonical JSON text (sorted keys, no spaces): equal documents give equal text."""
    return json.dumps(value, sort_keys=True, separators=(",", ":"), allow_nan=True)


def keyed_digest(key: str, data: bytes) -> str:
    """sha256 of a chunk file's key (its path in the store, '/'-separated) and its bytes."""
    h = hashlib.sha256(key.encode("utf-8"))
    h.update(b"\0")
    h.update(data)
    return h.hexdigest()


def block_key(block: tuple[int, ...]) -> str:
    """The name of a chunk's digest file: ``c.0.1.2`` (the grid block)."""
    return ".".join(["c", *(str(int(i)) for i in block)])


def digest_path(store: str | Path, block: tuple[int, ...]) -> Path:
    return Path(store, MANIFEST_NAME, f"{block_key(block)}.json")


def file_key(store: str | Path, path: str | Path) -> str:
    """The key of a file of the store: its path relative to the store, '/'-separated."""
    return Path(path).relative_to(store).as_posix()


def read_digests(store: str | Path, block: tuple[int, ...]) -> tuple[dict | None, str]:
    """(the chunk's digests {key: [digest, prior...]}, or None when it has no digest file;
    what is wrong with the file, or "")."""
    path = digest_path(store, block)
    try:
        text = path.read_bytes()
    except FileNotFoundError:
        return None, ""
    except OSError as err:
        return None, f"digest file unreadable ({type(err).__name__})"
    try:
        data = json.loads(text)
        files = data["files"]
        chunk = data["chunk"]
    except (ValueError, KeyError, TypeError):
        return None, "digest file unreadable (not the manifest's JSON)"
    if chunk != block_key(block):
        return None, f"digest file holds the digests of chunk {chunk}, not {block_key(block)}"
    if not isinstance(files, dict):
        return None, "digest file unreadable (no files)"
    return files, ""


def stage_digests(store: Path, block: tuple[int, ...], staged_files, folder: Path) -> Path:
    """Write the chunk's new digest file into the staging ``folder`` (fsynced) and return
    its path: the digest of each staged file (``staged_files``: {name: (staged, final)}),
    with, as prior, the digest of the file now at its place where that one was bound or
    unbound (not where it is damage), so either file matches while the commit renames; every
    other entry kept. Call it holding the commit lock."""
    old, _ = read_digests(store, block)
    files = dict(old or {})
    for src, dst in staged_files.values():
        key = file_key(store, dst)
        new = keyed_digest(key, Path(src).read_bytes())
        before = files.get(key)
        try:
            now = keyed_digest(key, Path(dst).read_bytes())
        except OSError:  # nothing there yet
            now = None
        keep = now is not None and now != new and (before is None or now in before)
        files[key] = [new, now] if keep else [new]
    out = folder / f"{block_key(block)}.json"
    body = {"chunk": block_key(block), "files": dict(sorted(files.items()))}
    with open(out, "w") as f:
        f.write(canonical(body))
        f.flush()
        os.fsync(f.fileno())
    return out


def check_file(entries: Mapping[str, list] | None, key: str, data: bytes) -> str:
    """What a chunk file's bytes are to its place: "bound" (this place's), "unbound" (no
    digest for the place) or "moved" (a digest this place's key and bytes do not give)."""
    if entries is None or key not in entries:
        return "unbound"
    return "bound" if keyed_digest(key, data) in entries[key] else "moved"


def bound_required(attrs: Mapping[str, Any]) -> bool:
    """The store was made with a manifest: every chunk file must be bound."""
    return attrs.get(INTEGRITY_ATTR) == INTEGRITY


def remove_digests(store: str | Path, block: tuple[int, ...]) -> None:
    """Delete a chunk's digest file (its files are deleted: nothing left to bind)."""
    digest_path(store, block).unlink(missing_ok=True)
