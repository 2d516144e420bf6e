"""`sweep status --verify STORE` and `sweep repair STORE` (damaged stores, sweep.store.integrity).

``--verify`` reads every chunk of every variable that the ``done`` mask claims (or that has
data without a ``done`` block) and reports damage by chunk: exit 0 when the store says only
what its data prove, 1 otherwise. ``repair`` runs the store's own config through `sweep run`
(which verifies, repairs and computes every chunk not proven): the store ends identical to an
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


def verify_text(store: str | Path) -> tuple[str, bool]:
    """The report of `sweep status --verify` and whether the store is sound."""
    from ..store import (
        Grid,
        annotation_variables,
        describe,
        open_group,
        verified_variables,
        verify_store,
    )

    info = _sweep_store(store)
    g = open_group(store)
    grid = Grid({d: np.asarray(g[d][...]) for d in info.dims}, info.chunks)
    names, later = verified_variables(info.attrs, sorted(info.variables))
    optional = annotation_variables(store)
    result = verify_store(store, grid, names, later=later, optional=optional)
    n = grid.n_chunks
    not_done = [c for c in result.checks if not c.final and not c.damaged and not c.staged]
    annotated = f" and {len(optional)} annotations" if optional else ""
    lines = [
        f"verify           {len(names) + 1} variables{annotated} of {n} chunks read and "
        "checked (presence, decoding and checksum, plausible values)",
        f"sound            {len(result.sound)} of {n} chunks done and proven by their data",
        f"not done         {len(not_done)} chunks",
    ]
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
    if not result.clean:
        repair = shlex.join(["sweep", "repair", str(store)])
        lines.append(
            f"repair with      {repair}  (recomputes the damaged chunks; the store's `sweep "
            "run` command does the same)"
        )
    return "\n".join(lines) + "\n", result.clean


def cli_verify(args) -> int:
    """`sweep status STORE --verify`: the status, then every chunk checked; exit 1 on damage."""
    from .status import status_text

    _sweep_store(args.store)
    print(status_text(args.store), end="")
    print()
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
    """`sweep repair STORE [--workers N] [--scheduler ADDRESS] [-q]`: verify, repair, and
    compute every chunk the store's data do not prove, with the store's own config."""
    from .execute import report_run, run_sweep
    from .jobs import log
    from .status import product_of_store

    info = _sweep_store(args.store)
    cfg = store_config(info, args.overrides)
    store = Path(args.store)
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
