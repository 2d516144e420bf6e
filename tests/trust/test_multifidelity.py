"""Multi-fidelity sweeps: the full model's values wherever the full model ran, its labels on
>= 99 % of a small grid, the averaged values elsewhere; the untrusted set is the rule's
closure; resumes mid-pass reproduce an uninterrupted run value for value; fingerprints and
`sweep status`; dense batches whose padding changes nothing."""

from __future__ import annotations

import json
import math
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from sweep.config import ConfigError, load_config
from sweep.engine.batch import evaluate_points
from sweep.engine.execute import run_sweep
from sweep.engine.points import evaluate_batch, pad_width
from sweep.engine.records import Records, pack
from sweep.store import Grid, chunk_file
from sweep.trust.entropy import basin_entropy
from sweep.trust.multifidelity import FULL, Rule
from tests._cli import FAULTS, env, sigkill_when, start_sweep
from tests._cli import sweep as sweep_cli
from tests._configs import small_sweep
from tests._contract import Case, StoreContract, assert_same_store, chunk_files, values_of

#: the averaged screen (the coarse one: tests/trust/test_coarse_screen.py)
CONFIG = small_sweep(
    "multifidelity", t_end=6.0, chunk_points=60, extra='[multifidelity]\nscreen = "averaged"\n'
)


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("mf")
    (d / "mf.toml").write_text(CONFIG)
    return d


@pytest.fixture(scope="module")
def stores(work, client) -> dict[str, Path]:
    """The multi-fidelity store and the full and averaged sweeps of the same grid."""
    out = {}
    for kind in ("multifidelity", "full", "averaged"):
        cfg = load_config(work / "mf.toml", [f"model.kind='{kind}'"])
        store = work / f"{kind}.zarr"
        report = run_sweep(cfg, store, client=client, quiet=True)
        if kind == "multifidelity":
            out["report"] = report
        out[kind] = store
    return out


def test_full_values_where_the_full_model_ran_and_labels_on_99_percent(stores):
    mf, full, avg = (
        values_of(stores["multifidelity"]),
        values_of(stores["full"]),
        values_of(stores["averaged"]),
    )
    by_full = mf["decided_by"] == FULL
    assert set(np.unique(mf["decided_by"])) == {0, 1} and np.all(mf["done"] == 1)
    assert 0 < by_full.mean() < 0.6
    for name in full:
        if name == "done":
            continue
        a, f, v = mf[name], full[name], avg[name]
        np.testing.assert_array_equal(a[by_full], f[by_full], err_msg=name)
        np.testing.assert_array_equal(a[~by_full], v[~by_full], err_msg=name)
    np.testing.assert_array_equal(mf["success_averaged"], avg["success"])
    agree = np.mean(mf["success"] == full["success"])
    assert agree >= 0.99, agree
    # and the multi-fidelity map is better than the averaged one alone
    assert agree > np.mean(avg["success"] == full["success"])


def test_untrusted_set_is_the_rules_closure(stores, work):
    mf, full = values_of(stores["multifidelity"]), values_of(stores["full"])
    cfg = load_config(work / "mf.toml")
    grid = Grid.from_config(cfg)
    rule = Rule.from_config(cfg, grid)
    assert rule.seed_axes == (0, 1, 2) and rule.flood_axes == (0, 1, 2)
    assert rule.periodic == (2,)  # Delta0 over a full turn
    closure = rule.closure(mf["success_averaged"], full["success"])
    np.testing.assert_array_equal(mf["decided_by"] == FULL, closure)
    seeds = rule.seed(mf["success_averaged"])
    assert closure.sum() > seeds.sum()  # the flood added points here
    report = stores["report"].full_pass
    assert report.untrusted == closure.sum() and report.seeds == seeds.sum()
    changed = closure & (mf["success_averaged"] != full["success"])
    assert report.disagree == np.count_nonzero(changed)
    # dense batches: far fewer tasks than the chunks the untrusted points lie in
    touched = {c for c, r in grid.iter_regions() if closure[r].any()}
    assert report.batches <= math.ceil(report.computed / grid.capacity) + len(report.rounds)
    assert report.batches < len(touched)


