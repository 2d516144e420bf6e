"""Faults injected into real runs (issue "reliability"): every test runs the `sweep` CLI, Dask
schedulers and workers as separate processes, disturbs them, and then requires the store to
hold, value for value, what one undisturbed evaluation of the same config gives.

- fencing: the client of a run on an external cluster SIGKILLed while its task still runs; a
  new --overwrite run of another config; the old task's commit is refused;
- a poisoned chunk that kills its worker every time and a transient OSError: bounded retries,
  every other chunk saved, exit 1 naming the chunk, the rerun computes only that chunk;
- damage (a deleted chunk file, truncated chunks, a truncated and a deleted ``done`` block,
  a chunk holding impossible values): `status --verify`, `repair` and `run` recompute exactly
  the damaged chunks and rebuild ``done`` from the data;
- a template write that fails half-way and a creation killed half-way leave nothing;
- Ctrl-C, SIGTERM and SIGHUP: one line, exit 130/143/129, no traceback, workers gone;
- a changed chunk_points resumes with the store's layout; a read-only finished store.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from sweep.config import load_config
from sweep.store import chunk_file
from tests._cli import (
    FAULTS,
    DaskProcesses,
    assert_store_equals,
    chunks_done,
    env,
    reference,
    snapshot,
    start_sweep,
    sweep,
    wait_for,
    wait_group_gone,
)
from tests._configs import CONFIG, N_CHUNKS

SAVED = re.compile(
    r"^sweep run: interrupted: (\d+) of 48 chunks saved; run the same command to resume$"
)


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("reliability")
    (d / "small.toml").write_text(CONFIG)
    return d


@pytest.fixture(scope="module")
def ref(work):
    return reference(load_config(work / "small.toml"))


@pytest.fixture(scope="module")
def finished(work, ref) -> Path:
    """An undisturbed store of the config, made by the CLI (2 local workers)."""
    r = sweep("run", "small.toml", "-o", "finished.zarr", "-q", cwd=work)
    assert r.returncode == 0, r.stdout + r.stderr
    assert_store_equals(work / "finished.zarr", ref)
    return work / "finished.zarr"


# -- 1. fencing -------------------------------------------------------------------------------


def test_a_dead_runs_task_cannot_commit_into_a_new_runs_store(work, tmp_path):
    """The issue's scenario: external scheduler and worker, the client SIGKILLed while its
    task runs, a new --overwrite run of another config (t_end 0.5 s instead of 3 s); the old
    task commits only after the new run has finished. Every chunk must hold the new config's
    results, and the old task's commit must have been refused."""
    marks = tmp_path / "marks"
    marks.mkdir()
    release = tmp_path / "release"
    faults = {"marks": str(marks), "hold": {"t_end": 3.0, "chunk": 0, "release": str(release)}}
    cluster = DaskProcesses(tmp_path, {"MAGPEND_TEST_FAULTS": json.dumps(faults)})
    store = tmp_path / "fenced.zarr"
    try:
        address = cluster.scheduler()
        # two threads: the held task of the dead run keeps one, the new run uses the other
        cluster.worker("--nthreads", "2", "--preload", str(FAULTS))
        wait_for(lambda: cluster.n_workers() == 1, 60, "the worker")
        shutil.copy(work / "small.toml", tmp_path / "small.toml")
        old = start_sweep(
            "run", "small.toml", "-o", store, "--scheduler", address, "-q",
            cwd=tmp_path, log=tmp_path / "old.log",
        )  # fmt: skip
        try:
            wait_for(lambda: (marks / "hold-waiting").exists(), 180, "the held task", old)
            os.killpg(old.pid, signal.SIGKILL)  # the client dies; its task keeps running
            old.wait(timeout=30)
        finally:
            if old.poll() is None:
                os.killpg(old.pid, signal.SIGKILL)
            old.log.close()
        new = sweep(
            "run", "small.toml", "-o", store, "--scheduler", address, "--overwrite", "-q",
            "--set", "integrator.t_end=0.5", cwd=tmp_path,
        )  # fmt: skip
        assert new.returncode == 0, new.stdout + new.stderr
        assert f"computing {N_CHUNKS} chunks" in new.stdout, new.stdout
        assert not (marks / "hold-result").exists(), "the old task committed too early"
        release.touch()  # now the dead run's task tries to commit chunk 0
        wait_for(lambda: (marks / "hold-result").exists(), 120, "the old task's commit")
        assert (marks / "hold-result").read_text() == "StoreFenced"
    finally:
        cluster.close()
    new_cfg = load_config(tmp_path / "small.toml", ["integrator.t_end=0.5"])
    want = reference(new_cfg)
    assert_store_equals(store, want)
    old_values = reference(load_config(tmp_path / "small.toml"))
    assert not np.array_equal(old_values["t_stop"][0, 0, :3], want["t_stop"][0, 0, :3])
    assert not list((store / ".sweep.staging").iterdir()), "the refused chunk left its files"


