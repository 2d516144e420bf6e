"""Annotations replaced as a whole: a new generation is written beside the old one and one
rename of the root ``zarr.json`` switches every reader from the old to the new.

An *annotation unit* is what one trust tool writes together: `sweep certify`'s ``certified``
and ``t_reach_shift``, or one `sweep refine` group with everything below it. Every reader of a
sweep store (``zarr.open_group``, ``xarray.open_zarr``, ``inspect_store``) takes the nodes of
a unit, their shapes, attributes and chunk key encodings from the root's consolidated
metadata (zarr trusts it and lists no folder), and reads chunk files at the keys it gives.
So a unit is replaced in four steps:

1. the new nodes are staged whole (metadata and chunks, fsynced) in the store's staging
   folder, each array with the other chunk key separator than its current one ("/" where
   it has ".", "." where it has "/" or is new), so no new chunk file takes an old one's name;
2. under the commit lock, while the writer's epoch owns the store, the new chunk files are
   renamed into the unit's folders beside the old ones (no reader looks at them), and the
   own ``zarr.json`` of a node the store does not have yet into its new folder;
3. the commit: a new root ``zarr.json``, whose consolidated metadata describes the new nodes,
   is renamed over the old one;
4. the unit is *settled*: each node's own ``zarr.json`` rewritten from the consolidated
   metadata, then every file and folder of the unit that the consolidated metadata does not
   name (the old chunk files, folders of nodes it does not list) removed.

A kill before 3 leaves the old unit, from 3 on the new one; what is left beside it is
invisible to readers. ``settle_annotations`` is step 4 for every unit of a store: the next
annotation writer, `sweep run` and `sweep repair` run it under the commit lock.
"""

from __future__ import annotations

import json
import os
import uuid
from collections.abc import Iterable, Sequence
from pathlib import Path

from .fencing import (
    STAGING_NAME,
    StoreFenced,
    commit_lock,
    fsync_dir,
    fsync_file,
    makedirs_durable,
    read_epoch,
)
from .files import remove_path
from .layout import ANNOTATIONS

#: the consolidated metadata a group's entry carries (zarr writes it so for every subgroup)
_EMPTY = {"kind": "inline", "must_understand": False, "metadata": {}}


def _inside(key: str, names: Iterable[str]) -> bool:
    return any(key == n or key.startswith(n + "/") for n in names)