def _same(a: Path, b: Path) -> None:
    da, db = values_of(a), values_of(b)
    assert set(da) == set(db)
    for v in da:
        np.testing.assert_array_equal(da[v], db[v], err_msg=v, strict=True)


def _epoch(store: Path) -> str:
    """The store's epoch: the test commits as the run that owns the store would."""
    from sweep.store import commit_lock, read_epoch

    with commit_lock(store) as fd:
        return read_epoch(fd)


def _drop(store: Path, grid: Grid, names, chunks) -> None:
    """Delete the chunk files of ``names`` in ``chunks`` (what a run had not committed)."""
    from sweep.store import chunk_file

    for c in chunks:
        for name in names:
            chunk_file(store, name, grid.block_index(c)).unlink(missing_ok=True)


def test_resume_in_the_full_pass_is_identical(stores, work, client):
    """The state a run leaves when killed after a checkpoint of its full pass: every
    averaged chunk committed, half of the full-model points committed (their metrics and
    decided_by = full), the others still holding the averaged values, no chunk final."""
    from sweep.store import open_group, write_chunk_fenced

    store = work / "resume_full.zarr"
    shutil.copytree(stores["multifidelity"], store)
    cfg = load_config(work / "mf.toml")
    grid = Grid.from_config(cfg)
    mf, avg = values_of(store), values_of(stores["averaged"])
    full_pts = mf["decided_by"] == FULL
    lost = np.zeros(grid.shape, bool)
    lost.flat[np.flatnonzero(full_pts)[::2]] = True
    kept = full_pts & ~lost
    names = [m.name for m in Records.from_config(cfg).metrics]
    _drop(store, grid, ("decided_by", "done"), grid.chunk_ids())
    epoch = _epoch(store)
    g = open_group(store)
    for c, r in grid.iter_regions():
        if not full_pts[r].any():
            continue
        blocks = {n: np.where(lost[r], avg[n][r], np.asarray(g[n][r])) for n in names}
        blocks["decided_by"] = np.where(kept[r], FULL, 255).astype(np.uint8)
        write_chunk_fenced(store, grid.block_index(c), r, blocks, epoch, last="decided_by")
    r = sweep_cli("status", store, "--verify", cwd=work)
    assert r.returncode == 0, r.stdout + r.stderr  # staged chunks are no damage
    assert f"staged           {grid.n_chunks} chunks" in r.stdout, r.stdout
    report = run_sweep(cfg, store, client=client, quiet=True)
    assert report.chunks_computed == 0 and report.full_pass.computed == lost.sum()
    _same(store, stores["multifidelity"])


def test_resume_in_the_averaged_pass_is_identical(stores, work, client):
    """Killed in the averaged pass: chunks 0 and 7 never committed, nothing of the full pass."""
    store = work / "resume_avg.zarr"
    shutil.copytree(stores["multifidelity"], store)
    cfg = load_config(work / "mf.toml")
    grid = Grid.from_config(cfg)
    names = [v for v in values_of(store) if v not in ("decided_by", "done")]
    _drop(store, grid, names, (0, 7))
    _drop(store, grid, ("decided_by", "done"), grid.chunk_ids())
    report = run_sweep(cfg, store, client=client, quiet=True)
    assert sorted(s["chunk"] for s in report.computed) == [0, 7]
    assert report.full_pass.computed == report.full_pass.untrusted
    _same(store, stores["multifidelity"])


#: every full-model result committed as it comes back (not in config_sha256)
EVERY_RESULT = ("--set", "multifidelity.checkpoint_s=0")


