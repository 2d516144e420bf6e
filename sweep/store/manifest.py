"""The manifest: what binds a store's bytes to their place (``.sweep.manifest/``).

Two kinds of record, both written under the commit lock:

- *Chunk digests*, one small JSON file per chunk (``.sweep.manifest/c.0.1.2.json``): for each
  chunk file of the chunk, the sha256 of its key (``t_reach/c.0.1.2.0.0``) and its bytes. A
  commit writes it first (``sweep.store.digests``: the digest of the file it replaces kept as
  prior), then the data files, then ``done``, so a file is accepted when it matches a digest
  of its own place (the new one, or the one of the file the last commit replaced): a chunk
  file copied over another chunk of the same variable, or over the same chunk of another
  variable, fails. The file records its own chunk key: copied to another chunk, it fails.
- *Metadata*, ``.sweep.manifest/metadata.json``, written with the template: the root
  attributes, every array's ``zarr.json`` and its consolidated entry, and every coordinate
  chunk file (sha256 and a copy), sealed by the sha256 of the whole. Verify compares them
  with the store; repair writes the copies back (exact). ``add_variables`` updates it.

A store of an earlier version has no manifest (root attribute ``integrity`` absent): its
chunks are *unbound*, checked by their CRC32C only, and reported so; chunks committed since
are bound. A store made since carries ``integrity``: there an unbound chunk file is damage.
"""

from __future__ import annotations

import base64
import hashlib
import json
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..config import ConfigError
from .digests import MANIFEST_NAME, bound_required, canonical, file_key
from .layout import ANNOTATIONS

METADATA_FILE = "metadata.json"
#: the manifest's format
FORMAT = 1


# -- metadata ----------------------------------------------------------------------------------


def _load(path: Path) -> dict:
    data = json.loads(path.read_text())
    if not isinstance(data, dict):
        raise ValueError("not a JSON object")
    return data


def _seal(body: dict) -> str:
    return hashlib.sha256(canonical(body).encode()).hexdigest()


def coordinate_names(members: Mapping[str, Any]) -> list[str]:
    """The coordinate arrays among consolidated members: one dimension named like the array."""
    return sorted(
        k for k, m in members.items() if list((m or {}).get("dimension_names") or ()) == [k]
    )


def protected(name: str) -> bool:
    """A root member the manifest binds: an array of the root, not a group's and not an
    annotation's (certify and refine replace those as one unit, ``sweep.store.swap``, and
    verify checks their files by their checksums and values)."""
    return "/" not in name and name not in ANNOTATIONS


def build_metadata(store: str | Path) -> dict:
    """The metadata manifest of a store as it is now (sealed): root attributes, every root
    array's zarr.json and consolidated entry, every coordinate chunk file."""
    store = Path(store)
    root = _load(store / "zarr.json")
    members = (root.get("consolidated_metadata") or {}).get("metadata") or {}
    names = sorted(k for k, m in members.items() if protected(k) and m.get("node_type") == "array")
    files: dict[str, dict[str, str]] = {}
    for c in coordinate_names({k: members[k] for k in names}):
        for p in sorted((store / c).rglob("*")):
            if p.is_file() and p.name != "zarr.json":
                data = p.read_bytes()
                files[file_key(store, p)] = {
                    "sha256": hashlib.sha256(data).hexdigest(),
                    "data": base64.b64encode(data).decode("ascii"),
                }
    body = {
        "format": FORMAT,
        "attributes": root.get("attributes") or {},
        "members": {k: members[k] for k in names},
        "arrays": {k: _load(store / k / "zarr.json") for k in names},
        "files": files,
    }
    return {**body, "sha256": _seal(body)}


def write_metadata(store: str | Path) -> None:
    """Write (or replace) the metadata manifest of the store as it is now, durably."""
    from .fencing import fsync_dir, makedirs_durable

    store = Path(store)
    folder = store / MANIFEST_NAME
    makedirs_durable(folder)
    body = build_metadata(store)
    tmp = folder / f".{METADATA_FILE}.tmp-{os.getpid()}"
    with open(tmp, "w") as f:
        f.write(json.dumps(body, sort_keys=True, indent=1))
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, folder / METADATA_FILE)
    fsync_dir(folder)


