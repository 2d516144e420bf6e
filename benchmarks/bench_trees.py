"""The same `sweep run` in several checkouts of this repository, alternating, in one command:
what a refactor costs the default job.

    python benchmarks/bench_trees.py BEFORE [AFTER ...] [--rounds 3] [--config CONFIG]
    python benchmarks/bench_trees.py d86dc91                  # the house refactor, issue 21
    python benchmarks/bench_trees.py d86dc91 --quick          # a 480-point grid, smoke run

Each revision is checked out with ``git worktree add --detach`` into a temporary folder (the
working tree this script lives in is the last checkout, uncommitted changes included, unless
AFTER revisions are given). Every round runs each checkout once, in turn, in the order given
and then reversed on the next round (so neither side always runs first):
``PYTHONPATH=TREE python -c 'from sweep.cli import main; ...' run CONFIG -o SCRATCH --workers 2
-q``, the wall time of the whole command (start-up, template, workers, compile from the
checkout's own persistent compilation cache, warmed by one untimed run first, every chunk,
the store). Reported: each round's times, the medians, the ratio of each checkout's median to
the first's, the machine and the load the rest of the machine added meanwhile.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from _harness import ROOT, Machine, publish, run_process

QUICK_SETS = [
    "grid.E0=[8.0, 16.0, 24.0, 32.0]",
    "grid.P0=[-0.6, 0.0, 0.6]",
    "grid.Delta0={start = 0.0, stop = 6.283185307179586, num = 10, endpoint = false}",
    "grid.i0=[0.1, 0.35]",
    "grid.eta=[0.2, 1.0]",
    "integrator.t_end=3.0",
]

RUNNER = "import sys; from sweep.cli import main; sys.exit(main(sys.argv[1:]))"


def checkout(rev: str, into: Path) -> Path:
    """A detached worktree of ``rev`` at ``into``."""
    subprocess.run(
        ["git", "-C", str(ROOT), "worktree", "add", "--detach", "-q", str(into), rev], check=True
    )
    return into


def run_tree(tree: Path, config: str, sets: list[str], out: Path, cache: Path):
    """One `sweep run` of ``tree``'s code: the harness's ChildRun (wall, CPU, other load)."""
    cmd = [sys.executable, "-c", RUNNER, "run", str(tree / config), "-o", str(out)]
    cmd += ["--workers", "2", "-q", "--overwrite"]
    for s in sets:
        cmd += ["--set", s]
    env = {
        **os.environ,
        "PYTHONPATH": str(tree),
        "MAGPEND_SWEEP_JAX_CACHE": str(cache),
        "JAX_PLATFORMS": "cpu",
    }
    r = run_process(cmd, cwd=out.parent, env=env)
    if r.returncode != 0:
        raise RuntimeError(f"{tree.name}: exit {r.returncode}: {r.stderr[-2000:]}")
    return r


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("revisions", nargs="+", help="BEFORE [AFTER ...] (git revisions)")
    ap.add_argument("--config", default="configs/default.toml")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--quick", action="store_true", help="a 480-point grid; never appended")
    ap.add_argument("--no-append", action="store_true", help="print only")
    ap.add_argument("--results", default=str(ROOT / "benchmarks" / "RESULTS.md"))
    args = ap.parse_args(argv)
    args.argv = sys.argv[1:] if argv is None else list(argv)
    sets = QUICK_SETS if args.quick else []
    with tempfile.TemporaryDirectory(prefix="bench-trees-") as tmp:
        tmp = Path(tmp)
        trees: list[tuple[str, Path]] = []
        try:
            for i, rev in enumerate(args.revisions):
                trees.append((rev, checkout(rev, tmp / f"tree{i}")))
            if len(args.revisions) == 1:
                trees.append(("working tree", ROOT))
            for _, tree in trees:  # warm each checkout's compilation cache, untimed
                (tmp / f"cache-{tree.name}").mkdir()
                run_tree(tree, args.config, sets, tmp / f"warm-{tree.name}.zarr",
                         tmp / f"cache-{tree.name}")  # fmt: skip
            times: dict[str, list[float]] = {name: [] for name, _ in trees}
            loads: list[float] = []
            for k in range(args.rounds):
                order = trees if k % 2 == 0 else trees[::-1]
                for name, tree in order:
                    r = run_tree(tree, args.config, sets, tmp / f"{tree.name}-{k}.zarr",
                                 tmp / f"cache-{tree.name}")  # fmt: skip
                    times[name].append(r.wall)
                    loads.append(r.other_cores)
                    print(f"round {k + 1}: {name}: {r.wall:.2f} s", flush=True)
        finally:
            for _, tree in trees:
                if tree != ROOT:
                    subprocess.run(
                        ["git", "-C", str(ROOT), "worktree", "remove", "--force", str(tree)],
                        check=False,
                    )
    first = statistics.median(times[trees[0][0]])
    head = "| round | " + " | ".join(f"{n} s" for n, _ in trees) + " |"
    rows = [head, "| --- |" + " ---: |" * len(trees)]
    for k in range(args.rounds):
        rows.append(f"| {k + 1} | " + " | ".join(f"{times[n][k]:.2f}" for n, _ in trees) + " |")
    rows.append("| median | " + " | ".join(f"{statistics.median(times[n]):.2f}"
                                           for n, _ in trees) + " |")  # fmt: skip
    rows.append("| ratio to the first | " + " | ".join(
        f"{statistics.median(times[n]) / first:.3f}" for n, _ in trees) + " |")  # fmt: skip
    body = [
        f"Workload: `sweep run {args.config}`" + (" (--quick: 480 points)" if args.quick else "")
        + ", 2 local workers, warm compilation cache (one untimed run first), store writes "
        f"included; {args.rounds} rounds, alternating order. Other load meanwhile: "
        f"mean {statistics.mean(loads):.2f} cores.",
        "",
        *rows,
    ]  # fmt: skip
    publish(args, f"`sweep run` in {len(trees)} checkouts", body, script="bench_trees.py",
            machine=Machine.current())  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
