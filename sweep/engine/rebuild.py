"""Repairing a store's documents and coordinates (`sweep repair`, before its chunks).

``repair_metadata`` holds the store's lock and its commit lock, takes a new epoch and writes
back what ``sweep.store.manifest.check_metadata`` finds damaged:

- from the metadata manifest when it is sound: every document and coordinate chunk is its
  copy there, byte for byte (attributes and consolidated metadata as they were);
- else from a config (``--config CONFIG``, or the store's own config where its root is
  readable and its config attribute gives its config_sha256): the template of that config
  is written into a temporary sibling and every array document that is missing, unreadable
  or (in a store made with a manifest) different is taken from it, every coordinate whose
  values are not the config's grid, and the root attributes that follow from the config
  (``t_end``, ...); the provenance attributes a readable root holds are kept. A store made
  with a manifest gets a new one.

What it cannot rebuild (a damaged root with neither a sound manifest nor a config given;
documents still wrong afterwards) it names, and nothing is computed.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Any

import numpy as np

from ..config import LEGACY_CORE_DIMS, Config, ConfigError
from ..store import DONE, Grid, StoreLock, commit_lock, new_epoch, quiet_zarr

#: root attributes that record where a store came from, kept when the root is rebuilt
PROVENANCE = (
    "history", "command_line", "run_command", "software_version", "jax_version",
    "jaxlib_version", "git_commit", "git_modified",
)  # fmt: skip


def _load(path: Path) -> dict | None:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def _recorded_sha(store: Path, manifest: dict | None) -> str | None:
    if manifest is not None:
        return manifest["attributes"].get("config_sha256")
    root = _load(store / "zarr.json") or {}
    return (root.get("attributes") or {}).get("config_sha256")


def repair_metadata(store: str | Path, cfg: Config | None = None) -> list[str]:
    """repair_metadata(store, cfg=None) -> one line per document written (none when the
    documents are sound). See the module doc.

    Raises
    ------
    ConfigError
        ``cfg`` is not the store's config (its fingerprint is not the recorded
        config_sha256); the documents cannot be rebuilt without a config (naming
        --config); the store is in use.
    RuntimeError
        The store is read-only, or documents are still damaged afterwards (named).
    """
    from ..store import check_metadata, restore_metadata

    store = Path(store)
    with StoreLock(store) as lock, commit_lock(store) as fd:
        meta = check_metadata(store)
        sha = _recorded_sha(store, meta.manifest)
        if cfg is not None and sha is not None and cfg.fingerprint() != sha:
            raise ConfigError(
                f"--config: its config_sha256 is {cfg.fingerprint()[:16]}..., the store "
                f"records {str(sha)[:16]}...; give the config the store was made with"
            )
        if meta.clean:
            return []
        if lock.read_only or fd is None or not os.access(store, os.W_OK):
            raise RuntimeError(
                f"store {str(store)!r} is read-only and its metadata are damaged "
                f"({'; '.join(meta.problems[:3])}); make it writable to repair it"
            )
        new_epoch(fd)  # no task of an earlier run commits into the documents being written
        if meta.manifest is not None:
            lines = restore_metadata(store, meta.manifest)
        else:
            lines = rebuild_from_config(store, cfg or _own_config(store, meta.problems))
        after = check_metadata(store)
    if after.problems:
        raise RuntimeError(
            f"store {str(store)!r}: could not rebuild {'; '.join(after.problems[:3])}; "
            "nothing computed"
        )
    return lines


def _own_config(store: Path, problems: list[str]) -> Config:
    """The store's own config, where its root is readable and consistent."""
    from ..store import config_of

    root = _load(store / "zarr.json")
    cfg, why = config_of((root or {}).get("attributes") or {})
    if cfg is None:
        what = "; ".join(problems[:3])
        raise ConfigError(
            f"store {str(store)!r}: {what}; the manifest cannot restore it and "
            f"{why or 'the root document is unreadable'}: give the config the store was made "
            f"with, `sweep repair {store} --config CONFIG`"
        )
    return cfg


