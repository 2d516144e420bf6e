"""The manifest binds every byte of a store to its place (issue 22, item 1): a chunk file in
another place, a flipped coordinate, a damaged root document, altered array metadata, an
edited config or t_end attribute, a deleted variable folder. Each damage ends in an exact
repair (the store equal to the undisturbed one), a clear refusal (exit 2 naming the damage)
or reported damage (exit 1), never a clean verify over wrong values.

One small finished store (8 chunks) is made once by the CLI; each case damages a copy.
`sweep status --verify` and refused `sweep run`s run in this process through the CLI's entry
point (``sweep.cli.main``, the same code as the console script); repairs that compute, and
the trust tools, run as `sweep` processes.
"""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from sweep import cli
from sweep.store import chunk_file
from tests._cli import snapshot, sweep
from tests._contract import assert_same_store

#: 32 points in 8 chunks of (1, 1, 2, 2, 1): blocks (2, 2, 2, 1, 1)
TINY = """\
[model]
kind = "full"
magnets = "small"

[control]
law = "feedback_decay"

[integrator]
dt = 1e-3
t_end = 3.0

[grid]
E0 = [8.0, 16.0]
P0 = [-0.6, 0.6]
Delta0 = {start = 0.0, stop = 6.283185307179586, num = 4, endpoint = false}
i0 = [0.1, 0.35]
eta = [0.2]

[run]
chunk_points = 4
"""
N_CHUNKS = 8
#: the store's manifest folder (sweep.store.MANIFEST_NAME)
MANIFEST_NAME = ".sweep.manifest"


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("manifest")
    (d / "tiny.toml").write_text(TINY)
    return d


@pytest.fixture(scope="module")
def finished(work) -> Path:
    """An undisturbed store of TINY, made by the CLI."""
    r = sweep("run", "tiny.toml", "-o", "finished.zarr", "-q", "--workers=1", cwd=work)
    assert r.returncode == 0, r.stdout + r.stderr
    return work / "finished.zarr"


@pytest.fixture
def store(finished, tmp_path) -> Path:
    """A copy of the finished store, to damage."""
    out = tmp_path / "s.zarr"
    shutil.copytree(finished, out)
    return out


def main(capsys, *args) -> tuple[int, str]:
    """`sweep ARGS` through the CLI's entry point in this process: (exit code, output)."""
    capsys.readouterr()
    rc = cli.main([str(a) for a in args])
    out = capsys.readouterr()
    return rc, out.out + out.err


def verify(capsys, store: Path) -> tuple[int, str]:
    return main(capsys, "status", store, "--verify")


def assert_sound(capsys, store: Path, finished: Path) -> None:
    """The store equals the undisturbed one (values, coordinates, root attributes but the
    provenance of a rebuilt root) and verifies clean."""
    assert_same_store(store, finished)
    a, b = xr.open_zarr(store), xr.open_zarr(finished)
    for d in b.coords:
        np.testing.assert_array_equal(a[d].values, b[d].values, err_msg=d, strict=True)
    rc, out = verify(capsys, store)
    assert rc == 0, out
    assert "metadata         0 documents damaged" in out and "damaged          0 chunks" in out


def refused_run(capsys, work: Path, store: Path) -> str:
    """`sweep run` of the store's config refuses it (exit 2, one line), computing nothing."""
    before = snapshot(store)
    rc, out = main(capsys, "run", work / "tiny.toml", "-o", store, "-q")
    assert rc == 2, out
    assert "complete" not in out and "Traceback" not in out, out
    assert snapshot(store) == before
    return out


def repair(store: Path, *args: str) -> str:
    r = sweep("repair", store, "-q", *args, cwd=store.parent)
    assert r.returncode == 0, r.stdout + r.stderr
    return r.stdout + r.stderr


def root(store: Path) -> dict:
    return json.loads((store / "zarr.json").read_text())


def write_root(store: Path, doc: dict) -> None:
    (store / "zarr.json").write_text(json.dumps(doc, indent=2))


# -- B1: a chunk file in another place -----------------------------------------------------