# -- 2. one chunk cannot stop the rest --------------------------------------------------------


def test_a_poisoned_chunk_and_a_transient_oserror_cost_only_that_chunk(work, ref, tmp_path):
    marks = tmp_path / "marks"
    marks.mkdir()
    faults = {"marks": str(marks), "kill": [5], "oserror_once": [7]}
    shutil.copy(work / "small.toml", tmp_path / "small.toml")
    store = tmp_path / "poisoned.zarr"
    fault_env = env(
        MAGPEND_TEST_FAULTS=json.dumps(faults),
        DASK_DISTRIBUTED__WORKER__PRELOAD=json.dumps([str(FAULTS)]),
    )
    args = ("--set", "run.retries=1", "--set", "run.retry_backoff=0.2", "-q")
    r = sweep("run", "small.toml", "-o", store, *args, cwd=tmp_path, env=fault_env)
    assert r.returncode == 1, r.stdout + r.stderr
    err = r.stderr.strip().splitlines()
    assert len(err) == 1, r.stderr
    assert err[0].startswith("sweep run: failed: 1 of 48 chunks failed 2 times"), err[0]
    assert "chunk 5: KilledWorker" in err[0] and "47 of 48 chunks are saved" in err[0], err[0]
    assert "retry only the failed ones" in err[0]
    kills = list(marks.glob("kill-5-*"))
    assert len(kills) == 2, kills  # the first attempt and its retry, each killed a worker
    assert (marks / "oserror-7").exists()
    assert re.search(r"chunk 7 failed \(OSError: .*injected.*\); retry 1 of 1", r.stdout)
    assert re.search(r"chunk 5 failed \(KilledWorker: .*\); retry 1 of 1 in 0.2 s", r.stdout)
    assert chunks_done(store) == N_CHUNKS - 1

    r = sweep("run", "small.toml", "-o", store, "-q", cwd=tmp_path)  # the fault is gone
    assert r.returncode == 0, r.stdout + r.stderr
    assert f"({N_CHUNKS - 1} already done); computing 1 chunks" in r.stdout
    assert re.findall(r"^chunk (\d+) done", r.stdout, re.M) == ["5"]
    assert_store_equals(store, ref)


def test_a_disk_that_fills_stops_the_run_early_and_it_resumes_exactly(work, ref, tmp_path):
    """Every commit after the 10th fails with ENOSPC: the run does not retry all 48 chunks
    three times; it stops after 6 failures in a row, exit 1, the chunks committed before
    saved; once there is space again, the same command computes only the rest."""
    marks = tmp_path / "marks"
    marks.mkdir()
    shutil.copy(work / "small.toml", tmp_path / "small.toml")
    store = tmp_path / "full.zarr"
    full = env(
        MAGPEND_TEST_FAULTS=json.dumps({"marks": str(marks), "full_after": 10}),
        DASK_DISTRIBUTED__WORKER__PRELOAD=json.dumps([str(FAULTS)]),
    )
    args = ("--set", "run.retry_backoff=0.1", "-q")
    r = sweep("run", "small.toml", "-o", store, *args, cwd=tmp_path, env=full)
    assert r.returncode == 1, r.stdout + r.stderr
    assert "attempts all failed (OSError: [Errno 28] No space left on device" in r.stdout
    err = r.stderr.strip()
    assert len(err.splitlines()) == 1 and "No space left on device" in err, err
    saved = chunks_done(store)
    # 6 in a row, and what the workers finished before the cancel reached them (more under
    # load): far fewer than one attempt per unsaved chunk, where retrying all would be three
    attempts = len(list(marks.glob("enospc-*")))
    assert saved >= 10 and 6 <= attempts < N_CHUNKS - saved, (saved, attempts)
    assert f"{N_CHUNKS - saved} of 48 chunks are not saved, {saved} are" in err, err
    r = sweep("run", "small.toml", "-o", store, "-q", cwd=tmp_path)
    assert r.returncode == 0, r.stdout + r.stderr
    assert f"({saved} already done); computing {N_CHUNKS - saved} chunks" in r.stdout
    assert_store_equals(store, ref)


