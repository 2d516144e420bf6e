"""The numerical environment is part of a store's provenance (issue 22, B4): jax and jaxlib,
XLA_FLAGS, the ISA XLA:CPU compiles for and the precision are recorded in the store's
attributes, one line per run; a resume under another XLA_FLAGS (a real one: the ISA capped at
SSE4_2) is refused with exit 2 naming each key and both values, and with --allow-mixed it
computes, the store is marked mixed and `sweep status` and `sweep status --verify` say so; a
worker in another environment than the store's is refused, and a task refuses a worker of
another environment than its run's."""

from __future__ import annotations

import shutil
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from sweep.config import load_config
from sweep.engine.environment import (
    ATTR,
    KEYS,
    MIXED_ATTR,
    RUNS_ATTR,
    EnvironmentMismatch,
    check_worker,
    environment,
    expectation,
    instruction_set,
    parse_line,
    process_environment,
)
from sweep.engine.execute import run_sweep
from sweep.engine.records import Records, pack, unpack
from sweep.engine.status import status_text
from sweep.store import Grid, chunk_file, refresh_metadata, update_root_attrs
from tests._cli import env, snapshot, sweep
from tests._configs import tiny_sweep
from tests._contract import values_of

SSE = "--xla_cpu_max_isa=SSE4_2"


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("numerics")
    (d / "tiny.toml").write_text(tiny_sweep())
    return d


@pytest.fixture(scope="module")
def cfg(work):
    return load_config(work / "tiny.toml")


@pytest.fixture(scope="module")
def made(work, cfg, client) -> Path:
    """A finished store, computed by the workers of the test's cluster (this environment)."""
    store = work / "made.zarr"
    run_sweep(cfg, store, client=client, quiet=True)
    return store


def _damaged_copy(made: Path, store: Path, cfg) -> None:
    """A copy whose chunk 0 lost its t_stop file: a resume has a chunk to compute."""
    shutil.copytree(made, store)
    chunk_file(store, "t_stop", Grid.from_config(cfg).block_index(0)).unlink()


def test_a_store_records_the_environment_of_its_chunks(made, cfg):
    attrs = xr.open_zarr(made).attrs
    mine = environment(cfg)
    assert {k: attrs[ATTR[k]] for k in KEYS} == mine
    assert mine["precision"] == "float64" and mine["isa"].split()[0]  # the machine
    assert attrs[MIXED_ATTR] == 0
    assert [parse_line(x) for x in attrs[RUNS_ATTR]] == [mine]
    text = status_text(made)
    assert f"numerics         jax {mine['jax']}, jaxlib {mine['jaxlib']}, isa {mine['isa']}" in text
    assert "mixed" not in text


def test_a_resume_under_other_xla_flags_is_refused_unless_mixing_is_allowed(
    work, made, cfg, tmp_path
):
    """A real resume with XLA_FLAGS=--xla_cpu_max_isa=SSE4_2: exit 2 with one line naming the
    keys and both values, nothing changed; with --allow-mixed the damaged chunk is computed
    there and the store says it is mixed (attributes, status, verify)."""
    store = tmp_path / "s.zarr"
    _damaged_copy(made, store, cfg)
    before = snapshot(store)
    stored = environment(cfg)
    sse = env(XLA_FLAGS=SSE)
    args = ("run", work / "tiny.toml", "-o", store, "-q", "--workers=1")

    r = sweep(*args, cwd=tmp_path, env=sse)
    assert r.returncode == 2, r.stdout + r.stderr
    assert r.stderr.strip().count("\n") == 0, r.stderr
    assert f"xla_flags: store {stored['xla_flags']!r}, this run {SSE!r}" in r.stderr, r.stderr
    isa = f"{stored['isa'].split()[0]} SSE4_2"
    if stored["isa"] != isa:
        assert f"isa: store {stored['isa']!r}, this run {isa!r}" in r.stderr, r.stderr
    assert "--allow-mixed" in r.stderr
    assert snapshot(store) == before

    r = sweep(*args, "--allow-mixed", cwd=tmp_path, env=sse)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "the store is marked mixed" in r.stdout, r.stdout
    attrs = xr.open_zarr(store).attrs
    assert attrs[MIXED_ATTR] == 1
    assert {k: attrs[ATTR[k]] for k in KEYS} == stored  # the store's first environment
    runs = [parse_line(x) for x in attrs[RUNS_ATTR]]
    assert runs[0] == stored and runs[1]["xla_flags"] == SSE and runs[1]["isa"] == isa
    # the other chunks are the store's own
    grid = Grid.from_config(cfg)
    a, b = values_of(store), values_of(made)
    for c, region in grid.iter_regions():
        if c != 0:
            for name in b:
                np.testing.assert_array_equal(a[name][region], b[name][region], err_msg=name)
    assert np.all(a["done"] == 1)

    r = sweep("status", store, cwd=tmp_path)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "mixed            chunks of 2 numerical environments (" in r.stdout, r.stdout
    assert f"xla_flags {stored['xla_flags']!r} / {SSE!r}" in r.stdout, r.stdout
    r = sweep("status", store, "--verify", cwd=tmp_path)
    assert r.returncode == 0, r.stdout + r.stderr
    report = r.stdout[r.stdout.index("verify           ") :]
    assert "damaged          0 chunks" in report
    assert "mixed            chunks of 2 numerical environments" in report, r.stdout