class TestMultifidelityContract(StoreContract):
    """The store contract (tests/_contract.py) for a multi-fidelity sweep, killed in its
    averaged pass (the commits counted by success_averaged, the first pass's last write);
    and killed in its full pass, then a staged chunk damaged (B3)."""

    @pytest.fixture
    def case(self, work, stores) -> Case:
        n = Grid.from_config(load_config(work / "mf.toml")).n_chunks
        return Case(work, ("run", "mf.toml"), stores["multifidelity"], n, "success_averaged")

    def test_a_staged_chunk_damaged_after_a_kill_in_the_full_pass_is_recomputed_whole(
        self, case: Case, tmp_path: Path
    ):
        """B3: SIGKILL once the full pass has committed full-model points (each batch waits
        1 s: the fault preload; the flood's batch is submitted before the first results are
        committed, so the kill lands before the final commits), then a metric chunk file of
        a staged chunk holding full-model points truncated, and one of another such chunk
        deleted. The resume
        computes those chunks' averaged pass again and their decided_by marks with it (the
        full model decides their points again): the store equals the undisturbed one and
        `sweep status --verify` finds it sound."""
        store = tmp_path / "killed.zarr"
        marks = tmp_path / "marks"
        marks.mkdir()
        slow = env(
            MAGPEND_TEST_FAULTS=json.dumps({"marks": str(marks), "batch_delay_s": 1.0}),
            DASK_DISTRIBUTED__WORKER__PRELOAD=json.dumps([str(FAULTS)]),
        )
        args = (*case.command, *EVERY_RESULT, "-o", store, "-q")
        proc = start_sweep(
            *args, "--workers=1", cwd=case.folder, log=tmp_path / "killed.log", extra_env=slow
        )
        sigkill_when(proc, lambda: chunk_files(store, "decided_by") >= 1, 240, "full commits")
        assert chunk_files(store, "done") == 0, "killed after the final commits"

        grid = Grid.from_config(load_config(case.folder / "mf.toml"))
        decided = values_of(store)["decided_by"]
        staged = [c for c, r in grid.iter_regions() if np.any(decided[r] == FULL)]
        assert staged, "no full-model point committed at the kill"
        cut = chunk_file(store, "E_end", grid.block_index(staged[0]))
        cut.write_bytes(cut.read_bytes()[:-5])  # a write cut short
        if len(staged) > 1:
            chunk_file(store, "t_reach", grid.block_index(staged[-1])).unlink()

        r = sweep_cli(*args, cwd=case.folder)
        assert r.returncode == 0, r.stdout + r.stderr
        assert_same_store(store, case.finished)
        r = sweep_cli("status", store, "--verify", cwd=tmp_path)
        assert r.returncode == 0, r.stdout + r.stderr
        assert "damaged          0 chunks" in r.stdout and "staged           0 chunks" in r.stdout


def test_finished_store_is_left_alone_and_other_rules_are_refused(stores, work, client):
    store = stores["multifidelity"]
    before = {p: p.stat().st_mtime_ns for p in store.rglob("*") if p.is_file()}
    cfg = load_config(work / "mf.toml")
    report = run_sweep(cfg, store, client=client, quiet=True)
    assert report.chunks_computed == 0 and report.full_pass is None
    assert {p: p.stat().st_mtime_ns for p in store.rglob("*") if p.is_file()} == before
    other = load_config(work / "mf.toml", ["multifidelity.seed_dims=['P0']"])
    assert other.fingerprint() != cfg.fingerprint()
    with pytest.raises(ConfigError, match=r"multifidelity\.seed_dims"):
        run_sweep(other, store, client=client, quiet=True)
    with pytest.raises(ConfigError, match=r"model\.kind"):
        run_sweep(load_config(work / "mf.toml", ["model.kind='full'"]), store, client=client)