def refresh_metadata(store: str | Path) -> None:
    """After a change of the root attributes (a run's numerical environment): the metadata
    manifest written again from the store as it is now, where the store has one. Call it
    holding the commit lock."""
    if Path(store, MANIFEST_NAME, METADATA_FILE).exists():
        write_metadata(store)


def read_metadata(store: str | Path) -> tuple[dict | None, str]:
    """(the sealed metadata manifest, or None; what is wrong with it, or "" — "absent" when
    there is none)."""
    path = Path(store, MANIFEST_NAME, METADATA_FILE)
    try:
        data = _load(path)
    except FileNotFoundError:
        return None, "absent"
    except (OSError, ValueError) as err:
        return None, f"{MANIFEST_NAME}/{METADATA_FILE} unreadable ({type(err).__name__})"
    seal = data.pop("sha256", None)
    if seal != _seal(data) or data.get("format") != FORMAT:
        return None, f"{MANIFEST_NAME}/{METADATA_FILE} damaged (its sha256 does not match)"
    return data, ""


def differences(have: Any, want: Any, prefix: str = "") -> list[str]:
    """Where two JSON documents differ: 'key.path: HAVE (manifest: WANT)'; a ``config``
    attribute (TOML text) by the keys of the two configs."""
    if prefix == "config." and isinstance(have, str) and isinstance(want, str):
        import tomllib

        try:
            return differences(tomllib.loads(have), tomllib.loads(want), prefix)
        except tomllib.TOMLDecodeError:
            pass
    if isinstance(have, dict) and isinstance(want, dict):
        out = []
        for k in sorted(set(have) | set(want), key=str):
            if k not in have:
                out.append(f"{prefix}{k}: missing")
            elif k not in want:
                out.append(f"{prefix}{k}: not in the manifest")
            else:
                out += differences(have[k], want[k], f"{prefix}{k}.")
        return out
    if isinstance(have, list) and isinstance(want, list) and len(have) == len(want):
        out = []
        for i, (a, b) in enumerate(zip(have, want, strict=True)):
            out += differences(a, b, f"{prefix}{i}.")
        return out
    if canonical(have) == canonical(want):
        return []
    a, b = _short(have), _short(want)
    return [f"{prefix.rstrip('.')}: {a} (manifest: {b})"]


def _short(value: Any) -> str:
    text = canonical(value)
    return text if len(text) <= 60 else text[:57] + "..."


class StoreDamaged(ConfigError):
    """The store's documents or coordinates are damaged: `sweep repair` restores them."""


@dataclass
class MetadataCheck:
    """What is wrong with a store's documents and coordinates (``problems``: one line each;
    empty: sound); ``manifest``: the sealed metadata manifest where it is sound."""

    store: Path
    problems: list[str] = field(default_factory=list)
    manifest: dict | None = None
    manifest_problem: str = ""

    @property
    def clean(self) -> bool:
        return not self.problems

    def require(self) -> None:
        """StoreDamaged naming the damage, unless the documents are sound."""
        if self.problems:
            more = len(self.problems) - 3
            raise StoreDamaged(
                f"store {str(self.store)!r}: its metadata are damaged ("
                + "; ".join(self.problems[:3])
                + (f"; and {more} more" if more > 0 else "")
                + f"); `sweep repair {self.store}` restores them, then verifies every chunk"
            )