def test_a_chunk_file_in_another_place_is_found_and_recomputed(capsys, store, finished):
    def f(name: str, block: tuple[int, ...]) -> Path:
        return chunk_file(store, name, block)

    moves = [  # same variable, another chunk (6); the same chunk (0) of another variable
        (f("t_reach", (0, 0, 0, 0, 0)), f("t_reach", (1, 1, 0, 0, 0))),
        (f("P_min", (0, 0, 0, 0, 0)), f("P_max", (0, 0, 0, 0, 0))),
    ]
    for src, dst in moves:
        assert src.read_bytes() != dst.read_bytes(), (src, dst)
        shutil.copyfile(src, dst)
    rc, out = verify(capsys, store)
    assert rc == 1, out
    assert re.search(r"^  chunk 6 .*t_reach: bytes of another place", out, re.M), out
    assert re.search(r"^  chunk 0 .*P_max: bytes of another place", out, re.M), out

    manifest = store / MANIFEST_NAME
    # chunk 2's digests copied over chunk 3's; chunk 5's deleted, its E_end from chunk 4
    shutil.copyfile(manifest / "c.0.1.0.0.0.json", manifest / "c.0.1.1.0.0.json")
    (manifest / "c.1.0.1.0.0.json").unlink()
    shutil.copyfile(f("E_end", (1, 0, 0, 0, 0)), f("E_end", (1, 0, 1, 0, 0)))

    rc, out = verify(capsys, store)
    assert rc == 1, out
    assert re.search(r"^  chunk 6 .*t_reach: bytes of another place", out, re.M), out
    assert re.search(r"^  chunk 0 .*P_max: bytes of another place", out, re.M), out
    assert re.search(r"^  chunk 3 .*digests of chunk c\.0\.1\.0\.0\.0, not c\.0\.1\.1", out, re.M)
    assert re.search(r"^  chunk 5 .*no digest binds it to its place", out, re.M), out
    assert "damaged          4 chunks" in out, out

    out = repair(store)
    assert sorted(int(c) for c in re.findall(r"^chunk (\d+) done", out, re.M)) == [0, 3, 5, 6]
    assert "4 damaged chunks recomputed" in out, out
    assert_sound(capsys, store, finished)


# -- B2: a flipped coordinate chunk --------------------------------------------------------


