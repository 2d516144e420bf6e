"""The store contract, written once and run for every product (as xarray's backend test base
classes are): a run SIGKILLed mid-way resumes to the undisturbed store, value for value, and a
rerun of a finished store changes no file; a damaged chunk, or a chunk file copied over
another chunk of its variable, is found by `sweep status --verify` and `sweep repair` restores
the undisturbed store, computing only that chunk; a deleted folder (a coordinate's) is
restored from the manifest, computing nothing.

A product's test module subclasses `StoreContract` and gives it a ``case`` fixture (a `Case`:
the command, the folder of its config and an undisturbed store of it, made by that module's
own fixtures so no store is computed twice). Its hooks add the checks only that product can
make: `check_partial` on the store the kill left, `while_running` while the killed run is
still under way, `check_resume` on the resume's output.
"""

from __future__ import annotations

import json
import re
import shutil
import signal
import subprocess
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import xarray as xr

from tests._cli import FAULTS, env, sigkill_when, snapshot, start_sweep, sweep


@dataclass(frozen=True)
class Case:
    """One product under the contract.

    ``command``: the `sweep` command and its config (relative to ``folder``), to which the
    contract adds ``-o STORE``; ``finished``: an undisturbed store of that command;
    ``n_chunks``: the chunks of its grid; ``progress``: the variable whose chunk files count
    the commits made so far (the one each commit writes last); ``damaged``: a data variable
    whose chunk file the damage test cuts short.
    """

    folder: Path
    command: tuple[str, ...]
    finished: Path
    n_chunks: int
    progress: str = "done"
    damaged: str = "t_reach"


def chunk_paths(store: Path, name: str) -> list[Path]:
    """The chunk files of variable ``name`` of ``store`` on disk, sorted (none before it
    exists): every file of its folder but its ``zarr.json``, whatever the key encoding."""
    folder = store / name
    if not folder.is_dir():
        return []
    return sorted(p for p in folder.rglob("*") if p.is_file() and p.name != "zarr.json")


def chunk_files(store: Path, name: str) -> int:
    """How many chunk files variable ``name`` of ``store`` has on disk."""
    return len(chunk_paths(store, name))


def values_of(store: Path) -> dict[str, np.ndarray]:
    """Every data variable of ``store``, as stored (fill values not masked)."""
    ds = xr.open_zarr(store, mask_and_scale=False)
    return {v: ds[v].values for v in ds.data_vars}


def assert_same_store(store: Path, want: Path) -> None:
    """``store`` holds exactly the variables and values of ``want``, dtypes included."""
    a, b = values_of(store), values_of(want)
    assert set(a) == set(b), set(a) ^ set(b)
    for name in b:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name, strict=True)


