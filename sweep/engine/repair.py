"""`sweep status --verify STORE` and `sweep repair STORE` (damaged stores, sweep.store.integrity).

``--verify`` checks the documents and coordinates against the manifest, reads every chunk of
every variable that the ``done`` mask claims (or that has data without a ``done`` block) and
reports damage by document and by chunk: exit 0 when the store says only what its data
prove, 1 otherwise. ``repair`` first restores damaged documents and coordinates
(``sweep.engine.rebuild``), then runs the store's own config through `sweep run` (which
verifies, repairs and computes every chunk not proven): the store ends identical to an
undisturbed run, only damaged and missing chunks computed.
"""

from __future__ import annotations

import shlex
import tomllib
from pathlib import Path

import numpy as np

from ..config import Config, ConfigError, apply_overrides, config_from_dict
from .environment import status_lines as environment_lines


def _sweep_store(store: str | Path):
    from ..store import inspect_store

    info = inspect_store(store)
    if info.kind != "sweep":
        what = "does not exist" if info.kind == "absent" else "is not a sweep store"
        raise ConfigError(f"store {str(store)!r} {what}; give the path of a `sweep run` store")
    return info


def _verify_grid(info, g):
    """The grid to verify by: the store's config's coordinates (in the store's dimension
    order) where its config attribute is sound, else the store's own coordinates (damaged
    ones are reported by the metadata check)."""
    from ..config import LEGACY_CORE_DIMS
    from ..store import Grid, config_of

    cfg, _ = config_of(info.attrs)
    if cfg is not None:
        for core in (None, LEGACY_CORE_DIMS):
            try:
                coords = cfg.grid_coords() if core is None else cfg.grid_coords(core=core)
            except ConfigError:
                continue
            if set(coords) == set(info.dims):
                return Grid({d: coords[d] for d in info.dims}, info.chunks)
    return Grid({d: np.asarray(g[d][...]) for d in info.dims}, info.chunks)


def _damaged_root_text(store: str | Path, problem: str) -> tuple[str, bool]:
    """The report of a store whose root document cannot be read: its metadata only."""
    from ..store import check_metadata

    meta = check_metadata(store)
    problems = meta.problems or [problem]
    fix = ["sweep", "repair", str(store)]
    if meta.manifest is None:
        fix += ["--config", "CONFIG"]
    lines = [
        f"metadata         {len(problems)} documents damaged; chunks not checked until the "
        "documents are repaired",
        *(f"  {p}" for p in problems),
        f"repair with      {shlex.join(fix)}  (restores the documents from the manifest or "
        "rebuilds them from the config, then verifies every chunk)",
    ]
    return "\n".join(lines) + "\n", False


def verify_text(store: str | Path) -> tuple[str, bool]:
    """The report of `sweep status --verify` and whether the store is sound."""
    from ..store import (
        annotation_variables,
        describe,
        inspect_store,
        open_group,
        verified_variables,
        verify_store,
    )

    info = inspect_store(store)
    if info.kind != "sweep" and info.problem:
        return _damaged_root_text(store, info.problem)
    info = _sweep_store(store)
    g = open_group(store, check=False)
    grid = _verify_grid(info, g)
    names, later = verified_variables(info.attrs, sorted(info.variables))
    optional = annotation_variables(store)
    result = verify_store(store, grid, names, later=later, optional=optional, metadata="report")
    metadata = result.metadata
    n = grid.n_chunks
    not_done = [c for c in result.checks if not c.final and not c.damaged and not c.staged]
    annotated = f" and {len(optional)} annotations" if optional else ""
    lines = [
        f"verify           {len(names) + 1} variables{annotated} of {n} chunks read and "
        "checked (presence, place, decoding and checksum, plausible values), the documents "
        "and coordinates against the manifest",
        f"metadata         {len(metadata)} documents damaged",
        *(f"  {p}" for p in metadata),
        f"sound            {len(result.sound)} of {n} chunks done and proven by their data",
        f"not done         {len(not_done)} chunks",
    ]
    if result.unbound:
        lines.append(
            f"unbound          {len(result.unbound)} chunks written by an earlier version: no "
            "digest binds their files to their place (checked by their CRC32C only)"
        )
    if later:
        lines.append(
            f"staged           {len(result.staged)} chunks: first pass proven, {later} not "
            "complete (the later pass finishes them when the run resumes)"
        )
    lines.append(f"damaged          {len(result.damaged)} chunks")
    # a mixed store is no damage, but its values are not one environment's (--allow-mixed)
    lines += [x for x in environment_lines(info.attrs) if x.startswith("mixed")]
    lines += [f"  {describe(c, grid)}" for c in result.damaged]
    if result.rebuilt:
        lines.append(f"done to rebuild  {len(result.rebuilt)} chunks")
        lines += [f"  {describe(c, grid)}" for c in result.rebuilt]
    if result.annotations:
        lines.append(f"annotations      {len(result.annotations)} chunks with damaged files")
        lines += [f"  {describe(c, grid)}" for c in result.annotations]
    clean = result.clean and not metadata
    if not clean:
        repair = shlex.join(["sweep", "repair", str(store)])
        lines.append(
            f"repair with      {repair}  (restores the documents, recomputes the damaged "
            "chunks; the store's `sweep run` command does the same for chunks)"
        )
    return "\n".join(lines) + "\n", clean