def _grid(store: Path, cfg: Config) -> Grid:
    """The store's grid: the config's coordinates, in the store's dimension order and chunks
    where a data variable's document says them, else the config's own layout."""
    docs = [_load(store / DONE / "zarr.json")]
    docs += [_load(p) for p in sorted(store.glob("*/zarr.json"))]
    arrays = [d for d in docs if d and d.get("node_type") == "array"]
    doc = next((d for d in arrays if len(d.get("dimension_names") or ()) > 1), None)
    coords = cfg.grid_coords()
    if doc is None:
        return Grid.from_config(cfg)
    dims = list(doc["dimension_names"])
    if set(dims[: len(coords)]) != set(coords):
        coords = cfg.grid_coords(core=LEGACY_CORE_DIMS)
    dims = dims[: len(coords)]
    chunks = tuple(doc["chunk_grid"]["configuration"]["chunk_shape"][: len(dims)])
    return Grid({d: coords[d] for d in dims}, chunks)


def rebuild_from_config(store: Path, cfg: Config) -> list[str]:
    """Rebuild the documents and coordinates of ``store`` from ``cfg`` (module doc); call it
    holding the commit lock with a new epoch. Returns one line per document written."""
    import zarr

    from ..store import (
        INTEGRITY_ATTR,
        MANIFEST_NAME,
        METADATA_FILE,
        atomic_write,
        bound_required,
        fsync_dir,
        fsync_file,
        fsync_tree,
        temp_sibling,
        write_metadata,
        write_template,
    )
    from .products import product_for
    from .records import Records
    from .status import product_of_store

    old_root = _load(store / "zarr.json")
    old_attrs: dict[str, Any] = dict((old_root or {}).get("attributes") or {})
    # made with a manifest: its root says so, or (unreadable) its metadata manifest or chunk
    # digests are there
    folder = store / MANIFEST_NAME
    bound = (folder / METADATA_FILE).exists() or bound_required(old_attrs)
    bound = bound or (old_root is None and any(folder.glob("c.*.json")))
    product = product_of_store(old_attrs) if old_attrs else product_for(cfg)
    layout = product.layout(cfg, Records.from_config(cfg))
    grid = _grid(store, cfg)
    tmp = temp_sibling(store)
    lines: list[str] = []
    try:
        write_template(tmp, cfg, grid, command=str(old_attrs.get("run_command", "")), layout=layout)
        new_root = _load(tmp / "zarr.json") or {}
        members = (new_root.get("consolidated_metadata") or {}).get("metadata") or {}
        for name, m in sorted(members.items()):
            if m.get("node_type") != "array":
                continue
            want = _load(tmp / name / "zarr.json")
            have = _load(store / name / "zarr.json")
            is_coord = list(m.get("dimension_names") or ()) == [name]
            wrong = have is None or (bound and have != want)
            if is_coord and not wrong:
                wrong = not _same_values(store, name, tmp)
            if not wrong:
                continue
            (store / name).mkdir(exist_ok=True)
            if is_coord:  # its chunks with it
                for p in (store / name).rglob("*"):
                    if p.is_file():
                        p.unlink()
                shutil.copytree(tmp / name, store / name, dirs_exist_ok=True)
            else:
                shutil.copyfile(tmp / name / "zarr.json", store / name / "zarr.json")
            fsync_tree(store / name)
            lines.append(f"{name}/zarr.json{' and its values' if is_coord else ''} rebuilt "
                         "from the config")  # fmt: skip
        attrs = dict(new_root.get("attributes") or {})
        for k, v in old_attrs.items():
            if k in PROVENANCE or k not in attrs:
                attrs[k] = v  # where it came from; what the trust tools added
        if not bound:  # an earlier version's store: its chunks stay unbound
            attrs.pop(INTEGRITY_ATTR, None)
        if attrs != old_attrs or old_root is None:
            bare = {"zarr_format": 3, "node_type": "group", "attributes": attrs}
            atomic_write(store / "zarr.json", lambda t: t.write_text(json.dumps(bare, indent=2)))
            lines.append("zarr.json (attributes) rebuilt from the config")
        with quiet_zarr():
            zarr.consolidate_metadata(str(store), zarr_format=3)
        fsync_file(store / "zarr.json")
        fsync_dir(store)
        if bound:
            write_metadata(store)
            lines.append(f"{MANIFEST_NAME}/{METADATA_FILE} written again")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return lines


def _same_values(store: Path, name: str, tmp: Path) -> bool:
    """The store's coordinate ``name`` decodes to the values of the config's template."""
    import zarr

    try:
        with quiet_zarr():
            have = np.asarray(zarr.open_array(str(store / name), mode="r")[...])
            want = np.asarray(zarr.open_array(str(tmp / name), mode="r")[...])
    except Exception:  # undecodable: not the config's values
        return False
    return have.shape == want.shape and have.dtype == want.dtype and np.array_equal(have, want)
