"""Sweeps on real Slurm jobs (marked ``slurm``; skipped where no Slurm answers: start one with
tests/cluster/slurm_up.sh). Each store is compared, variable for variable, with what a local
computation of the same config gives; the jobs are cancelled by `scancel`, as preemption and
an administrator do, or reach their walltime."""

from __future__ import annotations

import re
import subprocess
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

from sweep.config import load_config
from tests._cli import assert_store_equals, chunks_done, reference, start_sweep, sweep, wait_for
from tests._configs import N_CHUNKS
from tests.cluster._slurm import (
    BACKGROUND,
    SKIP_REASON,
    WALLTIME_TEST,
    slurm_answers,
    slurm_config,
)

pytestmark = [pytest.mark.slurm, pytest.mark.skipif(not slurm_answers(), reason=SKIP_REASON)]

#: the small sweep's local reference, shared by every test of its config
_REFS: dict[str, dict] = {}


def _reference(path: Path) -> dict:
    cfg = load_config(path)
    key = cfg.fingerprint()
    if key not in _REFS:
        _REFS[key] = reference(cfg)
    return _REFS[key]


def _job_ids(log: str) -> list[str]:
    return re.findall(r"job (\d+) submitted", log)


def _state(job: str) -> str:
    out = subprocess.run(
        ["squeue", "--noheader", "--states=all", f"--jobs={job}", "--format=%T"],
        capture_output=True, text=True, timeout=10,
    )  # fmt: skip
    return out.stdout.strip()


def _wait(proc, timeout: float) -> int:
    """The run's exit code; a run still going after ``timeout`` fails the test with its log."""
    try:
        return proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.log.flush()
        pytest.fail(f"still running after {timeout:g} s:\n{Path(proc.log.name).read_text()}")


def _cancel_when_running(log: Path, stop: threading.Event) -> None:
    """scancel every job the run in ``log`` submitted, as soon as it runs."""
    cancelled: set[str] = set()
    while not stop.is_set():
        text = log.read_text() if log.exists() else ""
        for job in set(_job_ids(text)) - cancelled:
            if _state(job) == "RUNNING":
                subprocess.run(["scancel", job], timeout=10)
                cancelled.add(job)
        time.sleep(0.2)


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("slurm")
    (folder / "small.toml").write_text(slurm_config(cores=2))
    return folder


# -- the scenarios: each a real `sweep run` on Slurm jobs, disturbed as the test says; they run
# side by side (the test node has room for their jobs) and each test checks its own


def _cancelled(work: Path, folder: Path) -> dict:
    """scancel of the run's only job once 6 chunks are saved."""
    store, log = folder / "b.zarr", folder / "b.log"
    proc = start_sweep("run", work / "small.toml", "-o", store, "-q", cwd=folder, log=log)
    try:
        wait_for(lambda: store.exists() and chunks_done(store) >= 6, 180, "6 chunks", proc)
        first = _job_ids(log.read_text())[0]
        subprocess.run(["scancel", first], check=True, timeout=10)
        rc = _wait(proc, 240)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.log.close()
    return {"rc": rc, "first": first, "store": store, "out": log.read_text()}


def _always_cancelled(work: Path, folder: Path) -> dict:
    """Every job cancelled as soon as it runs, with cluster.max_resubmits = 2."""
    store, log = folder / "c.zarr", folder / "c.log"
    args = ("run", work / "small.toml", "--set", "cluster.max_resubmits=2", "-o", store, "-q")
    stop = threading.Event()
    killer = threading.Thread(target=_cancel_when_running, args=(log, stop), daemon=True)
    t0 = time.monotonic()
    proc = start_sweep(*args, cwd=folder, log=log)
    killer.start()
    try:
        rc = _wait(proc, 120)
    finally:
        stop.set()
        killer.join(timeout=10)
        if proc.poll() is None:
            proc.kill()
        proc.log.close()
    return {"rc": rc, "elapsed": time.monotonic() - t0, "store": store, "out": log.read_text()}


def _two_runs(folder: Path) -> dict:
    """Two different stores submitted at once on the same Slurm, one one-core job each."""
    (folder / "p.toml").write_text(slurm_config(cores=1, grid={"P0": "[-0.6, 0.3]"}))
    (folder / "q.toml").write_text(slurm_config(cores=1, grid={"E0": "[10.0, 30.0]"}))
    procs = {
        name: start_sweep(
            "run", f"{name}.toml", "-o", f"{name}.zarr", "-q", cwd=folder,
            log=folder / f"{name}.log",
        )
        for name in ("p", "q")
    }  # fmt: skip
    try:
        rcs = {name: _wait(proc, 240) for name, proc in procs.items()}
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.kill()
            proc.log.close()
    return {"rcs": rcs, "out": {n: (folder / f"{n}.log").read_text() for n in procs}}