def test_a_worker_in_another_environment_than_the_store_is_refused(made, cfg, client, tmp_path):
    """The store says its chunks were computed with another ISA: the workers of this run are
    refused (naming the worker, the key and both values) and compute nothing; with
    allow_mixed the chunk is computed and the store marked mixed."""
    store = tmp_path / "s.zarr"
    _damaged_copy(made, store, cfg)
    elsewhere = "x86_64 elsewhere"
    update_root_attrs(store, {ATTR["isa"]: elsewhere})
    refresh_metadata(store)  # a store made elsewhere: its manifest binds that record
    mine = environment(cfg)
    with pytest.raises(
        EnvironmentMismatch,
        match=rf"worker tcp://\S+ computes in another .*isa: store '{elsewhere}', worker "
        rf"'{mine['isa']}'",
    ):
        run_sweep(cfg, store, client=client, quiet=True)
    block = Grid.from_config(cfg).block_index(0)
    assert not chunk_file(store, "t_stop", block).exists()  # nothing computed
    report = run_sweep(cfg, store, client=client, quiet=True, allow_mixed=True)
    assert report.chunks_computed == 1
    assert xr.open_zarr(store).attrs[MIXED_ATTR] == 1


def test_a_task_refuses_a_worker_of_another_environment_at_no_cost(cfg):
    """Every task carries its run's environment; the worker compares it with its own, which
    it computes once per process (the comparison of a matching one costs microseconds)."""
    records = Records.from_config(cfg)
    other = replace(records, environment=(("isa", "x86_64 elsewhere"),))
    with pytest.raises(EnvironmentMismatch, match=r"isa: run 'x86_64 elsewhere', worker '"):
        unpack(pack(other))
    same = replace(records, environment=expectation(environment(cfg)))
    assert unpack(pack(same)).environment == same.environment
    assert unpack(pack(records)).environment == ()  # --allow-mixed: nothing checked
    assert process_environment() is process_environment()  # computed once per process
    t0 = time.perf_counter()
    for _ in range(1000):
        check_worker(same.environment)
    assert time.perf_counter() - t0 < 0.1


def test_the_instruction_set_is_the_cpus_tier_capped_by_xla_flags():
    avx512 = frozenset({"sse4_2", "avx", "avx2", "fma", "avx512f"})
    avx2 = frozenset({"sse4_2", "avx", "avx2", "fma"})
    assert instruction_set(avx512, "", "x86_64") == "x86_64 AVX512"
    assert instruction_set(avx512, SSE, "x86_64") == "x86_64 SSE4_2"
    assert instruction_set(avx512, "--xla_cpu_max_isa=avx2 --foo", "x86_64") == "x86_64 AVX2"
    assert instruction_set(avx2, "--xla_cpu_max_isa=AVX512", "x86_64") == "x86_64 AVX2"
    assert instruction_set(avx2 - {"fma"}, "", "x86_64") == "x86_64 AVX"
    assert instruction_set(frozenset({"asimd", "sve"}), "", "aarch64") == "aarch64 SVE"
