"""`sweep run` in a child process (``sweep_run``), with its workers' compilation cache in a
fresh directory (cold), then the same command again (warm): ``sweep_cold_warm``."""

from __future__ import annotations

import re
import shutil
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from harness_procs import ChildRun, child_env, run_process


def sweep_command() -> list[str]:
    """The `sweep` console script of this interpreter, else ``python -m sweep.cli``."""
    exe = Path(sys.executable).with_name("sweep")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "sweep.cli"]


@dataclass
class SweepRun:
    """One `sweep run` child: its ChildRun (``run``), the store it wrote, the cache it used."""

    run: ChildRun
    store: Path
    cache: str

    @property
    def wall(self) -> float:
        return self.run.wall

    def dataset(self):
        """The store, opened with ``xarray.open_zarr``."""
        import xarray as xr

        return xr.open_zarr(self.store)

    def steps(self) -> int:
        """Steps the trajectories actually took: t_stop / dt summed (dt: the store's step, the
        model's own: integrator.dt for the full model, averaged_dt for the averaged one)."""
        import numpy as np

        ds = self.dataset()
        return int(np.rint(np.asarray(ds["t_stop"].values, np.float64) / ds.attrs["dt"]).sum())

    def chunk_seconds(self) -> list[float]:
        """Compute seconds of each chunk task, from the ``-q`` log lines."""
        pat = re.compile(r"^chunk \S+ done: \d+ points in ([0-9.]+) s")
        return [
            float(m.group(1)) for line in self.run.stdout.splitlines() if (m := pat.match(line))
        ]


def sweep_run(
    config: Path | str,
    out_dir: Path,
    *,
    tag: str = "run",
    sets: Sequence[str] = (),
    workers: int | None = 2,
    cache: str | Path = "fresh",
    env: Mapping[str, str] | None = None,
    sample_rss: bool = False,
    check: bool = True,
) -> SweepRun:
    """sweep_run(config, out_dir, tag="run", sets=(), workers=2, cache="fresh") -> SweepRun.

    `sweep run CONFIG -o OUT_DIR/TAG.zarr -q [--workers N] [--set ...]` as a child process.
    config: a path, or TOML text (written to OUT_DIR/TAG.toml). cache: the workers' persistent
    compilation cache (MAGPEND_SWEEP_JAX_CACHE): "fresh" (OUT_DIR/TAG.jax_cache, so the run is
    cold), "off", or a directory (a second run on the same one is warm). env: the child's
    environment (default ``child_env()``); sample_rss: peak RSS of the process tree.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if isinstance(config, str) and "\n" in config:
        path = out_dir / f"{tag}.toml"
        path.write_text(config)
        config = path
    store = out_dir / f"{tag}.zarr"
    shutil.rmtree(store, ignore_errors=True)
    cache_dir = str(out_dir / f"{tag}.jax_cache") if cache == "fresh" else str(cache)
    env = dict(child_env() if env is None else env)
    env.pop("JAX_COMPILATION_CACHE_DIR", None)  # the workers' own cache setting decides
    env["MAGPEND_SWEEP_JAX_CACHE"] = cache_dir
    cmd = [*sweep_command(), "run", str(config), "-o", str(store), "-q"]
    if workers:
        cmd += ["--workers", str(workers)]
    cmd += [a for s in sets for a in ("--set", s)]
    run = run_process(cmd, env=env, cwd=out_dir, sample_rss=sample_rss)
    if check:
        run.check()
    return SweepRun(run, store, cache_dir)


def sweep_cold_warm(
    config: Path | str, out_dir: Path, *, tag: str = "sweep", **kw
) -> tuple[SweepRun, SweepRun]:
    """(cold, warm): ``sweep_run`` with the workers' compilation cache in a fresh directory,
    then the same command again on the same cache (its own store, OUT_DIR/TAG_warm.zarr)."""
    cache = Path(out_dir) / f"{tag}.jax_cache"
    shutil.rmtree(cache, ignore_errors=True)
    cold = sweep_run(config, out_dir, tag=tag, cache=cache, **kw)
    config = cold.run.cmd[cold.run.cmd.index("run") + 1]
    warm = sweep_run(config, out_dir, tag=f"{tag}_warm", cache=cache, **kw)
    return cold, warm
