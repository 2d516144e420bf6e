"""The README's Python snippets run as written (issue 8, Must show): on a small store made by
`sweep run configs/default.toml` at the README's path (outputs/default.zarr), with the
default grid's gains i0 = 0.35 A and eta = 0.2 that the quick start selects. The quick start
writes outputs/default.success.png: a real figure of the map the store holds. The From Python
snippet (issue 24) runs `sweep.run` on configs/default.toml, copied next to the store."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys

import matplotlib.image
import numpy as np
import xarray as xr

from tests._cli import CONFIGS, REPO
from tests._cli import sweep as run_sweep

#: the default job on a coarse grid: 4 x 3 x 4 x 2 x 1 = 96 points, 10 s horizon
SMALL = (
    "grid.E0={start = 10.0, stop = 40.0, num = 4}",
    "grid.P0=[-0.6, 0.0, 0.6]",
    "grid.Delta0={start = 0.0, stop = 6.283185307179586, num = 4, endpoint = false}",
    "grid.i0=[0.0, 0.35]",
    "grid.eta=[0.2]",
    "integrator.t_end=10.0",
)


def readme_snippets() -> list[str]:
    """Every ```python block of README.md, in order."""
    text = (REPO / "README.md").read_text()
    return re.findall(r"^```python\n(.*?)^```$", text, flags=re.S | re.M)


def test_the_readme_snippets_run_as_written_and_draw_the_map(tmp_path):
    snippets = readme_snippets()
    assert len(snippets) >= 2 and 'xr.open_zarr("outputs/default.zarr")' in snippets[0]
    sets = [a for s in SMALL for a in ("--set", s)]
    proc = run_sweep("run", CONFIGS / "default.toml", *sets, "-q", cwd=tmp_path, timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "outputs" / "default.zarr").is_dir()

    (tmp_path / "configs").mkdir()  # the From Python snippet reads the default config
    shutil.copy(CONFIGS / "default.toml", tmp_path / "configs" / "default.toml")
    env = {**os.environ, "MPLBACKEND": "Agg", "PYTHONPATH": str(REPO)}
    script = tmp_path / "readme.py"
    # the axes the first snippet labelled, read back from its figure (issue 26: typeset units)
    probe = "\nprint('XLABEL', repr(plt.gcf().axes[0].get_xlabel()))\n"
    script.write_text("\n".join(snippets[:1]) + probe + "\n".join(snippets[1:]))
    run = subprocess.run(
        [sys.executable, str(script)], cwd=tmp_path, env=env, capture_output=True, text=True,
        timeout=300,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    assert "96 of 96 points computed" in run.stdout
    xlabel = next(ln for ln in run.stdout.splitlines() if ln.startswith("XLABEL"))
    assert "rad$^2$ s$^{-2}$" in xlabel and "rad2 s-2" not in xlabel, xlabel
    # From Python: sweep.run in memory, its rates with intervals, the store's share done
    rates = re.findall(
        r"From Python: i0 = (\S+) A: success (\S+) % \[(\S+), (\S+)\] of 16", run.stdout
    )
    assert [r[0] for r in rates] == ["0.0", "0.35"], run.stdout
    assert all(float(lo) <= float(p) <= float(hi) for _, p, lo, hi in rates), rates
    assert "100 % of the store is done" in run.stdout
    assert (
        matplotlib.image.imread(tmp_path / "outputs" / "python.success.png")[..., :3].std() > 0.05
    )

    png = tmp_path / "outputs" / "default.success.png"
    img = matplotlib.image.imread(png)
    assert img.shape[0] >= 400 and img.shape[1] >= 500
    assert img[..., :3].std() > 0.05  # not a blank canvas
    # the map it draws: the share of Delta0 values that localize at i0 = 0.35 A, eta = 0.2;
    # a map with more than one colour (some cells localize more often than others)
    ds = xr.open_zarr(tmp_path / "outputs" / "default.zarr")
    frac = ds.success.sel(i0=0.35, eta=0.2).mean("Delta0").values
    assert frac.shape == (4, 3) and np.all((frac >= 0) & (frac <= 1))
    assert frac.max() > frac.min()
    colours = np.unique((img[..., :3] * 255).astype(np.uint8).reshape(-1, 3), axis=0)
    assert len(colours) > 20