def test_status_entropy_and_config_errors(stores, work):
    r = sweep_cli("status", stores["multifidelity"], "--entropy", "--box", "3", cwd=work)
    assert r.returncode == 0, r.stderr
    assert "multifidelity: averaged (envelope) where trusted" in r.stdout
    assert "averaged pass    480 / 480 points" in r.stdout
    # the metric table's name column is as wide as its longest name (success_averaged)
    assert "decided by the full model" in r.stdout
    assert re.search(r"^  decided_by +averaged", r.stdout, re.M), r.stdout
    # one entropy line per (i0, eta) slice, its S_b the one of the stored map
    success = xr.open_zarr(stores["multifidelity"])["success"].values
    table = r.stdout[r.stdout.index("basin entropy of 'success'") :].splitlines()[2:]
    rows = [x.split() for x in table if x.strip()]
    assert len(rows) == 4
    for row in rows:
        i = [0.1, 0.35].index(float(row[0]))
        j = [0.2, 1.0].index(float(row[1]))
        e = basin_entropy(success[..., i, j], box=3, periodic=(2,))
        assert float(row[2]) == pytest.approx(e.S_b, abs=5e-4)
    r = sweep_cli("status", stores["multifidelity"], "--entropy", "--box", "1", cwd=work)
    assert r.returncode == 2 and "N >= 2" in r.stderr
    r = sweep_cli("run", work / "mf.toml", "--set", "multifidelity.seed_dims=['x']", "-o",
                  work / "bad.zarr", cwd=work)  # fmt: skip
    assert r.returncode == 2 and not (work / "bad.zarr").exists()
    assert r.stderr.strip().count("\n") == 0
    assert "multifidelity.seed_dims" in r.stderr and "allowed: E0, P0, Delta0" in r.stderr
    r = sweep_cli("run", work / "mf.toml", "--set", "multifidelity.ratio=2", cwd=work)
    assert r.returncode == 2 and "multifidelity.ratio" in r.stderr
    # the limits count the full pass's steps (t_end / dt), not the averaged pass's
    r = sweep_cli("run", work / "mf.toml", "--set", "integrator.dt=5e-7", "-o",
                  work / "bad.zarr", cwd=work)  # fmt: skip
    assert r.returncode == 2 and not (work / "bad.zarr").exists(), r.stderr
    assert "integrator.dt" in r.stderr and "limits.max_steps" in r.stderr, r.stderr


def test_a_full_model_config_ignores_the_multifidelity_section(work):
    plain = load_config(work / "mf.toml", ["model.kind='full'"])
    tuned = load_config(work / "mf.toml", ["model.kind='full'", "multifidelity.flood_dims=['E0']"])
    assert plain.fingerprint() == tuned.fingerprint()
    # for a multi-fidelity config the rule is part of the fingerprint, the checkpoint not
    mf = load_config(work / "mf.toml")
    every = load_config(work / "mf.toml", ["multifidelity.checkpoint_s=5.0"])
    assert every.fingerprint() == mf.fingerprint()
    rule = load_config(work / "mf.toml", ["multifidelity.flood_dims=['E0']"])
    assert rule.fingerprint() != mf.fingerprint()


def test_dead_lane_padding_changes_no_value(work):
    cfg = load_config(work / "mf.toml", ["model.kind='full'", "integrator.t_end=2.0"])
    coords = cfg.grid_coords()
    mesh = np.meshgrid(*coords.values(), indexing="ij")
    pts = {k: m.reshape(-1)[5:16] for k, m in zip(coords, mesh, strict=True)}
    blob = pack(Records.from_config(cfg))
    assert pad_width(11, 4096) == 64 and pad_width(4096, 4096) == 4096
    padded = evaluate_batch(cfg, pts, 64, blob)
    plain = evaluate_points(cfg, pts)
    for k in plain:
        np.testing.assert_array_equal(padded[k], plain[k], err_msg=k)


def test_certify_recomputes_each_point_with_the_model_that_decided_it(stores, work, client):
    from sweep.trust.certify import run_certify

    store = work / "certify_mf.zarr"
    shutil.copytree(stores["multifidelity"], store)
    report = run_certify(store, fraction=0.2, seed=1, client=client)
    assert report.checked == 96
    assert set(report.steps) == {
        "full dt/2", "full friction_eps/2", "averaged dt/2", "averaged friction_eps/2"
    }  # fmt: skip
    assert "averaged_dt = 0.05 s" in report.steps["averaged dt/2"]
    assert "dt = 0.0005 s" in report.steps["full dt/2"]
    # the same points certified in the full and averaged stores give the same verdicts
    decided = xr.open_zarr(store)["decided_by"].values.reshape(-1)[report.index]
    for kind, flag in (("full", 1), ("averaged", 0)):
        twin = work / f"certify_{kind}.zarr"
        shutil.copytree(stores[kind], twin)
        pick = report.index[decided == flag]
        other = run_certify(twin, fraction=1.0, client=client)
        np.testing.assert_array_equal(
            other.certified[np.searchsorted(other.index, pick)],
            report.certified[decided == flag],
        )
