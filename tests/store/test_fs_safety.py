"""File system safety (issue 22, B12 and B13): nothing inside a store is deleted or renamed
through a symbolic link, a store path that is a link to another file system is created,
resumed and overwritten there (the template's temporary sibling beside the link's target), a
dangling link or a mount point is refused with exit 2 and one line.

Real links in temporary folders; "another file system" is /dev/shm (a tmpfs) where it is one
other than the test's temporary folder (the tests that need it are skipped otherwise)."""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import pytest

from sweep.config import ConfigError, load_config
from sweep.engine.execute import run_sweep
from sweep.store import STAGING_NAME, Grid, UnsafeStore, chunk_file, temp_sibling
from tests._cli import snapshot, sweep
from tests._configs import tiny_sweep
from tests._contract import assert_same_store

TINY = tiny_sweep()


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("fs")
    (d / "tiny.toml").write_text(TINY)
    return d


@pytest.fixture(scope="module")
def cfg(work):
    return load_config(work / "tiny.toml")


@pytest.fixture(scope="module")
def finished(work, cfg, client) -> Path:
    store = work / "finished.zarr"
    run_sweep(cfg, store, client=client, quiet=True)
    return store


def _damaged_copy(finished: Path, store: Path, cfg) -> None:
    """A copy of the finished store whose chunk 0 lost its t_stop file: a resume recomputes it
    (clears the staging folder, stages and renames)."""
    shutil.copytree(finished, store)
    chunk_file(store, "t_stop", Grid.from_config(cfg).block_index(0)).unlink()


@pytest.fixture
def shm(tmp_path):
    """A fresh folder on /dev/shm, on another file system than ``tmp_path`` (else skipped)."""
    if not Path("/dev/shm").is_dir():
        pytest.skip("no /dev/shm on this machine")
    folder = Path(tempfile.mkdtemp(dir="/dev/shm", prefix="magpend-test-fs-"))
    try:
        if os.stat(folder).st_dev == os.stat(tmp_path).st_dev:
            pytest.skip("/dev/shm is on the file system of the temporary folder here")
        yield folder
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def _victim(folder: Path) -> Path:
    """A folder of files unrelated to any store."""
    folder.mkdir()
    (folder / "keep.txt").write_text("unrelated")
    (folder / "sub").mkdir()
    (folder / "sub" / "data.bin").write_bytes(b"\x00\x01")
    return folder


@pytest.mark.parametrize("where", ["same file system", "another file system"])
def test_a_linked_staging_folder_is_replaced_and_its_target_untouched(
    where, work, cfg, finished, client, tmp_path, request
):
    """B13: `.sweep.staging` a symbolic link to another folder; the resume removes the link
    (not what it points to), stages in a real folder of the store and repairs the chunk."""
    base = request.getfixturevalue("shm") if where == "another file system" else tmp_path
    victim = _victim(base / "victim")
    before = snapshot(victim)
    store = tmp_path / "s.zarr"
    _damaged_copy(finished, store, cfg)
    shutil.rmtree(store / STAGING_NAME, ignore_errors=True)
    (store / STAGING_NAME).symlink_to(victim, target_is_directory=True)

    report = run_sweep(cfg, store, client=client, quiet=True)
    assert report.repaired == [0] and report.chunks_computed == 1
    assert snapshot(victim) == before and sorted(os.listdir(victim)) == ["keep.txt", "sub"]
    assert not (store / STAGING_NAME).is_symlink()
    assert_same_store(store, finished)


def test_a_linked_variable_folder_is_refused_and_its_target_untouched(
    work, cfg, finished, client, tmp_path
):
    """A variable folder of a store that is a link: a resume would delete and rename chunk
    files there; it is refused (exit 2's ConfigError) before anything changes."""
    store = tmp_path / "s.zarr"
    _damaged_copy(finished, store, cfg)
    elsewhere = tmp_path / "E_end-elsewhere"
    (store / "E_end").rename(elsewhere)
    (store / "E_end").symlink_to(elsewhere, target_is_directory=True)
    before, store_before = snapshot(elsewhere), snapshot(store)
    with pytest.raises(UnsafeStore, match=r"'E_end' is a symbolic link"):
        run_sweep(cfg, store, client=client, quiet=True)
    assert snapshot(elsewhere) == before
    assert snapshot(store) == store_before


def test_a_store_linked_to_another_file_system_is_created_and_overwritten_there(
    work, cfg, finished, client, tmp_path, shm
):
    """B12: the store path a link to a folder on another file system. A dangling link is
    exit 2 with one line; an empty target folder becomes the store; --overwrite with another
    config replaces it in place (the link stays a link), and files beside the target stay."""
    target = shm / "real.zarr"
    (shm / "unrelated.txt").write_text("keep")
    link = tmp_path / "s.zarr"
    link.symlink_to(target, target_is_directory=True)

    r = sweep("run", work / "tiny.toml", "-o", link, "-q", cwd=tmp_path)
    assert r.returncode == 2, r.stdout + r.stderr
    assert r.stderr.strip().count("\n") == 0, r.stderr
    assert "a symbolic link to" in r.stderr and "does not exist" in r.stderr, r.stderr
    assert not target.exists()

    target.mkdir()
    other = load_config(work / "tiny.toml", ["integrator.t_end=2.0"])
    run_sweep(other, link, client=client, quiet=True)
    run_sweep(cfg, link, client=client, quiet=True, overwrite=True)
    assert link.is_symlink() and target.is_dir()
    assert_same_store(link, finished)
    assert (shm / "unrelated.txt").read_text() == "keep"
    assert sorted(p.name for p in shm.iterdir()) == ["real.zarr", "unrelated.txt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.zarr"]  # no temporary left
    # and a resume of a damaged chunk there repairs it in place
    chunk_file(link, "t_stop", Grid.from_config(cfg).block_index(0)).unlink()
    report = run_sweep(cfg, link, client=client, quiet=True)
    assert report.repaired == [0]
    assert_same_store(link, finished)


def test_a_mount_point_store_is_refused_before_anything_is_made():
    """No temporary sibling can be renamed into a mount point: refused (exit 2's ConfigError)."""
    dev_shm = Path("/dev/shm")
    if not dev_shm.is_dir() or os.stat(dev_shm).st_dev == os.stat(dev_shm.parent).st_dev:
        pytest.skip("/dev/shm is no mount point here")
    before = set(os.listdir(dev_shm.parent))
    with pytest.raises(ConfigError, match=r"is a mount point"):
        temp_sibling(dev_shm)
    assert set(os.listdir(dev_shm.parent)) == before