def test_a_flipped_coordinate_is_found_and_restored(capsys, work, store, finished):
    coord = next(
        p for p in sorted((store / "E0").rglob("*")) if p.is_file() and p.name != "zarr.json"
    )
    data = bytearray(coord.read_bytes())
    data[len(data) // 2] ^= 0x04
    coord.write_bytes(bytes(data))
    key = coord.relative_to(store).as_posix()

    rc, out = verify(capsys, store)
    assert rc == 1, out
    assert f"{key}: coordinate chunk differs from the manifest" in out, out
    assert "metadata are damaged" in refused_run(capsys, work, store)

    out = repair(store)
    assert f"{key} restored from the manifest" in out, out
    assert "0 damaged chunks recomputed" in out and "nothing to do" in out, out
    assert coord.read_bytes() == (finished / key).read_bytes()
    assert_sound(capsys, store, finished)


# -- B6: a deleted variable folder ---------------------------------------------------------


def test_a_deleted_done_folder_is_rebuilt_from_the_data(capsys, work, store, finished):
    shutil.rmtree(store / "done")
    rc, out = main(capsys, "status", store)
    assert rc == 0 and "Traceback" not in out, out
    rc, out = verify(capsys, store)
    assert rc == 1, out
    assert "done/: variable folder missing" in out, out
    assert "metadata are damaged" in refused_run(capsys, work, store)

    out = repair(store)
    assert "done/zarr.json restored from the manifest" in out, out
    assert f"0 damaged chunks recomputed, {N_CHUNKS} done blocks rebuilt" in out, out
    assert_sound(capsys, store, finished)


def test_a_deleted_data_folder_is_recomputed(capsys, store, finished):
    shutil.rmtree(store / "t_stop")
    rc, out = verify(capsys, store)
    assert rc == 1, out
    assert "t_stop/: variable folder missing" in out, out
    assert f"damaged          {N_CHUNKS} chunks" in out and "t_stop: chunk file missing" in out

    out = repair(store)
    assert f"{N_CHUNKS} damaged chunks recomputed" in out, out
    assert_sound(capsys, store, finished)


# -- B7: a damaged root document -----------------------------------------------------------


def test_an_unreadable_root_is_reported_and_restored(capsys, work, store, finished):
    data = bytearray((store / "zarr.json").read_bytes())
    data[0] ^= 0x01  # "{" -> "z": no JSON any more
    (store / "zarr.json").write_bytes(bytes(data))

    rc, out = verify(capsys, store)
    assert rc == 1, out
    assert "zarr.json: unreadable" in out and "sweep repair" in out, out
    refused_run(capsys, work, store)

    repair(store, "--config", str(work / "tiny.toml"))
    assert root(store) == root(finished)  # byte for byte from the manifest's copy
    assert_sound(capsys, store, finished)


def test_a_changed_config_sha256_is_reported_and_restored(capsys, work, store, finished):
    doc = root(store)
    doc["attributes"]["config_sha256"] = "0" * 64
    write_root(store, doc)

    rc, out = verify(capsys, store)
    assert rc == 1, out
    assert "attribute config_sha256" in out, out
    refused_run(capsys, work, store)

    out = repair(store)
    assert "zarr.json (attributes and consolidated metadata) restored" in out, out
    assert root(store)["attributes"] == root(finished)["attributes"]
    assert_sound(capsys, store, finished)


def test_without_manifest_or_root_repair_needs_the_config(capsys, work, store, finished):
    (store / "zarr.json").write_text("{ not json")
    (store / MANIFEST_NAME / "metadata.json").unlink()

    rc, out = verify(capsys, store)
    assert rc == 1, out
    assert "--config CONFIG" in out, out

    r = sweep("repair", store, "-q", cwd=store.parent)
    assert r.returncode == 2, r.stdout + r.stderr
    assert "--config CONFIG" in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr

    out = repair(store, "--config", str(work / "tiny.toml"))
    assert "rebuilt from the config" in out and "0 damaged chunks recomputed" in out, out
    want, have = root(finished)["attributes"], root(store)["attributes"]
    for key in ("config", "config_sha256", "t_end", "metrics", "integrity"):
        assert have[key] == want[key], key
    assert (store / MANIFEST_NAME / "metadata.json").is_file()
    assert_sound(capsys, store, finished)


# -- B8: altered array metadata ------------------------------------------------------------


def test_altered_array_metadata_is_found_and_restored(capsys, work, store, finished):
    def big_endian(meta: dict) -> None:
        codec = next(c for c in meta["codecs"] if c["name"] == "bytes")
        codec["configuration"]["endian"] = "big"

    path = store / "E_end" / "zarr.json"
    meta = json.loads(path.read_text())
    big_endian(meta)
    path.write_text(json.dumps(meta, indent=2))
    doc = root(store)
    big_endian(doc["consolidated_metadata"]["metadata"]["E_end"])
    write_root(store, doc)

    rc, out = verify(capsys, store)
    assert rc == 1, out
    assert "E_end/zarr.json: codecs.0.configuration.endian" in out, out
    assert "consolidated metadata of E_end" in out, out
    assert "metadata are damaged" in refused_run(capsys, work, store)

    out = repair(store)
    assert "E_end/zarr.json restored from the manifest" in out, out
    assert "0 damaged chunks recomputed" in out, out
    assert_sound(capsys, store, finished)


# -- B9, B10: an edited config attribute, an edited t_end attribute ------------------------


def test_an_edited_config_attribute_is_refused_by_every_command(capsys, store, finished):
    doc = root(store)
    text = doc["attributes"]["config"]
    assert "t_end = 3.0" in text
    doc["attributes"]["config"] = text.replace("t_end = 3.0", "t_end = 5.0")
    write_root(store, doc)
    before = snapshot(store)

    for args in (
        ("certify", store),
        ("refine", store, "--x", "E0", "--y", "P0", "--levels", "1", "--sel", "Delta0=0",
         "--sel", "i0=0.1"),
        ("simulate", "--from-store", store, "--index", "0", "-o", store.parent / "t.zarr"),
    ):  # fmt: skip
        r = sweep(*args, cwd=store.parent)
        assert r.returncode == 2, (args, r.stdout + r.stderr)
        assert "the config attribute gives config_sha256" in r.stderr, r.stderr
        assert "config.integrator.t_end: 5.0 (manifest: 3.0)" in r.stderr, r.stderr
        assert len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert snapshot(store) == before and not (store.parent / "t.zarr").exists()

    rc, out = verify(capsys, store)
    assert rc == 1 and "the config attribute gives config_sha256" in out, out
    out = repair(store)
    assert "0 damaged chunks recomputed" in out, out
    assert root(store)["attributes"] == root(finished)["attributes"]
    assert_sound(capsys, store, finished)


def test_an_edited_t_end_attribute_is_found_and_restored(capsys, work, store, finished):
    doc = root(store)
    doc["attributes"]["t_end"] = 1.0  # every stored t_stop above it
    write_root(store, doc)

    rc, out = verify(capsys, store)
    assert rc == 1, out
    assert "t_end = 1.0 (the config: 3.0)" in out, out
    assert "damaged          0 chunks" in out, out  # the config's t_end judges t_stop
    refused_run(capsys, work, store)

    out = repair(store)
    assert "0 damaged chunks recomputed" in out, out
    assert root(store)["attributes"] == root(finished)["attributes"]
    assert_sound(capsys, store, finished)


# -- stores of an earlier version ----------------------------------------------------------


def test_a_store_without_manifest_opens_and_says_its_chunks_are_unbound(capsys, work, store):
    shutil.rmtree(store / MANIFEST_NAME)
    doc = root(store)
    del doc["attributes"]["integrity"]
    write_root(store, doc)

    rc, out = verify(capsys, store)
    assert rc == 0, out
    assert f"unbound          {N_CHUNKS} chunks written by an earlier version" in out, out
    assert f"sound            {N_CHUNKS} of {N_CHUNKS}" in out, out
    before = snapshot(store)
    rc, out = main(capsys, "run", work / "tiny.toml", "-o", store, "-q")
    assert rc == 0 and "nothing to do" in out, out
    assert snapshot(store) == before


def test_attributes_set_through_the_store_stay_sound_and_others_are_damage(capsys, store):
    from sweep.store import check_metadata, commit_lock, new_epoch, set_attributes

    with commit_lock(store) as fd:
        new_epoch(fd)
        set_attributes(store, {"note": "added by a tool"})
    assert check_metadata(store).clean
    assert root(store)["attributes"]["note"] == "added by a tool"
    rc, out = verify(capsys, store)
    assert rc == 0, out

    doc = root(store)
    doc["attributes"]["note"] = "written behind the store's back"
    write_root(store, doc)
    assert any("attribute note" in p for p in check_metadata(store).problems)


def test_a_store_without_manifest_is_repaired_from_its_own_config(capsys, store, finished):
    shutil.rmtree(store / MANIFEST_NAME)
    doc = root(store)
    del doc["attributes"]["integrity"]
    write_root(store, doc)
    shutil.rmtree(store / "done")

    rc, out = verify(capsys, store)
    assert rc == 1 and "done/: variable folder missing" in out, out
    out = repair(store)
    assert "done/zarr.json rebuilt from the config" in out, out
    assert f"0 damaged chunks recomputed, {N_CHUNKS} done blocks rebuilt" in out, out
    assert not (store / MANIFEST_NAME / "metadata.json").exists()  # still an old store
    assert "integrity" not in root(store)["attributes"]
    assert_same_store(store, finished)
    rc, out = verify(capsys, store)
    assert rc == 0 and "damaged          0 chunks" in out, out