def check_metadata(store: str | Path) -> MetadataCheck:
    """check_metadata(store) -> MetadataCheck (reads, never writes): the root document, its
    consolidated metadata, every array's zarr.json and every coordinate chunk against the
    manifest; the ``config`` attribute against ``config_sha256``; without a manifest (an
    earlier version's store) the arrays' documents are still required to exist and parse."""
    store = Path(store)
    out = MetadataCheck(store)
    manifest, why = read_metadata(store)
    out.manifest, out.manifest_problem = manifest, why
    try:
        root = _load(store / "zarr.json")
        attrs = root.get("attributes") or {}
        members = (root.get("consolidated_metadata") or {}).get("metadata") or {}
    except FileNotFoundError:
        root, attrs, members = None, {}, {}
        out.problems.append("zarr.json: missing")
    except (OSError, ValueError) as err:
        root, attrs, members = None, {}, {}
        out.problems.append(f"zarr.json: unreadable ({type(err).__name__}: {str(err)[:80]})")
    if why and why != "absent":
        out.problems.append(why)
    elif why == "absent" and (root is None or bound_required(attrs)):
        out.problems.append(f"{MANIFEST_NAME}/{METADATA_FILE}: missing")
    if root is not None:
        problem = config_problem(attrs)
        if problem:
            out.problems.append(f"zarr.json: {problem}")
        out.problems += coordinate_problems(store, attrs, members)
    if manifest is None:
        for name, meta in sorted(members.items()):
            if protected(name) and (meta or {}).get("node_type") == "array":
                out.problems += _array_doc(store, name, None)
        return out
    if root is not None:
        out.problems += [f"zarr.json: attribute {d}" for d in
                         differences(attrs, manifest["attributes"])]  # fmt: skip
        for name, want in manifest["members"].items():
            have = members.get(name)
            if have is None:
                out.problems.append(f"zarr.json: consolidated metadata of {name} missing")
            else:
                diff = differences(have, want)
                if diff:
                    out.problems.append(
                        f"zarr.json: consolidated metadata of {name}: {'; '.join(diff[:3])}"
                    )
    for name, want in manifest["arrays"].items():
        out.problems += _array_doc(store, name, want)
    for key, rec in manifest["files"].items():
        try:
            data = (store / key).read_bytes()
        except FileNotFoundError:
            out.problems.append(f"{key}: coordinate chunk missing")
            continue
        if hashlib.sha256(data).hexdigest() != rec["sha256"]:
            out.problems.append(f"{key}: coordinate chunk differs from the manifest (sha256)")
    return out


def coordinate_problems(store: Path, attrs: Mapping[str, Any], members: Mapping) -> list[str]:
    """The grid coordinates whose values are not those of the store's config (none when the
    config attribute is not sound: that is reported on its own)."""
    import numpy as np
    import zarr

    from ..config import LEGACY_CORE_DIMS
    from .files import quiet_zarr

    cfg, _ = config_of(attrs)
    if cfg is None:
        return []
    names = [k for k in coordinate_names(members) if protected(k)]
    want: dict[str, Any] = {}
    for core in (None, LEGACY_CORE_DIMS):
        try:
            want = cfg.grid_coords() if core is None else cfg.grid_coords(core=core)
        except ConfigError:
            continue
        if set(want) <= set(names):
            break
    out = []
    for name in (n for n in names if n in want):
        try:
            with quiet_zarr():
                have = np.asarray(zarr.open_array(str(store / name), mode="r")[...])
        except Exception as err:  # a damaged document or chunk: any decoding error
            out.append(f"{name}: coordinate unreadable ({type(err).__name__})")
            continue
        if have.shape != want[name].shape or not np.array_equal(have, want[name]):
            out.append(f"{name}: coordinate values are not the config's grid")
    return out


def _array_doc(store: Path, name: str, want: dict | None) -> list[str]:
    path = store / name / "zarr.json"
    if not (store / name).is_dir():
        return [f"{name}/: variable folder missing"]
    try:
        have = _load(path)
    except FileNotFoundError:
        return [f"{name}/zarr.json: missing"]
    except (OSError, ValueError) as err:
        return [f"{name}/zarr.json: unreadable ({type(err).__name__})"]
    if want is None:
        return []
    diff = differences(have, want)
    return [f"{name}/zarr.json: {'; '.join(diff[:3])}"] if diff else []


def config_of(attrs: Mapping[str, Any]):
    """(the Config a store's ``config`` attribute holds when its fingerprint is the store's
    ``config_sha256``, else None; why not, or "" — also "" with no config_sha256: not a
    sweep store)."""
    import tomllib

    from ..config import ConfigError, config_from_dict

    sha = attrs.get("config_sha256")
    if sha is None:
        return None, ""
    try:
        cfg = config_from_dict(tomllib.loads(str(attrs.get("config", ""))))
    except (ConfigError, tomllib.TOMLDecodeError, TypeError) as err:
        return None, f"the config attribute does not load ({str(err).splitlines()[0][:120]})"
    got = cfg.fingerprint()
    if got != sha:
        return None, (
            f"the config attribute gives config_sha256 {got[:16]}..., the store records "
            f"{str(sha)[:16]}... (the config attribute was changed)"
        )
    return cfg, ""