class StoreContract:
    """Kill / resume / verify / repair: the tests every product's store must pass."""

    #: each chunk commit waits this long (a fault preload that costs no CPU): the kill lands
    #: while the run is under way, whatever the machine's speed
    commit_delay_s = 0.25
    #: commits of ``Case.progress`` to wait for before the kill
    kill_after = 2

    # -- hooks --------------------------------------------------------------------------------

    def while_running(self, case: Case, store: Path, proc: subprocess.Popen) -> None:
        """Called once the run to be killed has made its ``kill_after`` commits."""

    def check_partial(self, case: Case, store: Path, committed: int) -> None:
        """The store the kill left: some chunks committed, not all; every variable reads."""
        assert 1 <= committed < case.n_chunks, f"{committed} of {case.n_chunks} at the kill"
        ds = xr.open_zarr(store)
        assert not bool((ds.done == 1).all()), "every point done before the kill"
        for name in ds.data_vars:
            ds[name].values  # noqa: B018 (every variable decodes)

    def check_resume(self, case: Case, stdout: str, committed: int) -> None:
        """The resume's output (``-q``): it says what was already there."""
        assert "already done" in stdout or "already in the store" in stdout, stdout

    # -- the contract -------------------------------------------------------------------------

    def test_a_killed_run_resumes_to_the_undisturbed_store(self, case: Case, tmp_path: Path):
        store = tmp_path / "killed.zarr"
        marks = tmp_path / "marks"
        marks.mkdir()
        slow = env(
            MAGPEND_TEST_FAULTS=json.dumps({"marks": str(marks), "delay_s": self.commit_delay_s}),
            DASK_DISTRIBUTED__WORKER__PRELOAD=json.dumps([str(FAULTS)]),
        )
        args = (*case.command, "-o", store, "-q")
        proc = start_sweep(
            *args, "--workers=1", cwd=case.folder, log=tmp_path / "killed.log", extra_env=slow
        )
        sigkill_when(
            proc,
            lambda: chunk_files(store, case.progress) >= self.kill_after,
            240,
            f"{self.kill_after} commits of {case.progress}",
            before_kill=lambda: self.while_running(case, store, proc),
        )
        assert proc.returncode == -signal.SIGKILL
        committed = chunk_files(store, case.progress)
        self.check_partial(case, store, committed)

        r = sweep(*args, cwd=case.folder)
        assert r.returncode == 0, r.stdout + r.stderr
        self.check_resume(case, r.stdout, committed)
        assert not list(store.rglob("*.partial"))
        assert_same_store(store, case.finished)
        r = sweep("status", store, "--verify", cwd=tmp_path)
        assert r.returncode == 0, r.stdout + r.stderr
        assert "damaged          0 chunks" in r.stdout, r.stdout

        # finished: a rerun has nothing to do and changes no file
        before = snapshot(store)
        r = sweep(*args[:-1], cwd=case.folder)  # without -q: it says so
        assert r.returncode == 0, r.stdout + r.stderr
        assert "nothing to do" in r.stdout, r.stdout
        assert snapshot(store) == before

    def test_a_damaged_chunk_is_found_and_repaired_to_the_undisturbed_store(
        self, case: Case, tmp_path: Path
    ):
        store = tmp_path / "damaged.zarr"
        shutil.copytree(case.finished, store)
        victim = chunk_paths(store, case.damaged)[0]
        victim.write_bytes(victim.read_bytes()[:-5])  # a write cut short

        r = sweep("status", store, "--verify", cwd=tmp_path)
        assert r.returncode == 1, r.stdout + r.stderr
        assert "damaged          1 chunks" in r.stdout, r.stdout
        assert re.search(rf"chunk \d+ .*{case.damaged}: unreadable", r.stdout), r.stdout

        r = sweep("repair", store, "-q", cwd=tmp_path)
        assert r.returncode == 0, r.stdout + r.stderr
        assert "1 damaged chunks recomputed" in r.stdout, r.stdout
        assert_same_store(store, case.finished)
        r = sweep("status", store, "--verify", cwd=tmp_path)
        assert r.returncode == 0 and "damaged          0 chunks" in r.stdout, r.stdout

    def test_a_chunk_in_another_place_and_a_deleted_folder_are_repaired(
        self, case: Case, tmp_path: Path
    ):
        store = tmp_path / "moved.zarr"
        shutil.copytree(case.finished, store)
        files = chunk_paths(store, case.damaged)
        src = files[0]
        dst = next(p for p in files[1:] if p.read_bytes() != src.read_bytes())
        shutil.copyfile(src, dst)  # decodes, plausible: only its place is wrong
        shutil.rmtree(store / "E0")  # a whole folder: a coordinate's

        r = sweep("status", store, "--verify", cwd=tmp_path)
        assert r.returncode == 1, r.stdout + r.stderr
        assert "E0/: variable folder missing" in r.stdout, r.stdout
        assert "damaged          1 chunks" in r.stdout, r.stdout
        assert re.search(rf"chunk \d+ .*{case.damaged}: bytes of another place", r.stdout)

        r = sweep("repair", store, "-q", cwd=tmp_path)
        assert r.returncode == 0, r.stdout + r.stderr
        assert "E0/zarr.json restored from the manifest" in r.stdout, r.stdout
        assert "1 damaged chunks recomputed" in r.stdout, r.stdout
        assert_same_store(store, case.finished)
        np.testing.assert_array_equal(
            xr.open_zarr(store).E0.values, xr.open_zarr(case.finished).E0.values, strict=True
        )
        r = sweep("status", store, "--verify", cwd=tmp_path)
        assert r.returncode == 0 and "damaged          0 chunks" in r.stdout, r.stdout
