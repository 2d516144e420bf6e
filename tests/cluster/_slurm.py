"""What the real-Slurm tests share: whether a Slurm answers here, their configs, the slow
commit environment (tests/cluster/_slow) and the walltime run that goes on in the background
while the rest of the suite runs (started by tests/conftest.py once the tests are collected,
checked by the last test of the session)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

from tests._configs import small_sweep

HERE = Path(__file__).resolve().parent
SLOW = HERE / "_slow"
UP = "tests/cluster/slurm_up.sh"
SKIP_REASON = (
    f"no Slurm answers here (sinfo): start a one-node Slurm with `sudo {UP}` (Debian; it "
    "installs slurm-wlm and munge), then run `.venv/bin/pytest -m slurm`"
)

#: the walltime test: a 1-minute walltime on a sweep that needs about 3 minutes (48 chunks,
#: one worker, each chunk commit 3 s slower: tests/cluster/_slow)
WALLTIME_DELAY_S = 3.0
WALLTIME_TEST = "test_workers_retire_before_their_walltime_and_replacements_finish_the_store"


def slurm_answers() -> bool:
    """A Slurm controller answers and has a node that takes jobs."""
    if shutil.which("sinfo") is None or shutil.which("sbatch") is None:
        return False
    try:
        out = subprocess.run(
            ["sinfo", "--noheader", "--format=%T"], capture_output=True, text=True, timeout=10
        )
    except (OSError, subprocess.SubprocessError):
        return False
    return out.returncode == 0 and any(
        s.startswith(("idle", "mix", "alloc")) for s in out.stdout.split()
    )


def slurm_config(cores: int = 1, jobs: int = 1, extra: str = "", grid=None) -> str:
    """The small sweep (tests/_configs) on `cores`-core Slurm jobs of loopback workers."""
    cluster = (
        f'[cluster]\nkind = "slurm"\ncores = {cores}\nmemory = "{2 * cores}GB"\njobs = {jobs}\n'
        f'interface = "lo"\n{extra}'
    )
    return small_sweep(grid=grid, extra=cluster)


def slow_env(store: Path, delay_s: float) -> dict[str, str]:
    """The environment of a run whose chunk commits into ``store`` each wait ``delay_s``
    (its batch workers inherit it: sbatch exports the environment)."""
    from tests._cli import env

    e = env(MAGPEND_TEST_SLOW_COMMIT=json.dumps({"store": str(store), "delay_s": delay_s}))
    e["PYTHONPATH"] = os.pathsep.join([str(SLOW), e["PYTHONPATH"]])
    return e


#: the background walltime run of this session (tests/conftest.py), if started
BACKGROUND: dict = {}


def start_walltime_run() -> None:
    """Start the walltime test's `sweep run` in a folder of its own, in the background."""
    from tests._cli import start_sweep

    folder = Path(tempfile.mkdtemp(prefix="magpend-slurm-walltime-"))
    (folder / "wall.toml").write_text(
        slurm_config(extra='walltime = "00:01:00"\nmax_resubmits = 3\n')
    )
    store = folder / "wall.zarr"
    proc = start_sweep(
        "run", "wall.toml", "-o", store.name, "-q", cwd=folder, log=folder / "wall.log",
        extra_env=slow_env(store, WALLTIME_DELAY_S),
    )  # fmt: skip
    BACKGROUND.update(folder=folder, store=store, proc=proc)