@pytest.fixture(scope="module")
def scenarios(work, tmp_path_factory):
    """The three scenarios, started together on the first test that asks for them."""
    folders = {n: tmp_path_factory.mktemp(n) for n in ("cancelled", "always", "two")}
    with ThreadPoolExecutor(max_workers=3) as pool:
        yield {
            "cancelled": pool.submit(_cancelled, work, folders["cancelled"]),
            "always": pool.submit(_always_cancelled, work, folders["always"]),
            "two": pool.submit(_two_runs, folders["two"]),
            "folders": folders,
        }


def test_the_only_job_cancelled_mid_run_is_replaced_and_the_run_finishes(work, scenarios):
    """scancel of the run's only job once 6 chunks are saved: the run logs the end, submits a
    replacement, and finishes in the same invocation (exit 0) with the local store."""
    r = scenarios["cancelled"].result(timeout=600)
    out, first = r["out"], r["first"]
    assert r["rc"] == 0, out
    assert f"job {first} ended (CANCELLED" in out, out
    assert f"submitting a replacement for job {first} (1 of at most 5 without progress)" in out
    assert len(_job_ids(out)) == 2, out
    assert_store_equals(r["store"], _reference(work / "small.toml"))


def test_jobs_cancelled_as_they_start_end_the_run_with_exit_1_and_the_resume_command(
    work, scenarios
):
    """Every job of the run cancelled as soon as it runs: after cluster.max_resubmits = 2
    replacements without progress the run ends (exit 1) within a bound, with one line naming
    what happened and the command that resumes; that command then finishes the store."""
    r = scenarios["always"].result(timeout=600)
    out, store = r["out"], r["store"]
    assert r["rc"] == 1, out
    assert r["elapsed"] < 90, f"{r['elapsed']:.0f} s"  # 3 jobs, each a poll and a start
    assert len(_job_ids(out)) == 3, out
    failed = [x for x in out.splitlines() if x.startswith("sweep run: failed:")]
    assert len(failed) == 1, out
    assert "replacement jobs ended with no chunk finished (cluster.max_resubmits = 2)" in failed[0]
    resume = re.search(r"resume with: (sweep run .*?) +\(or: sweep repair", failed[0])
    assert resume, failed[0]
    assert resume[1].endswith(f"-o {store}"), failed[0]

    r = sweep(*resume[1].split()[1:], "-q", cwd=scenarios["folders"]["always"])  # as named
    assert r.returncode == 0, r.stdout + r.stderr
    assert_store_equals(store, _reference(work / "small.toml"))


def test_two_runs_on_one_cluster_each_equal_the_local_computation(scenarios):
    """Two different stores submitted at once on the same Slurm, one one-core job each: each
    store equals, variable for variable, a local computation of its config (the cross-check
    of a Slurm run), and each job ended with its run."""
    r = scenarios["two"].result(timeout=600)
    folder = scenarios["folders"]["two"]
    for name, rc in r["rcs"].items():
        assert rc == 0, r["out"][name]
    jobs = [_job_ids(r["out"][n]) for n in ("p", "q")]
    assert len(jobs[0]) == len(jobs[1]) == 1 and jobs[0] != jobs[1], jobs
    for job in (jobs[0][0], jobs[1][0]):
        assert _state(job) in ("CANCELLED", "COMPLETED", "COMPLETING"), "a job outlived its run"
    for name in ("p", "q"):
        assert_store_equals(folder / f"{name}.zarr", _reference(folder / f"{name}.toml"))


def test_workers_retire_before_their_walltime_and_replacements_finish_the_store():
    """cluster.walltime = 1 minute on a sweep that needs about 3 (started in the background
    when the session's tests were collected, tests/conftest.py; this test runs last): the
    workers retire before the walltime (--lifetime), their jobs end, replacements take over,
    and the store is complete, equal to the local computation, and `status --verify` finds
    every chunk sound (no chunk half-committed by a retiring worker)."""
    assert BACKGROUND, "the walltime run was not started (tests/conftest.py)"
    assert WALLTIME_TEST  # the name tests/conftest.py orders last
    proc, folder, store = BACKGROUND["proc"], BACKGROUND["folder"], BACKGROUND["store"]
    try:
        rc = _wait(proc, 600)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.log.close()
    out = (folder / "wall.log").read_text()
    assert rc == 0, out
    ended = re.findall(r"job (\d+) ended \((\w+)", out)
    assert len(ended) >= 2, out  # at least two generations of jobs ended before the store did
    assert all(state in ("COMPLETED", "TIMEOUT") for _, state in ended), ended
    assert len(_job_ids(out)) == len(ended) + 1, out
    assert_store_equals(store, _reference(folder / "wall.toml"))
    r = sweep("status", store, "--verify", cwd=folder)
    assert r.returncode == 0, r.stdout + r.stderr
    assert f"sound            {N_CHUNKS} of {N_CHUNKS} chunks" in r.stdout, r.stdout