def cli_verify(args) -> int:
    """`sweep status STORE --verify`: the status, then every chunk checked; exit 1 on damage
    (a store whose root document or config attribute is damaged: the damage alone)."""
    from ..store import inspect_store
    from .status import status_text

    info = inspect_store(args.store)
    if info.kind == "sweep":
        try:
            print(status_text(args.store), end="")
            print()
        except Exception as err:  # damaged attributes or coordinates: reported below
            print(f"status           not shown: {str(err).splitlines()[0][:200]}")
    elif not info.problem:
        _sweep_store(args.store)
    text, clean = verify_text(args.store)
    print(text, end="")
    return 0 if clean else 1


def store_config(info, overrides: list[str]) -> Config:
    """The config a store was made with (its ``config`` attribute), with --set overrides."""
    try:
        data = tomllib.loads(info.attrs.get("config", ""))
    except tomllib.TOMLDecodeError as err:
        raise RuntimeError(f"the store's config attribute is not valid TOML ({err})") from None
    cfg = config_from_dict(apply_overrides(data, overrides))
    if cfg.fingerprint() != info.attrs.get("config_sha256"):
        raise ConfigError(
            f"store {str(info.path)!r}: its config (with --set {overrides}) does not give its "
            f"config_sha256 {str(info.attrs.get('config_sha256'))[:16]}...; --set may only "
            "change settings that cannot change results (run.workers, [cluster], [limits])"
        )
    return cfg


def cli_repair(args) -> int:
    """`sweep repair STORE [--config CONFIG] [--workers N] [--scheduler ADDRESS] [-q]`:
    restore the documents and coordinates (``rebuild.repair_metadata``: from the manifest,
    else from CONFIG or the store's own config), then verify, repair, and compute every
    chunk the store's data do not prove, with the store's own config."""
    from ..config import load_config
    from ..store import inspect_store
    from .execute import report_run, run_sweep
    from .jobs import log
    from .rebuild import repair_metadata
    from .status import product_of_store

    store = Path(args.store)
    given = load_config(args.config, args.overrides) if getattr(args, "config", None) else None
    first = inspect_store(store)
    if first.kind != "sweep" and not first.problem:
        _sweep_store(store)  # refused: not a sweep store
    for line in repair_metadata(store, given):
        log(f"sweep repair: {line}")
    info = _sweep_store(store)
    cfg = store_config(info, args.overrides)
    report = run_sweep(
        cfg,
        store,
        workers=args.workers,
        scheduler=args.scheduler,
        quiet=args.quiet,
        yes=True,
        command=str(info.attrs.get("run_command", "")),
        product=product_of_store(info.attrs),
        allow_mixed=getattr(args, "allow_mixed", False),
    )
    log(
        f"sweep repair: {len(report.repaired)} damaged chunks recomputed, "
        f"{len(report.rebuilt)} done blocks rebuilt from their data, "
        f"{report.chunks_computed - len(report.repaired)} chunks that were not done computed"
    )
    return report_run(store, report)