def config_problem(attrs: Mapping[str, Any], store: str | Path | None = None) -> str:
    """Why a store's ``config`` attribute is not the config its ``config_sha256`` names
    (with ``store``: where it differs from the manifest's copy), and which attributes
    disagree with that config ("" when none)."""
    cfg, why = config_of(attrs)
    if why and store is not None:
        manifest, _ = read_metadata(store)
        if manifest is not None:
            diff = differences(attrs, manifest["attributes"])
            if diff:
                why += f"; differs from the manifest's copy in {'; '.join(diff[:3])}"
    if why or cfg is None:
        return why
    wrong = [
        f"{k} = {attrs.get(k)!r} (the config: {v!r})"
        for k, v in config_attrs(cfg).items()
        if k in attrs and canonical(attrs.get(k)) != canonical(v)
    ]
    return f"attributes disagree with the config: {', '.join(wrong)}" if wrong else ""


def config_attrs(cfg) -> dict[str, Any]:
    """The root attributes the engine reads back to judge a store's data, and that follow
    from its config alone: ``t_end`` (the bound of ``t_stop``). The manifest binds every
    other attribute of a store made since."""
    return {"t_end": cfg.integrator.t_end}


def restore_metadata(store: str | Path, manifest: Mapping[str, Any]) -> list[str]:
    """Write the manifest's copies back where the store differs: every array's zarr.json
    (its folder made again where it was deleted), every coordinate chunk, the root
    attributes and the consolidated metadata (the root's members rebuilt from the files,
    those the manifest binds from its copies). Call it holding the commit lock. Returns one
    line per document written."""
    import zarr

    from .fencing import fsync_dir, fsync_file, makedirs_durable
    from .files import quiet_zarr

    store = Path(store)
    lines: list[str] = []

    def put(path: Path, data: bytes) -> None:
        makedirs_durable(path.parent)
        tmp = path.with_name(f".{path.name}.restore-{os.getpid()}")
        tmp.write_bytes(data)
        fsync_file(tmp)
        os.replace(tmp, path)
        fsync_dir(path.parent)

    for name, want in manifest["arrays"].items():
        if _array_doc(store, name, want):
            put(store / name / "zarr.json", json.dumps(want, indent=2).encode())
            lines.append(f"{name}/zarr.json restored from the manifest")
    for key, rec in manifest["files"].items():
        path = store / key
        data = base64.b64decode(rec["data"])
        if not path.is_file() or hashlib.sha256(path.read_bytes()).hexdigest() != rec["sha256"]:
            put(path, data)
            lines.append(f"{key} restored from the manifest")
    try:
        root = _load(store / "zarr.json")
        members = (root.get("consolidated_metadata") or {}).get("metadata") or {}
        attrs = root.get("attributes") or {}
    except (OSError, ValueError):
        root, members, attrs = None, {}, {}
    want_members = manifest["members"]
    if (
        root is None
        or differences(attrs, manifest["attributes"])
        or any(differences(members.get(k), v) for k, v in want_members.items())
    ):
        bare = {"zarr_format": 3, "node_type": "group", "attributes": manifest["attributes"]}
        put(store / "zarr.json", json.dumps(bare, indent=2).encode())
        with quiet_zarr():
            zarr.consolidate_metadata(str(store), zarr_format=3)
        doc = _load(store / "zarr.json")
        consolidated = doc.setdefault("consolidated_metadata", {}).setdefault("metadata", {})
        consolidated.update(want_members)
        doc["attributes"] = manifest["attributes"]
        put(store / "zarr.json", json.dumps(doc, indent=2).encode())
        lines.append("zarr.json (attributes and consolidated metadata) restored from the manifest")
    return lines
