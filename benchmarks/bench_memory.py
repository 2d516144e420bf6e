"""Peak memory of `sweep run` against grid size (averaged model, 2 local workers).

Runs the same averaged-model sweep at 10^4, 10^5 and 10^6 points and samples the resident set
size of the whole process tree (the `sweep` process and its Dask workers) every 0.2 s with
psutil; the peak must not grow with the grid (SPEC section 7: a 10^6-point sweep under 2 GB).
Appends a table to benchmarks/RESULTS.md. Usage: python benchmarks/bench_memory.py
"""

from __future__ import annotations

import datetime as dt
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import psutil
from _report import machine, publish

ROOT = Path(__file__).resolve().parents[1]

CONFIG = """
[model]
kind = "averaged"
magnets = "small"
[control]
law = "feedback_decay"
[integrator]
t_end = 20.0
[grid]
E0 = {{start = 5.0, stop = 40.0, num = {nE}}}
P0 = {{start = -0.9, stop = 0.9, num = 40}}
Delta0 = {{start = 0.0, stop = 6.283185307179586, num = 50, endpoint = false}}
i0 = [0.05, 0.1, 0.2, 0.35, 0.5]
eta = [0.2, 1.0]
[run]
chunk_points = 4096
workers = 2
"""


def tree_rss(proc: psutil.Process) -> int:
    total = 0
    for p in [proc, *proc.children(recursive=True)]:
        try:
            total += p.memory_info().rss
        except psutil.Error:
            pass
    return total


def run(n_e: int, tmp: Path) -> tuple[int, float, int]:
    cfg = tmp / f"mem_{n_e}.toml"
    cfg.write_text(CONFIG.format(nE=n_e))
    store = tmp / f"mem_{n_e}.zarr"
    cmd = [sys.executable, "-m", "sweep.cli", "run", str(cfg), "-o", str(store), "-q"]
    t0 = time.perf_counter()
    proc = psutil.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL)
    peak = 0
    while proc.poll() is None:
        peak = max(peak, tree_rss(proc))
        time.sleep(0.2)
    if proc.returncode:
        raise SystemExit(f"sweep run failed ({proc.returncode}) for {n_e}")
    return n_e * 40 * 50 * 5 * 2, time.perf_counter() - t0, peak


def main() -> None:
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for n_e in (1, 5, 50):
            rows.append(run(n_e, Path(tmp)))
            print(rows[-1], flush=True)
    lines = [
        f"### Peak memory against grid size ({dt.date.today().isoformat()})",
        "",
        f"Machine: {machine()}. Averaged model, feedback_decay, `sweep run` with 2 "
        "local workers, chunk_points 4096; RSS of the whole process tree sampled every 0.2 s. "
        "Command: `python benchmarks/bench_memory.py`.",
        "",
        "| points | wall (s) | peak RSS (MB) |",
        "| --- | --- | --- |",
    ]
    lines += [f"| {n:,} | {w:.1f} | {peak / 2**20:,.0f} |" for n, w, peak in rows]
    publish(lines)


if __name__ == "__main__":
    main()