# -- 3. damage ----------------------------------------------------------------------------------


def _damage(store: Path) -> dict[int, str]:
    """Five kinds of damage; returns chunk -> the variable damaged. Chunk numbers: C order
    over the grid's blocks (4, 3, 4, 1, 1)."""
    chunk_file(store, "t_stop", (0, 0, 1, 0, 0)).unlink()  # chunk 1: a deleted data chunk
    with open(chunk_file(store, "E_end", (1, 2, 3, 0, 0)), "r+b") as f:  # chunk 23: truncated
        f.truncate(20)
    with open(chunk_file(store, "status", (2, 1, 1, 0, 0)), "r+b") as f:  # 29: a flipped byte
        data = bytearray(f.read())
        data[len(data) // 2] ^= 0xFF
        f.seek(0)
        f.write(data)
    with open(chunk_file(store, "done", (2, 0, 0, 0, 0)), "r+b") as f:  # 24: truncated done
        f.truncate(5)
    chunk_file(store, "done", (3, 0, 0, 0, 0)).unlink()  # chunk 36: done deleted, data intact
    return {1: "t_stop", 23: "E_end", 29: "status", 24: "done", 36: "done"}


def test_damage_is_reported_by_chunk_and_repaired_exactly(work, ref, finished, tmp_path):
    store = tmp_path / "damaged.zarr"
    shutil.copytree(finished, store)
    damage = _damage(store)

    r = sweep("status", store, cwd=tmp_path)  # cheap status: sees missing/unreadable files
    assert r.returncode == 0, r.stderr
    assert re.search(r"^damaged +\d+ chunks", r.stdout, re.M), r.stdout
    assert "resume with" in r.stdout

    r = sweep("status", store, "--verify", cwd=tmp_path)
    assert r.returncode == 1, r.stdout + r.stderr
    lines = r.stdout.splitlines()
    for chunk in (1, 23, 29):
        line = next(x for x in lines if x.strip().startswith(f"chunk {chunk} "))
        assert damage[chunk] in line, line
    assert re.search(r"chunk 1 .*t_stop: chunk file missing", r.stdout)
    assert re.search(r"chunk 23 .*E_end: unreadable", r.stdout)
    assert re.search(r"chunk 29 .*status: unreadable", r.stdout)
    assert re.search(r"chunk 24 .*done: unreadable.*done rebuilt", r.stdout)
    assert re.search(r"chunk 36 .*done block missing.*done rebuilt", r.stdout)
    assert "damaged          3 chunks" in r.stdout

    r = sweep("repair", store, "-q", cwd=tmp_path)
    assert r.returncode == 0, r.stdout + r.stderr
    computed = sorted(int(x) for x in re.findall(r"^chunk (\d+) done", r.stdout, re.M))
    assert computed == [1, 23, 29], r.stdout  # exactly the damaged ones, not 24 or 36
    assert "3 damaged chunks recomputed, 2 done blocks rebuilt" in r.stdout
    assert_store_equals(store, ref)
    r = sweep("status", store, "--verify", cwd=tmp_path)
    assert r.returncode == 0 and "damaged          0 chunks" in r.stdout, r.stdout

    # `sweep run` on the same store does the same
    _damage(store)
    r = sweep("run", "small.toml", "-o", store, "-q", cwd=work)
    assert r.returncode == 0, r.stdout + r.stderr
    assert sorted(int(x) for x in re.findall(r"^chunk (\d+) done", r.stdout, re.M)) == [1, 23, 29]
    assert_store_equals(store, ref)


# -- 4. atomic creation ------------------------------------------------------------------------


def test_a_failed_or_killed_creation_leaves_nothing(work, ref, tmp_path, monkeypatch):
    import errno

    from sweep import cli
    from sweep.store import template

    shutil.copy(work / "small.toml", tmp_path / "small.toml")
    target = tmp_path / "new.zarr"
    real = template.write_template

    def disk_full(folder, *a, **kw):  # half the template, then ENOSPC
        real(folder, *a, **kw)
        for p in sorted(Path(folder).rglob("zarr.json"))[::2]:
            p.unlink()
        raise OSError(errno.ENOSPC, "No space left on device (injected)")

    monkeypatch.setattr(template, "write_template", disk_full)
    rc = cli.main(["run", str(tmp_path / "small.toml"), "-o", str(target), "-q"])
    monkeypatch.undo()
    assert rc == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["small.toml"], "something was left"

    # a creation SIGKILLed half-way: a temporary sibling with a partial template and a free
    # lock, and a store folder whose clearing stopped (lock files, arrays, no root zarr.json)
    killed = subprocess.run(
        [sys.executable, "-c", KILLED_CREATION, str(tmp_path / "small.toml"), str(target)],
        env=env(), capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert killed.returncode == -signal.SIGKILL, killed.stderr
    temps = list(tmp_path.glob(".new.zarr.sweep-new-*"))
    assert len(temps) == 1 and not target.exists()
    half = tmp_path / "half.zarr"  # the killed creation's folder, as an unfinished store...
    shutil.copytree(temps[0], half)
    (half / "zarr.json").unlink(missing_ok=True)
    stale = tmp_path / f".half.zarr{temps[0].name.removeprefix('.new.zarr')}"
    temps[0].rename(stale)  # ...and as the stale temporary sibling of that store
    old = time.time() - 3600
    os.utime(stale, (old, old))
    r = sweep("status", half, cwd=tmp_path)
    assert r.returncode == 2 and "is not a sweep store" in r.stderr, r.stderr

    r = sweep("run", "small.toml", "-o", half.name, "-q", cwd=tmp_path)  # no --overwrite
    assert r.returncode == 0, r.stdout + r.stderr
    assert not stale.exists(), "the stale temporary sibling remained"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["half.zarr", "small.toml"]
    assert_store_equals(half, ref)


KILLED_CREATION = """
import os, signal, sys
from sweep.config import load_config
from sweep.store import Grid, template
real = template.write_template
def half_and_die(folder, *a, **kw):
    real(folder, *a, **kw)
    os.kill(os.getpid(), signal.SIGKILL)
template.write_template = half_and_die
cfg = load_config(sys.argv[1])
template.create_new_store(sys.argv[2], cfg, Grid.from_config(cfg), "small.toml", "0" * 32)
"""


# -- 5. interrupts -----------------------------------------------------------------------------


def test_signals_stop_a_run_with_one_line_and_resume_exactly(work, ref, tmp_path):
    """Ctrl-C (SIGINT to the process group, as a terminal sends it), SIGTERM to the client
    alone (kill PID, the end of a batch job) and SIGHUP to the group (a closed terminal), one
    after the other on the same store; each run is resumed by the next. Every chunk commit
    waits 0.2 s (a fault preload that costs no CPU) so that each run is stopped mid-way."""
    marks = tmp_path / "marks"
    marks.mkdir()
    shutil.copy(work / "small.toml", tmp_path / "small.toml")
    slow = env(
        MAGPEND_TEST_FAULTS=json.dumps({"marks": str(marks), "delay_s": 0.2}),
        DASK_DISTRIBUTED__WORKER__PRELOAD=json.dumps([str(FAULTS)]),
    )
    store = tmp_path / "s.zarr"
    saved_before = 0
    for k, (sig, group) in enumerate(
        [(signal.SIGINT, True), (signal.SIGTERM, False), (signal.SIGHUP, True)]
    ):
        log = tmp_path / f"run{k}.log"
        proc = start_sweep(
            "run", "small.toml", "-o", store.name, "-q", cwd=tmp_path, log=log, extra_env=slow
        )
        try:
            want = saved_before + 3
            wait_for(lambda w=want: chunks_done(store) >= w, 180, f"{want} chunks", proc)
            if group:
                os.killpg(proc.pid, sig)
            else:
                proc.send_signal(sig)
            proc.wait(timeout=120)
        finally:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(timeout=30)
            proc.log.close()
        wait_group_gone(proc.pid)
        out = log.read_text()
        assert proc.returncode == 128 + sig, out
        lines = out.splitlines()
        others = [x for x in lines if not re.match(r"^(chunk \d+ done|sweep run: )", x)]
        assert not others, f"unexpected output: {others}"
        assert "Traceback" not in out and "leaked" not in out and "Error" not in out, out
        stops = [x for x in lines if SAVED.match(x)]
        assert len(stops) == 1, out
        saved = int(SAVED.match(stops[0])[1])
        assert saved == chunks_done(store) and saved_before + 3 <= saved < N_CHUNKS, saved
        if k:  # (+ a chunk whose commit was cut between its data and done: rebuilt)
            rebuilt = len(re.findall(r"done block missing; the data prove it computed", out))
            assert f"({saved_before + rebuilt} already done)" in out, out
        r = sweep("status", store, cwd=tmp_path)
        assert r.returncode == 0
        assert f"resume with      sweep run small.toml -o {store}" in r.stdout, r.stdout
        saved_before = saved
    r = sweep("run", "small.toml", "-o", store.name, "-q", cwd=tmp_path)
    assert r.returncode == 0, r.stdout + r.stderr
    saved_before += len(re.findall(r"done block missing; the data prove it computed", r.stdout))
    assert f"({saved_before} already done); computing {N_CHUNKS - saved_before} chunks" in r.stdout
    assert_store_equals(store, ref)


# -- 6. layouts, read-only stores --------------------------------------------------------------


def test_other_chunk_points_resume_with_the_stores_layout(work, ref, finished, tmp_path):
    store = tmp_path / "layout.zarr"
    shutil.copytree(finished, store)
    before = snapshot(store)
    args = ("run", "small.toml", "-o", store, "--set", "run.chunk_points=40", "-q")
    r = sweep(*args, cwd=work)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "resuming with the store's own layout" in r.stdout and "nothing to do" in r.stdout
    assert snapshot(store) == before

    for block in ((0, 0, 1, 0, 0), (2, 2, 3, 0, 0)):  # two chunks missing, in (1, 1, 3, 2, 2)
        for var in ("done", "t_stop", "success"):
            chunk_file(store, var, block).unlink()
    r = sweep(*args, cwd=work)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "computing 2 chunks" in r.stdout and "chunks of (1, 1, 3, 2, 2)" in r.stdout
    assert_store_equals(store, ref)


def test_a_finished_read_only_store_has_nothing_to_do(
    work, finished, tmp_path, monkeypatch, capsys
):
    """A store nobody may write: a rerun reads it, finds it complete and exits 0; a store with
    work left says it is read-only (exit 1). As root (who may write anything) the store's
    files refuse writes through os.open instead of their mode bits."""
    from sweep import cli

    store = tmp_path / "ro.zarr"
    shutil.copytree(finished, store)
    for var in ("done", "t_stop"):  # chunk 1 not done
        chunk_file(store, var, (0, 0, 1, 0, 0)).unlink()
    partial = tmp_path / "ro-partial.zarr"
    shutil.copytree(store, partial)
    shutil.rmtree(store)
    shutil.copytree(finished, store)
    (store / ".sweep.epoch").unlink()  # a store of an earlier version: no commit-lock file
    if os.geteuid() == 0:
        real_open = os.open
        roots = (str(store), str(partial))

        def read_only_open(path, flags, *a, **kw):
            writes = flags & (os.O_WRONLY | os.O_RDWR | os.O_CREAT | os.O_TRUNC)
            if writes and str(path).startswith(roots):
                raise PermissionError(13, "Permission denied (read-only store)", str(path))
            return real_open(path, flags, *a, **kw)

        monkeypatch.setattr(os, "open", read_only_open)
    else:
        for root in (store, partial):
            for p in [root, *root.rglob("*")]:
                p.chmod(p.stat().st_mode & ~0o222)
    before = snapshot(store), snapshot(partial)
    rc = cli.main(["run", str(work / "small.toml"), "-o", str(store)])
    out, err = capsys.readouterr()
    assert rc == 0 and "nothing to do" in out, out + err
    rc = cli.main(["run", str(work / "small.toml"), "-o", str(partial)])
    out, err = capsys.readouterr()
    assert rc == 1 and "read-only" in err and len(err.strip().splitlines()) == 1, err
    assert (snapshot(store), snapshot(partial)) == before
    monkeypatch.undo()
    if os.geteuid() != 0:
        for root in (store, partial):
            for p in [root, *root.rglob("*")]:
                p.chmod(p.stat().st_mode | 0o200)


# -- 7. the trust path: a multi-fidelity run killed in either pass ---------------------------

#: the same grid as a multi-fidelity sweep; every batch of the full pass (16 points each) is
#: committed at once (checkpoint_s = 0), so a kill in that pass leaves full-model points saved
MF = (
    "--set", "model.kind='multifidelity'", "--set", "multifidelity.checkpoint_s=0",
    "--set", "multifidelity.pilot_fraction=0.3", "--set", "multifidelity.margin_quantile=0.9",
    "--set", "multifidelity.batch_points=16", "--set", "run.retry_backoff=0.5",
)  # fmt: skip


def _chunk_files(store: Path, name: str) -> int:
    folder = store / name
    return len(list(folder.glob("c.*"))) if folder.is_dir() else 0


def _sigkill(proc) -> None:
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=60)
        proc.log.close()
    wait_group_gone(proc.pid)


def test_a_multifidelity_run_killed_in_either_pass_resumes_to_the_undisturbed_store(work, tmp_path):
    """SIGKILL of the process group once 8 chunks of the coarse screen's pass are committed; the
    resume, SIGKILLed again once the full pass has committed full-model points; the last
    resume (whose first full-model batch fails once and is retried) computes only the
    full-model points not saved, and the store equals an undisturbed multi-fidelity run of
    the same config in every variable and point; `sweep status --verify` finds it sound.
    Each chunk commit waits 0.25 s and each full-model batch 0.3 s (a fault preload that
    costs no CPU) so that the kills land mid-pass."""
    import xarray as xr

    shutil.copy(work / "small.toml", tmp_path / "small.toml")
    r = sweep("run", "small.toml", *MF, "-o", "ref.zarr", "-q", cwd=tmp_path)
    assert r.returncode == 0, r.stdout + r.stderr
    untrusted = int(re.search(r"multi-fidelity: ([\d,]+) points", r.stdout)[1].replace(",", ""))
    assert untrusted >= 80, r.stdout  # at least 5 batches: the second kill lands mid-pass
    marks = tmp_path / "marks"
    marks.mkdir()
    slow = env(
        MAGPEND_TEST_FAULTS=json.dumps(
            {"marks": str(marks), "delay_s": 0.25, "batch_delay_s": 0.3}
        ),
        DASK_DISTRIBUTED__WORKER__PRELOAD=json.dumps([str(FAULTS)]),
    )
    store = tmp_path / "s.zarr"
    args = ("run", "small.toml", *MF, "-o", store.name, "-q")

    proc = start_sweep(*args, cwd=tmp_path, log=tmp_path / "run0.log", extra_env=slow)
    wait_for(lambda: _chunk_files(store, "success_screen") >= 8, 180, "8 screen chunks", proc)
    _sigkill(proc)
    n_avg = _chunk_files(store, "success_screen")
    assert 8 <= n_avg < N_CHUNKS and _chunk_files(store, "decided_by") == 0

    proc = start_sweep(*args, cwd=tmp_path, log=tmp_path / "run1.log", extra_env=slow)
    wait_for(lambda: _chunk_files(store, "decided_by") >= 2, 240, "full-model commits", proc)
    _sigkill(proc)
    out = (tmp_path / "run1.log").read_text()
    # the screen chunks committed before the first kill were not computed again (a chunk
    # whose commit was cut before its success_screen file is not proven: computed again)
    assert f"({n_avg} already done); computing {N_CHUNKS - n_avg} chunks" in out, out
    assert _chunk_files(store, "success_screen") == N_CHUNKS
    assert _chunk_files(store, "done") == 0  # killed before the final commits
    saved = int((xr.open_zarr(store, mask_and_scale=False)["decided_by"].values == 1).sum())
    assert 0 < saved < untrusted

    # to the end; the first full-model batch fails once (an OSError) and is retried
    once = env(
        MAGPEND_TEST_FAULTS=json.dumps({"marks": str(marks), "batch_oserror_once": True}),
        DASK_DISTRIBUTED__WORKER__PRELOAD=json.dumps([str(FAULTS)]),
    )
    r = sweep(*args, cwd=tmp_path, env=once)
    assert r.returncode == 0, r.stdout + r.stderr
    assert (marks / "batch-oserror").exists()
    retried = (
        r"sweep run: full model: batch \d+ \(\d+ points\) failed \(OSError: \[Errno 5\] "
        r"injected transient I/O error in a batch\); retry 1 of 2 in 0.5 s"
    )
    assert re.search(retried, r.stdout), r.stdout
    assert "computing" not in r.stdout, r.stdout  # no screen chunk left to compute
    assert f"untrusted points ({saved:,} already in the store)" in r.stdout, r.stdout
    assert f"{untrusted - saved:,} computed now" in r.stdout, r.stdout
    a = xr.open_zarr(store, mask_and_scale=False)
    b = xr.open_zarr(tmp_path / "ref.zarr", mask_and_scale=False)
    assert set(a.data_vars) == set(b.data_vars)
    for name in b.data_vars:
        np.testing.assert_array_equal(a[name].values, b[name].values, err_msg=name, strict=True)
    assert np.all(a["done"].values == 1)
    r = sweep("status", store, "--verify", cwd=tmp_path)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "damaged          0 chunks" in r.stdout and "staged           0 chunks" in r.stdout
    assert f"sound            {N_CHUNKS} of {N_CHUNKS} chunks" in r.stdout, r.stdout
