"""The Python API (issue 24): ``sweep.run`` returns the Dataset a store holds, in memory or
from a store it resumes after a kill, identical to `sweep run`'s store; a script without a
main guard calls it from a file and from stdin; ``sweep.open`` and the ``ds.magpend``
accessor (config, success rates with Wilson intervals over computed points only, the share
done, `sweep plot`'s figure, free vs controlled); ``sweep.simulate`` gives the store's point.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import tomllib

import matplotlib
import matplotlib.image
import numpy as np
import pytest
import xarray as xr

import sweep
from tests._cli import REPO, env, sweep_command, wait_for, wait_group_gone
from tests._configs import TINY_GRID, tiny_sweep

matplotlib.use("Agg")

#: 16 points (2 E0 x 4 Delta0 x i0 in {0, 0.35}) in 8 chunks of 2: the free system and the
#: controlled one
TOML = tiny_sweep(grid={**TINY_GRID, "i0": "[0.0, 0.35]"})
CONFIG = tomllib.loads(TOML)

#: attributes that record how a store was made (the command, when, each run's environment)
PROVENANCE = {"history", "command_line", "run_command", "numerics_runs"}

PAUSE = REPO / "tests" / "_pause"


def _same(a: xr.Dataset, b: xr.Dataset) -> None:
    """Values, dims, coordinates, variable attributes, fill values and dtypes on disk, and
    every global attribute but the provenance of the run."""
    a, b = a.load(), b.load()
    xr.testing.assert_identical(a.drop_attrs(deep=False), b.drop_attrs(deep=False))
    keep = lambda d: {k: v for k, v in d.attrs.items() if k not in PROVENANCE}  # noqa: E731
    assert json.dumps(keep(a), default=str) == json.dumps(keep(b), default=str)
    for name in a.variables:
        for key in ("_FillValue", "dtype"):
            x, y = a[name].encoding.get(key), b[name].encoding.get(key)
            assert repr(x) == repr(y), (name, key, x, y)


@pytest.fixture(scope="module")
def stores(tmp_path_factory):
    """The CLI's store, sweep.run's in-memory Dataset, and a store sweep.run made, killed
    after its first chunks (then resumed by each test that needs it)."""
    tmp = tmp_path_factory.mktemp("api")
    (tmp / "tiny.toml").write_text(TOML)
    # the CLI's run and a script's run (in its own process, paused after a few chunk commits
    # by tests/_pause, killed there) go on while this process computes in memory
    argv = [*sweep_command(), "run", "tiny.toml", "-o", "cli.zarr", "-q", "--workers=1"]
    cli = subprocess.Popen(
        argv, cwd=tmp, env=env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    store, marks = tmp / "killed.zarr", tmp / "marks"
    marks.mkdir()
    pause = {
        "store": str(store),
        "log": str(tmp / "changes.log"),
        "marks": str(marks),
        "after": 150,
    }  # fmt: skip (a commit is about 70 changes: 1 to 3 chunks done)
    script = f"import sweep, json\nsweep.run(json.loads({json.dumps(json.dumps(CONFIG))}), "
    script += f"{str(store)!r}, workers=0, progress=False)\n"
    e = env(MAGPEND_TEST_PAUSE=json.dumps(pause))
    e["PYTHONPATH"] = os.pathsep.join([str(PAUSE), e["PYTHONPATH"]])
    proc = subprocess.Popen([sys.executable, "-c", script], cwd=tmp, env=e,
                            start_new_session=True)  # fmt: skip
    try:
        memory = sweep.run(CONFIG, progress=False)
        wait_for(lambda: (marks / "paused").exists(), 240, "the pause", proc)
        os.killpg(proc.pid, signal.SIGKILL)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=60)
        out = cli.communicate(timeout=300)[0]
    wait_group_gone(proc.pid)
    assert cli.returncode == 0, out
    return {"cli": tmp / "cli.zarr", "memory": memory, "killed": store}


def test_run_in_memory_and_resumed_store_are_the_cli_store(stores):
    partial = sweep.open(stores["killed"]).load()
    done = float(partial.done.mean())
    assert 0 < done < 1, done  # killed in the middle
    # the accessor is NaN-aware on the partial store: only the computed points count
    rate = partial.magpend.success_rate()
    ok = partial.success.values[partial.done.values == 1]
    assert int(rate.n) == ok.size and float(rate.rate) == pytest.approx(ok.mean())
    assert partial.magpend.done_fraction == pytest.approx(done)

    resumed = sweep.run(CONFIG, stores["killed"], progress=False)
    assert float(resumed.done.mean()) == 1.0
    memory = stores["memory"]
    assert set(memory.data_vars) >= {"success", "held", "status", "done"}
    _same(memory, resumed)
    _same(memory, sweep.open(stores["cli"]))
    assert "sweep.run" in resumed.attrs["history"]


def test_overrides_and_config_forms(stores, tmp_path, capsys):
    """A path, TOML text, a Config and a dict, with ``grid__E0=`` and ``set={}``, are the same
    config; its run holds the values of the full grid's run at those points and shows its
    progress bar (``progress=False`` elsewhere: silent)."""
    from sweep.api.configs import resolve

    path = tmp_path / "tiny.toml"
    path.write_text(TOML)
    over = {"set": {"grid.i0": [0.35]}, "overrides": {"grid__E0": [8.0]}}
    prints = {
        resolve(c, over["set"], over["overrides"])[0].fingerprint()
        for c in (str(path), path, TOML, sweep.load_config(path), CONFIG)
    }
    assert len(prints) == 1
    capsys.readouterr()
    got = sweep.run(str(path), grid__E0=[8.0], set={"grid.i0": [0.35]})
    out = capsys.readouterr()
    assert "100%" in out.err and "4.00/4.00" in out.err, out.err  # the tqdm.auto bar
    want = stores["memory"].sel(E0=[8.0], i0=[0.35])
    xr.testing.assert_equal(got.drop_attrs(), want.drop_attrs())
    with pytest.raises(sweep.ConfigError, match="grid"):
        sweep.run(CONFIG, grid__E0="many", progress=False)
    with pytest.raises(sweep.ConfigError, match="workers"):
        sweep.run(CONFIG, workers=1.5, progress=False)


def test_accessor_rates_figure_and_free_vs_controlled(stores, tmp_path):
    ds = stores["memory"]
    assert ds.magpend.config.control.law == "feedback_decay"
    assert ds.magpend.done_fraction == 1.0
    r = ds.magpend.success_rate(over=["E0", "Delta0"])
    assert r.rate.dims == ("P0", "i0", "eta") and np.all(r.n == 8)
    k = ds.success.sum(["E0", "Delta0"]).values
    from sweep.engine.lanes import wilson

    lo, hi = wilson(k, 8)
    np.testing.assert_allclose(r.lo.values, lo)
    np.testing.assert_allclose(r.hi.values, hi)
    assert np.all((r.lo <= r.rate) & (r.rate <= r.hi))
    # held: uint8 with fill 255 on disk, missing where never reached; only the reached count
    h = ds.magpend.success_rate(var="held")
    assert int(h.n) == int(ds.held.notnull().sum()) < ds.held.size
    # a store read undecoded (uint8 with its fill 255) gives the same rates
    raw = xr.open_zarr(stores["cli"], mask_and_scale=False)
    assert raw.held.dtype == np.uint8 and int((raw.held == 255).sum()) > 0
    for var in ("held", "success"):
        xr.testing.assert_identical(
            raw.magpend.success_rate(var=var), ds.magpend.success_rate(var=var)
        )

    fvc = ds.magpend.free_vs_controlled(sel={"P0": 0.0, "eta": 0.2})
    assert "free system" in fvc.free.attrs["label"]
    assert "controlled" in fvc.controlled.attrs["label"]
    free = ds.success.sel(i0=0.0, P0=0.0, eta=0.2).transpose(*fvc.free.dims)
    np.testing.assert_array_equal(fvc.free.values, free.values)

    fig = ds.magpend.plot(sel={"P0": 0.0})
    png = tmp_path / "map.png"
    fig.savefig(png)
    img = matplotlib.image.imread(png)
    assert img[..., :3].std() > 0.05
    # `sweep plot`'s honest title: what is fixed (P0 selected, eta of one value), the panels
    titles = [t.get_text() for t in fig.texts] + [a.get_title() for a in fig.axes]
    assert "P0 = 0" in titles[0] and "eta = 0.2" in titles[0], titles
    assert "free system (i0 = 0 A)" in titles and "controlled (i0 = 0.35 A)" in titles, titles


def test_simulate_is_the_stores_point(stores):
    ds = stores["memory"]
    point = {"E0": 24.0, "Delta0": float(ds.Delta0[1]), "i0": 0.35}
    traj = sweep.simulate(CONFIG, point=point)
    assert "t" in traj.dims and traj.attrs["gain_i0"] == 0.35
    stored = ds.sel(E0=24.0, Delta0=point["Delta0"], i0=0.35).squeeze()
    for name in ("success", "status", "t_reach"):
        a, b = float(traj.attrs[name]), float(stored[name])
        assert (a == b) or (np.isnan(a) and np.isnan(b)), name


def test_a_script_without_a_main_guard_runs_from_a_file_and_from_stdin(tmp_path):
    """Both at once (two processes): each calls sweep.run on worker processes (spawned by
    Dask), at module level, with no ``if __name__ == "__main__":``."""
    code = textwrap.dedent(f"""\
        import json
        import sweep
        config = json.loads({json.dumps(json.dumps(CONFIG))})
        ds = sweep.run(config, workers=1, grid__i0=[0.35], progress=False)
        print("computed", int(ds.done.sum()), "of", ds.done.size)
    """)
    script = tmp_path / "no_guard.py"
    script.write_text(code)
    procs = {
        "file": subprocess.Popen([sys.executable, str(script)], cwd=tmp_path, env=env(),
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True),
        "stdin": subprocess.Popen([sys.executable, "-"], cwd=tmp_path, env=env(),
                                  stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                  stderr=subprocess.PIPE, text=True),
    }  # fmt: skip
    outs = {"file": procs["file"].communicate(timeout=300),
            "stdin": procs["stdin"].communicate(code, timeout=300)}  # fmt: skip
    for name, (out, err) in outs.items():
        assert procs[name].returncode == 0, (name, err[-3000:])
        assert "computed 8 of 8" in out, (name, out, err[-3000:])