def root_metadata(store: str | Path) -> dict | None:
    """The root ``zarr.json`` of a store, or None when it cannot be read or has no
    consolidated metadata (then nothing here touches the store)."""
    try:
        root = json.loads((Path(store) / "zarr.json").read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(root, dict) or not isinstance(
        (root.get("consolidated_metadata") or {}).get("metadata"), dict
    ):
        return None
    return root


def _separator(meta: dict) -> str:
    enc = meta.get("chunk_key_encoding") or {}
    return (enc.get("configuration") or {}).get("separator", "/")


def new_separators(store: str | Path, keys: Iterable[str]) -> dict[str, str]:
    """new_separators(store, keys) -> {array key: the chunk key separator its next
    generation takes}: the other one than its current one, "." for an array the store does
    not have."""
    root = root_metadata(store)
    members = root["consolidated_metadata"]["metadata"] if root else {}
    out = {}
    for key in keys:
        meta = members.get(key)
        now = _separator(meta) if meta and meta.get("node_type") == "array" else "/"
        out[key] = "/" if now == "." else "."
    return out


def _staged_tree(staged: Path, names: Sequence[str]) -> dict[str, dict]:
    """{key: node metadata} of every node staged under ``staged`` at the paths ``names``."""
    out: dict[str, dict] = {}

    def walk(key: str) -> None:
        meta = json.loads((staged / key / "zarr.json").read_text())
        out[key] = meta
        if meta.get("node_type") == "group":
            for child in sorted((staged / key).iterdir()):
                if child.is_dir() and (child / "zarr.json").is_file():
                    walk(f"{key}/{child.name}")

    for name in names:
        walk(name)
    return out


def _entry(meta: dict) -> dict:
    """A node's entry in the root's consolidated metadata."""
    if meta.get("node_type") == "group":
        return {**meta, "consolidated_metadata": dict(_EMPTY)}
    return dict(meta)


def _own(entry: dict) -> dict:
    """A node's own ``zarr.json`` from its consolidated entry."""
    return {k: v for k, v in entry.items() if k != "consolidated_metadata"}


def _replaced(members: dict, names: Sequence[str], new: dict[str, dict]) -> dict:
    """The consolidated metadata with the unit ``names`` replaced by ``new`` (other entries in
    their order; missing parent groups of nested names added)."""
    out = {}
    for key, meta in members.items():
        if not _inside(key, names):
            out[key] = meta
        elif key in new:
            out[key] = _entry(new[key])
    for name in names:
        parts = name.split("/")
        for k in range(1, len(parts)):
            parent = "/".join(parts[:k])
            if parent not in out:
                out[parent] = {"zarr_format": 3, "node_type": "group", "attributes": {},
                               "consolidated_metadata": dict(_EMPTY)}  # fmt: skip
    for key in sorted(new, key=lambda k: k.count("/")):
        if key not in out:
            out[key] = _entry(new[key])
    return out


def _write_json(path: Path, data: dict, tmp: Path) -> None:
    """Write ``data`` to ``path`` atomically and durably through ``tmp`` (same file system)."""
    tmp.write_text(json.dumps(data, indent=2))
    fsync_file(tmp)
    os.replace(tmp, path)
    fsync_dir(path.parent)


def _chunk_files(folder: Path) -> list[Path]:
    """Every file below a staged array's folder but its ``zarr.json``."""
    return sorted(
        Path(d, f) for d, _, files in os.walk(folder) for f in files
        if Path(d, f) != folder / "zarr.json"
    )  # fmt: skip


def install_annotations(
    store: str | Path, staged: str | Path, names: Sequence[str], epoch: str
) -> None:
    """install_annotations(store, staged, names, epoch) -> None: the unit ``names`` (nodes
    staged under ``staged`` at their store paths, arrays with ``new_separators``' chunk keys)
    swapped in for the store's, steps 2-4 of the module doc, under the commit lock.

    ``staged`` must be inside the store (same file system). Call it holding the store's lock.

    Raises
    ------
    StoreFenced
        ``epoch`` no longer owns the store: nothing is changed.
    RuntimeError
        The store's root metadata cannot be read.
    """
    store, staged = Path(store), Path(staged)
    new = _staged_tree(staged, names)
    tops = tuple(dict.fromkeys(n.split("/")[0] for n in names))
    with commit_lock(store, create=False) as fd:
        current = read_epoch(fd)
        if current != epoch:
            raise StoreFenced(
                f"store {str(store)!r} now belongs to another run (epoch {current[:8] or '-'}, "
                f"this writer's {epoch[:8]}); nothing written"
            )
        settle_annotations(store, tops)  # no file of a killed writer is taken for a new one
        root = root_metadata(store)
        if root is None:
            raise RuntimeError(f"store {str(store)!r}: its root zarr.json cannot be read")
        members = root["consolidated_metadata"]["metadata"]
        for key, meta in new.items():
            if key in members and meta.get("node_type") == "array":
                if _separator(meta) == _separator(members[key]):
                    raise RuntimeError(f"{key}: staged with the chunk keys of the store's own "
                                       "(take new_separators)")  # fmt: skip
        touched: list[Path] = []
        for key, meta in new.items():
            makedirs_durable(store / key)
            if key not in members:  # a new node: its own metadata too (no reader lists it)
                os.replace(staged / key / "zarr.json", store / key / "zarr.json")
                touched.append(store / key)
            if meta.get("node_type") == "array":
                for src in _chunk_files(staged / key):
                    dst = store / key / src.relative_to(staged / key)
                    makedirs_durable(dst.parent)
                    os.replace(src, dst)
                    touched.append(dst.parent)
        for d in dict.fromkeys(touched):
            fsync_dir(d)
        root["consolidated_metadata"]["metadata"] = _replaced(members, names, new)
        _write_json(store / "zarr.json", root, staged / f".root-{uuid.uuid4().hex}.json")
        settle_annotations(store, tops)


def _blocks(meta: dict) -> tuple[int, ...]:
    """The number of chunks along each dimension of an array (from its metadata)."""
    shape = meta.get("shape") or ()
    chunks = ((meta.get("chunk_grid") or {}).get("configuration") or {}).get("chunk_shape")
    if not chunks or len(chunks) != len(shape):
        return tuple(shape)  # no regular grid: a block index never exceeds the shape
    return tuple(-(-int(n) // max(int(c), 1)) for n, c in zip(shape, chunks, strict=True))


def _is_key(parts: Sequence[str], blocks: tuple[int, ...]) -> bool:
    """Whether ``parts`` ("c", indices...) name a chunk of an array with ``blocks`` chunks."""
    return (
        len(parts) == len(blocks) + 1
        and parts[0] == "c"
        and all(p.isdigit() and int(p) < n for p, n in zip(parts[1:], blocks, strict=True))
    )


class _Settle:
    """Step 4 over some units: what to do (``actions``), done unless ``dry_run``."""

    def __init__(self, store: Path, members: dict, dry_run: bool):
        self.store, self.members, self.dry_run = store, members, dry_run
        self.actions: list[str] = []
        self.dirs: set[Path] = set()  # folders whose entries changed: fsynced at the end

    def sync(self) -> None:
        """Make the removals durable: a chunk file of another generation that came back
        after a crash could be taken for a chunk of the next one."""
        for d in sorted(self.dirs, key=lambda p: -len(p.parts)):
            if d.is_dir():
                fsync_dir(d)

    def remove(self, path: Path) -> None:
        self.actions.append(f"remove {path.relative_to(self.store)}")
        if not self.dry_run:
            remove_path(path)
            self.dirs.add(path.parent)

    def own_metadata(self, key: str) -> None:
        want = _own(self.members[key])
        path = self.store / key / "zarr.json"
        try:
            same = json.dumps(json.loads(path.read_text()), sort_keys=True) == json.dumps(
                want, sort_keys=True
            )
        except (OSError, ValueError):
            same = False
        if not same:
            self.actions.append(f"write {key}/zarr.json")
            if not self.dry_run:
                _write_json(path, want, path.with_name(f".zarr.json.{uuid.uuid4().hex}"))

    def node(self, key: str) -> None:
        path = self.store / key
        if path.is_symlink() or not path.is_dir():
            return  # a missing node is damage, not a leftover
        meta = self.members[key]
        self.own_metadata(key)
        if meta.get("node_type") == "array":
            self.array(path, _separator(meta), _blocks(meta))
            return
        for child in sorted(path.iterdir()):
            if child.name == "zarr.json":
                continue
            sub = f"{key}/{child.name}"
            if sub in self.members and child.is_dir() and not child.is_symlink():
                self.node(sub)
            else:
                self.remove(child)

    def array(self, folder: Path, sep: str, blocks: tuple[int, ...]) -> None:
        """Remove every file of an array's folder that is not a chunk key of its encoding
        (``sep``) and grid (``blocks`` chunks per dimension)."""
        for d, dirs, files in os.walk(folder, topdown=False):
            for name in [*files, *(x for x in dirs if Path(d, x).is_symlink())]:
                p = Path(d, name)
                rel = p.relative_to(folder).parts
                if rel == ("zarr.json",):
                    continue
                parts = rel[0].split(".") if sep == "." and len(rel) == 1 else rel
                if p.is_symlink() or not _is_key(parts, blocks) or (sep == "." and len(rel) > 1):
                    self.remove(p)
            if not self.dry_run and Path(d) != folder:
                try:
                    os.rmdir(d)  # a folder emptied of another generation's chunks
                    self.dirs.add(Path(d).parent)
                except OSError:
                    pass


def settle_annotations(
    store: str | Path, names: Sequence[str] = ANNOTATIONS, *, dry_run: bool = False
) -> list[str]:
    """settle_annotations(store, names=ANNOTATIONS, dry_run=False) -> what was (with
    ``dry_run``: would be) done: step 4 of the module doc for the units ``names``; nothing for
    a unit the consolidated metadata lists but whose folder is gone (damage).

    Call it holding the commit lock (``dry_run``: any time, it only reads).
    """
    store = Path(store)
    root = root_metadata(store)
    if root is None:
        return []
    members = root["consolidated_metadata"]["metadata"]
    work = _Settle(store, members, dry_run)
    for name in names:
        top = store / name
        if name in members:
            work.node(name)
        elif top.is_symlink() or top.exists():
            if not any(_inside(k, [name]) for k in members):
                work.remove(top)  # a unit whose first write was killed before its commit
    work.sync()
    return work.actions


def annotation_leftovers(store: str | Path) -> list[str]:
    """annotation_leftovers(store) -> what a killed writer left (reads only): the entries of
    the staging folder, and what ``settle_annotations`` would do."""
    staging = Path(store) / STAGING_NAME
    left = [f"remove {STAGING_NAME}/{p.name}" for p in sorted(staging.iterdir())] if (
        staging.is_dir() and not staging.is_symlink()
    ) else []  # fmt: skip
    return left + settle_annotations(store, dry_run=True)
