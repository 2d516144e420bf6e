"""`sweep certify` and `sweep refine` replace their annotation as one unit (issue 22, B5 and
B16). Each is SIGKILLed (its process group) at chosen changes to the store's files while it
re-annotates a store (``tests._pause``: the process pauses there, the test kills it); the
store then holds the old annotation or the new one, value for value (which one: before or
after the rename of the root ``zarr.json``), `sweep status`, `--verify`, `sweep run` and
`sweep repair` work on it, and what the killed writer left beside the annotation is removed
by the next run, repair or writer. Refine groups of two coordinates equal to 6 digits get
names of their own, and a group an earlier version named for another slice is not replaced.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import warnings
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from sweep.config import ConfigError, load_config
from sweep.engine.execute import run_sweep
from sweep.engine.repair import verify_text
from sweep.engine.status import status_text
from sweep.store import STAGING_NAME, annotation_leftovers, annotation_variables
from sweep.trust.certify import run_certify
from sweep.trust.refine import coord_label, run_refine
from tests._cli import start_sweep, wait_for, wait_group_gone
from tests._cli import sweep as sweep_cli
from tests._configs import small_sweep
from tests._pause import changes, pause_env

#: 72 points in 6 chunks; eta's two values agree to 6 digits (B16)
CONFIG = small_sweep(
    grid={
        "E0": "[8.0, 16.0, 24.0]",
        "Delta0": "{start = 0.0, stop = 6.283185307179586, num = 4, endpoint = false}",
        "i0": "0.35",
        "eta": "[0.2, 0.2000001]",
    }
)
#: the re-certification that is killed (the store is first certified in full)
NEW = ("--fraction", "0.5", "--seed", "1")
CERTIFY = ("certified", "t_reach_shift")
#: the refined slice and its group; refined again with 2 levels instead of 1
SLICE = ["Delta0=0", "eta=0.2"]
GROUP = "refine/E0-P0/Delta0=0/eta=0.2"


@pytest.fixture(scope="module")
def work(tmp_path_factory, client):
    """(folder, config, a finished store, the same store certified in full)."""
    d = tmp_path_factory.mktemp("swap")
    (d / "c.toml").write_text(CONFIG)
    cfg = load_config(d / "c.toml")
    plain = d / "plain.zarr"
    run_sweep(cfg, plain, client=client, quiet=True)
    store = d / "certified.zarr"
    shutil.copytree(plain, store)
    run_certify(store, client=client)
    assert annotation_leftovers(store) == []  # a settled store: nothing to remove
    return d, cfg, plain, store


def _text(attrs: dict) -> str:
    return json.dumps(attrs, sort_keys=True, default=repr)


def _read(store: Path, group: str | None = None) -> dict:
    """{name: (values, attributes)} of the annotation (certify's variables, or a refine
    group's every variable and its attributes), as stored."""
    ds = xr.open_zarr(store, group=group, mask_and_scale=False)
    names = CERTIFY if group is None else [*ds.variables]
    out = {n: (ds[n].values, _text(dict(ds[n].attrs))) for n in names if n in ds.variables}
    if group is not None:
        out[""] = (np.zeros(0), _text(dict(ds.attrs)))
    return out


def _same(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(
        a[n][1] == b[n][1]
        and a[n][0].dtype == b[n][0].dtype
        and np.array_equal(a[n][0], b[n][0], equal_nan=a[n][0].dtype.kind == "f")
        for n in a
    )


def _which(store: Path, old: dict, new: dict, group: str | None = None) -> str:
    now = _read(store, group)
    if _same(now, old):
        return "old"
    if _same(now, new):
        return "new"
    raise AssertionError(f"{store.name}: the annotation is neither the old one nor the new one")


def _kill(d: Path, client, args: tuple, store: Path, **at) -> str:
    """`sweep ARGS` (ARGS[1] the store) paused where ``at`` says, then SIGKILLed with its
    process group; returns the change it was paused at."""
    marks = d / f"marks-{store.name}"
    marks.mkdir()
    env = pause_env(store, marks / "changes.log", marks, **at)
    address = client.scheduler.address
    proc = start_sweep(*args, "--scheduler", address, cwd=d, log=marks / "out.log", extra_env=env)
    try:
        wait_for(lambda: (marks / "paused").exists(), 240, f"the pause at {at}", proc)
    except AssertionError as err:
        raise AssertionError(f"{err}: {(marks / 'out.log').read_text()[-2000:]}") from None
    finally:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        proc.wait(timeout=30)
        proc.log.close()
    wait_group_gone(proc.pid)
    return (marks / "paused").read_text()


def _masked(change: str) -> str:
    """A logged change with the random name of a staging folder masked."""
    return re.sub(rf"{re.escape(STAGING_NAME)}/[0-9a-f]{{32}}", f"{STAGING_NAME}/*", change)


def _usable(store: Path, *, annotated: bool) -> None:
    """`sweep status` and `sweep status --verify` (their functions) work, the store is clean."""
    assert ("certified        " in status_text(store)) == annotated
    text, clean = verify_text(store)
    assert clean, text


def _resume(d: Path, cfg, store: Path, client, how: str) -> None:
    """`sweep run` (in process) or `sweep repair` (the CLI): nothing to compute, and nothing
    the killed writer left stays."""
    if how == "run":
        assert run_sweep(cfg, store, client=client, quiet=True).chunks_computed == 0
    else:
        r = sweep_cli("repair", store, cwd=d)
        assert r.returncode == 0, r.stdout + r.stderr
        assert "0 damaged chunks recomputed" in r.stdout, r.stdout
    assert annotation_leftovers(store) == []  # the staging folder is empty too


@pytest.fixture(scope="module")
def recertified(work, client):
    """(old annotation, new annotation, the changes of the undisturbed re-certification):
    NEW on a copy of the certified store, every change logged."""
    d, _, _, store = work
    copy = d / "traced.zarr"
    shutil.copytree(store, copy)
    log = d / "traced.log"
    r = sweep_cli("certify", copy, *NEW, "--scheduler", client.scheduler.address, cwd=d,
                  env=pause_env(copy, log), timeout=300)  # fmt: skip
    assert r.returncode == 0, r.stdout + r.stderr
    old, new = _read(store), _read(copy)
    assert not _same(old, new)
    return old, new, changes(log)


def test_certify_killed_while_it_replaces_its_annotation_leaves_the_old_or_the_new(
    work, recertified, client
):
    d, cfg, _, store = work
    old, new, trace = recertified
    log = {n: _masked(f"{op} {path}") for n, op, path in trace}
    commit = next(n for n, op, path in trace if path == "zarr.json")
    outside = [(n, op) for n, op, p in trace if n < commit and not p.startswith(STAGING_NAME)]
    beside = next((n for n, op in outside if op == "replace"), outside[0][0])
    settle = next(n for n, op, _ in trace if n > commit and op == "unlink")
    assert log[commit] == "replace zarr.json" and beside < commit < settle < len(trace), trace
    points = [
        ("beside", {"after": beside}, "old", "run"),  # a new chunk file beside the old ones
        ("before", {"path": "zarr.json", "before": True}, "old", "certify"),
        ("commit", {"path": "zarr.json"}, "new", "repair"),  # the node metadata still old
        ("settle", {"after": settle}, "new", "run"),  # an old chunk file removed
    ]
    for name, at, want, then in points:
        s = d / f"kill-{name}.zarr"
        shutil.copytree(store, s)
        where = _kill(d, client, ("certify", s, *NEW), s, **at)
        n = at.get("after", commit)  # the killed run's n-th change is the traced run's
        assert _masked(where) == (f"before {log[n]}" if "before" in at else f"after {n} {log[n]}")
        assert _which(s, old, new) == want, where
        assert annotation_leftovers(s), where  # the kill left files beside the annotation
        _usable(s, annotated=True)
        if then == "certify":  # the next certify removes what the killed one left
            run_certify(s, fraction=0.5, seed=1, client=client)
            assert _which(s, old, new) == "new" and annotation_leftovers(s) == []
            want = "new"
        _resume(d, cfg, s, client, then if then != "certify" else "run")
        assert _which(s, old, new) == want, where
        _usable(s, annotated=True)


def test_a_first_certify_killed_before_its_commit_leaves_a_store_without_annotation(
    work, recertified, client
):
    d, cfg, plain, _ = work
    _, new, _ = recertified
    s = d / "kill-first.zarr"
    shutil.copytree(plain, s)
    _kill(d, client, ("certify", s, *NEW), s, path="zarr.json", before=True)
    assert annotation_variables(s) == () and (s / "certified").is_dir()  # files beside
    _usable(s, annotated=False)
    _resume(d, cfg, s, client, "run")
    assert not (s / "certified").exists()
    run_certify(s, fraction=0.5, seed=1, client=client)
    assert _same(_read(s), new) and annotation_leftovers(s) == []


def test_refine_killed_around_its_commit_leaves_the_old_or_the_new_group(work, client):
    d, cfg, plain, _ = work
    store = d / "refined.zarr"
    shutil.copytree(plain, store)
    run_refine(store, "E0", "P0", levels=1, sel=SLICE, client=client)
    copy = d / "refined-traced.zarr"
    shutil.copytree(store, copy)
    args = ("refine", "--x", "E0", "--y", "P0", "--levels", "2", *(f"--sel={s}" for s in SLICE))
    r = sweep_cli(args[0], copy, *args[1:], "--scheduler", client.scheduler.address, cwd=d)
    assert r.returncode == 0, r.stdout + r.stderr
    old, new = _read(store, GROUP), _read(copy, GROUP)
    assert old["success"][0].shape != new["success"][0].shape  # 9 x 9 lattice against 5 x 5
    for name, at, want in (("before", True, "old"), ("after", False, "new")):
        s = d / f"kill-refine-{name}.zarr"
        shutil.copytree(store, s)
        _kill(d, client, (args[0], s, *args[1:]), s, path="zarr.json", before=at)
        assert _which(s, old, new, GROUP) == want and annotation_leftovers(s)
        assert "refine/E0-P0/Delta0=0/eta=0.2: " in status_text(s)
        _resume(d, cfg, s, client, "run")
        assert _which(s, old, new, GROUP) == want


def test_refine_groups_carry_their_selection_exactly(work, client):
    """B16: eta = 0.2 and eta = 0.2000001 (equal to 6 digits) are two slices and two
    groups; a group an earlier version named eta=0.2 for the other slice is not replaced
    until that slice has its own."""
    import zarr

    d, _, plain, _ = work
    store = d / "b16.zarr"
    shutil.copytree(plain, store)
    a = run_refine(store, "E0", "P0", levels=1, sel=["Delta0=0", "eta=0.2"], client=client)
    b = run_refine(store, "E0", "P0", levels=1, sel=["Delta0=0", "eta=0.2000001"], client=client)
    assert (a.group, b.group) == (GROUP, "refine/E0-P0/Delta0=0/eta=0.2000001")
    for r, eta in ((a, 0.2), (b, 0.2000001)):
        ds = xr.open_zarr(store, group=r.group)
        assert ds.attrs["selection"] == {"Delta0": 0.0, "i0": 0.35, "eta": eta}
        np.testing.assert_array_equal(ds["success"].values, r.success)
    # a store of an earlier version: the slice eta=0.2000001 under the 6-digit name
    legacy = d / "b16-legacy.zarr"
    shutil.copytree(store, legacy)
    shutil.rmtree(legacy / GROUP)
    os.rename(legacy / b.group, legacy / GROUP)
    with warnings.catch_warnings():  # the engine's own files are no zarr nodes
        warnings.simplefilter("ignore")
        zarr.consolidate_metadata(str(legacy), zarr_format=3)
    want = "holds the refinement of Delta0=0.0 eta=0.2000001"
    with pytest.raises(ConfigError, match=re.escape(want)):
        run_refine(legacy, "E0", "P0", levels=1, sel=["Delta0=0", "eta=0.2"], client=client)
    np.testing.assert_array_equal(xr.open_zarr(legacy, group=GROUP)["success"].values, b.success)
    # once that slice has its own group, the stale copy is replaced
    run_refine(legacy, "E0", "P0", levels=1, sel=["Delta0=0", "eta=0.2000001"], client=client)
    again = run_refine(legacy, "E0", "P0", levels=1, sel=["Delta0=0", "eta=0.2"], client=client)
    assert xr.open_zarr(legacy, group=GROUP).attrs["selection"]["eta"] == 0.2
    np.testing.assert_array_equal(xr.open_zarr(legacy, group=GROUP)["success"].values, a.success)
    assert not again.replaced and annotation_leftovers(legacy) == []


def test_coord_labels_are_short_distinct_and_select_their_value():
    grid = np.linspace(0.0, 0.4, 9)  # 0.35000000000000003 among them
    assert [coord_label(v, grid) for v in grid][6:8] == ["0.3", "0.35"]
    close = np.array([0.2, 0.2000001, 0.20000011])
    labels = [coord_label(v, close) for v in close]
    assert labels == ["0.2", "0.2000001", "0.20000011"]
    rng = np.random.default_rng(0)
    values = np.sort(np.concatenate([rng.uniform(-1, 1, 50), 0.5 + rng.uniform(0, 1e-12, 5)]))
    for v in values:
        text = coord_label(v, values)
        assert int(np.argmin(np.abs(values - float(text)))) == int(np.flatnonzero(values == v)[0])
    assert len({coord_label(v, values) for v in values}) == values.size
