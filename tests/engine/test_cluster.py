"""Batch clusters: the [cluster] table, the job scripts dask-jobqueue would submit (SLURM,
PBS), and a sweep on a scheduler and workers that are separate processes on loopback, with a
worker that joins late and one that dies early: the store is the undisturbed one, and every
external one-thread worker pins itself to a core of its own."""

from __future__ import annotations

import os
import re
import shutil
import signal
from pathlib import Path

import pytest

from sweep import cli
from sweep.config import load_config
from tests._cli import (
    DaskProcesses,
    assert_store_equals,
    chunks_done,
    reference,
    start_sweep,
    wait_for,
)
from tests._configs import CONFIG, N_CHUNKS

CLUSTER = """
[cluster]
kind = "{kind}"
queue = "short"
account = "proj42"
cores = 4
memory = "16GB"
walltime = "02:30:00"
jobs = 3
prologue = ["module load python/3.11", "source /opt/magpend/.venv/bin/activate"]
env = {{MAGPEND_SWEEP_JAX_CACHE = "/scratch/me/jax cache"}}
"""


@pytest.mark.parametrize("kind", ["slurm", "pbs"])
def test_jobscript_has_the_resources_the_prologue_and_one_pinned_worker_per_core(
    kind, tmp_path, capsys
):
    (tmp_path / "c.toml").write_text(CONFIG + CLUSTER.format(kind=kind))
    assert cli.main(["jobscript", str(tmp_path / "c.toml")]) == 0
    script = capsys.readouterr().out
    lines = script.splitlines()
    assert lines[0] == "#!/usr/bin/env bash"
    if kind == "slurm":
        for d in ("-J magpend-sweep", "-p short", "-A proj42", "--cpus-per-task=4", "-t 02:30:00"):
            assert f"#SBATCH {d}" in lines, (d, script)
        assert any(re.fullmatch(r"#SBATCH --mem=1[56]G", x) for x in lines), script
    else:
        for d in ("-N magpend-sweep", "-q short", "-A proj42", "-l walltime=02:30:00"):
            assert f"#PBS {d}" in lines, (d, script)
        assert any(re.fullmatch(r"#PBS -l select=1:ncpus=4:mem=1[56]GB", x) for x in lines)
    # the prologue: the user's lines first, then float64 and one thread per process
    start = lines.index("module load python/3.11")
    assert lines[start + 1] == "source /opt/magpend/.venv/bin/activate"
    exports = lines[start + 2 : -1]
    assert "export JAX_ENABLE_X64=1" in exports and "export OMP_NUM_THREADS=1" in exports
    assert "export MAGPEND_SWEEP_JAX_CACHE='/scratch/me/jax cache'" in exports
    worker = lines[-1].split()
    assert worker[1:3] == ["-m", "distributed.cli.dask_worker"]
    args = " ".join(worker)
    assert "--nthreads 1" in args and "--nworkers 4" in args and "--preload sweep.worker" in args
    assert "--nanny" in args and "tcp://SCHEDULER-HOST:8786" in args


@pytest.mark.parametrize(
    "edit, key",
    [
        ('kind = "lsf"', "cluster.kind"),
        ('memory = "lots"', "cluster.memory"),
        ('walltime = "1 hour"', "cluster.walltime"),
        ("cores = 0", "cluster.cores"),
        ("jobs = -1", "cluster.jobs"),
        ('cores = 32\nmemory = "8GB"', "cluster.memory"),
        ('quue = "short"', "cluster.quue"),
        ('kind = "scheduler"', "cluster.address"),
    ],
)
def test_bad_cluster_keys_exit_2_naming_them(edit, key, tmp_path, capsys):
    (tmp_path / "c.toml").write_text(CONFIG + f"\n[cluster]\n{edit}\n")
    assert cli.main(["jobscript", str(tmp_path / "c.toml")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and key in err, err


def test_jobscript_of_a_local_config_is_refused(tmp_path, capsys):
    (tmp_path / "c.toml").write_text(CONFIG)
    assert cli.main(["jobscript", str(tmp_path / "c.toml")]) == 2
    assert "cluster.kind = 'local'" in capsys.readouterr().err


def test_cluster_settings_do_not_change_the_fingerprint(tmp_path):
    (tmp_path / "a.toml").write_text(CONFIG)
    (tmp_path / "b.toml").write_text(CONFIG + CLUSTER.format(kind="slurm"))
    a, b = load_config(tmp_path / "a.toml"), load_config(tmp_path / "b.toml")
    assert a.fingerprint() == b.fingerprint()


def test_workers_joining_late_and_dying_early_give_the_undisturbed_store(tmp_path):
    """`dask scheduler` and `dask worker --nthreads 1 --preload sweep.worker` processes on
    127.0.0.1: the run starts with worker A alone, worker B joins after 4 chunks, A is
    SIGKILLed after 12; B finishes. The two workers claimed different cores."""
    (tmp_path / "small.toml").write_text(CONFIG)
    ref = reference(load_config(tmp_path / "small.toml"))
    claims = tmp_path / "claims"  # a private folder for the core claims of this test
    claims.mkdir()
    cluster = DaskProcesses(tmp_path, {"TMPDIR": str(claims)})
    store = tmp_path / "late.zarr"
    try:
        address = cluster.scheduler()
        worker_a = cluster.worker("--nthreads", "1", "--preload", "sweep.worker")
        wait_for(lambda: cluster.n_workers() == 1, 60, "worker A")
        run = start_sweep(
            "run", "small.toml", "-o", store.name, "--scheduler", address, "-q",
            cwd=tmp_path, log=tmp_path / "run.log",
        )  # fmt: skip
        try:
            wait_for(lambda: chunks_done(store) >= 4, 180, "4 chunks", run)
            cluster.worker("--nthreads", "1", "--preload", "sweep.worker")  # B joins late
            wait_for(lambda: cluster.n_workers() == 2, 60, "worker B", run)
            affinity = _affinities(address)
            wait_for(lambda: chunks_done(store) >= 12, 180, "12 chunks", run)
            os.killpg(worker_a.pid, signal.SIGKILL)  # A leaves early, mid-task or not
            run.wait(timeout=240)
        finally:
            if run.poll() is None:
                os.killpg(run.pid, signal.SIGKILL)
                run.wait(timeout=30)
            run.log.close()
        out = (tmp_path / "run.log").read_text()
        assert run.returncode == 0, out
        assert f"computing {N_CHUNKS} chunks" in out and "on 1 workers" in out, out
    finally:
        cluster.close()
    assert_store_equals(store, ref)
    usable = sorted(os.sched_getaffinity(0))
    if len(usable) >= 2:  # each one-thread worker pinned to a core of its own
        assert all(len(cores) == 1 for cores in affinity.values()), affinity
        assert len({c[0] for c in affinity.values()}) == 2, affinity


def _affinities(address: str) -> dict[str, list[int]]:
    from distributed import Client

    with Client(address, timeout="20s") as c:
        return c.run(lambda: sorted(os.sched_getaffinity(0)))


def test_readme_explains_slurm_in_five_lines():
    readme = (Path(__file__).resolve().parents[2] / "README.md").read_text()
    section = readme.split("## Running on a SLURM cluster", 1)[1].split("\n## ", 1)[0]
    block = section.split("```", 2)[1].strip().splitlines()[1:]
    assert len(block) == 5, block
    assert any("sweep jobscript" in x for x in block) and any("sweep run" in x for x in block)
    assert shutil.which("bash")  # the block is shell


FAKE_SBATCH = """#!/usr/bin/env bash
# a stand-in for SLURM's sbatch: keeps a copy of the job script (as sbatch does; the caller
# deletes its file) and runs it at once, in its own session (job id = its pid)
cp "$1" "$(dirname "$0")/job-$$.sh"
setsid bash "$(dirname "$0")/job-$$.sh" > "$(dirname "$0")/job-$$.log" 2>&1 < /dev/null &
echo $! >> "$(dirname "$0")/jobs"
echo "Submitted batch job $!"
"""
FAKE_SCANCEL = """#!/usr/bin/env bash
kill -TERM -- "-$1" 2>/dev/null || true
"""
# a stand-in for `squeue --me --states=all --format="%i %T"`: the stand-in's jobs, RUNNING
# while their process group lives (the run replaces a job that has ended)
FAKE_SQUEUE = """#!/usr/bin/env bash
jobs="$(dirname "$0")/jobs"
[ -f "$jobs" ] || exit 0
while read -r pid; do
    if kill -0 -- "-$pid" 2>/dev/null; then echo "$pid RUNNING"; else echo "$pid COMPLETED"; fi
done < "$jobs"
"""


def test_a_slurm_cluster_through_dask_jobqueue_gives_the_undisturbed_store(tmp_path):
    """kind = "slurm" end to end: `sweep run` starts its scheduler, dask-jobqueue submits the
    job script through `sbatch` (here a stand-in that runs it on this machine), the job's two
    one-thread workers join, pin themselves and compute the store; the run cancels the job."""
    fake = tmp_path / "bin"
    fake.mkdir()
    for name, text in (
        ("sbatch", FAKE_SBATCH),
        ("scancel", FAKE_SCANCEL),
        ("squeue", FAKE_SQUEUE),
    ):
        (fake / name).write_text(text)
        (fake / name).chmod(0o755)
    cluster = '[cluster]\nkind = "slurm"\ncores = 2\nmemory = "4GB"\njobs = 1\ninterface = "lo"\n'
    (tmp_path / "small.toml").write_text(CONFIG + cluster)
    ref = reference(load_config(tmp_path / "small.toml"))
    from tests._cli import env, sweep

    path = f"{fake}{os.pathsep}{os.environ.get('PATH', '')}"
    try:
        r = sweep("run", "small.toml", "-o", "slurm.zarr", "-q", cwd=tmp_path, env=env(PATH=path))
    finally:  # whatever happened, no job outlives the test
        jobs = (fake / "jobs").read_text().split() if (fake / "jobs").exists() else []
        for pid in jobs:
            try:
                os.killpg(int(pid), signal.SIGKILL)
            except ProcessLookupError:
                pass
    assert len(jobs) == 1, jobs
    logs = "".join(p.read_text() for p in fake.glob("job-*.log"))
    assert r.returncode == 0, r.stdout + r.stderr + logs
    assert f"computing {N_CHUNKS} chunks" in r.stdout, r.stdout
    assert_store_equals(tmp_path / "slurm.zarr", ref)


def test_walltime_and_memory_in_set_are_the_strings_they_mean(tmp_path, capsys):
    """`--set cluster.walltime=00:10:00` (TOML reads a local time) and `cluster.memory=8GB`
    (not TOML) are taken as written, as is an unquoted walltime in the file; the job script
    retires its workers before the walltime (--lifetime, jobwatch.lifetime_args)."""
    (tmp_path / "c.toml").write_text(CONFIG + '[cluster]\nkind = "slurm"\nwalltime = 02:30:00\n')
    assert load_config(tmp_path / "c.toml").cluster.walltime == "02:30:00"
    sets = ["cluster.walltime=00:10:00", "cluster.memory=8GB"]
    cfg = load_config(tmp_path / "c.toml", sets)
    assert (cfg.cluster.walltime, cfg.cluster.memory) == ("00:10:00", "8GB")
    args = ["jobscript", str(tmp_path / "c.toml")]
    assert cli.main([*args, *(x for s in sets for x in ("--set", s))]) == 0
    script = capsys.readouterr().out
    assert "#SBATCH -t 00:10:00" in script.splitlines(), script
    assert "--lifetime 480s --lifetime-stagger 12s" in script, script


def test_workers_retire_a_margin_before_the_walltime():
    from sweep.engine.jobwatch import lifetime_args

    assert lifetime_args("00:01:00") == ["--lifetime", "45s", "--lifetime-stagger", "2s"]
    assert lifetime_args("00:10:00") == ["--lifetime", "480s", "--lifetime-stagger", "12s"]
    assert lifetime_args("01:00:00") == ["--lifetime", "3000s", "--lifetime-stagger", "60s"]
    assert lifetime_args("2-00:00:00") == ["--lifetime", "172200s", "--lifetime-stagger", "60s"]


class _Job:
    def __init__(self, job_id: str):
        self.job_id = job_id


class _JobQueue:
    """What JobWatch uses of a dask-jobqueue cluster: jobs by name, the spec, the workers the
    scheduler has, the event loop and scale(jobs=...), which submits a job per missing spec
    entry under a new name (the real one: tests/cluster, on Slurm)."""

    def __init__(self):
        self.workers, self.worker_spec, self.n = {}, {}, 0
        self.scheduler_info = {"workers": {}}
        self.loop = self
        self.scale(jobs=1)

    def add_callback(self, fn):
        fn()

    def scale(self, jobs: int):
        for name in set(self.workers) - set(self.worker_spec):
            del self.workers[name]  # SpecCluster closes (scancels) the record of a dropped job
        while len(self.worker_spec) < jobs:
            self.n += 1
            self.worker_spec[f"J-{self.n}"] = {}
            self.workers[f"J-{self.n}"] = _Job(str(self.n))


def test_ended_jobs_are_replaced_until_max_resubmits_without_progress(capsys):
    from sweep.config import ClusterSection
    from sweep.engine.jobwatch import POLL_S, JobWatch, WorkersLost

    cluster, states = _JobQueue(), {}
    section = ClusterSection(kind="slurm", max_resubmits=2, idle_timeout=30)
    w = JobWatch(cluster, section, print, states=lambda kind: states)
    clock = iter(range(0, 10_000, int(POLL_S) + 1))

    def poll(**jobs: str) -> list[str]:
        states.clear()
        states.update({k.lstrip("j"): v for k, v in jobs.items()})
        w.poll(next(clock))
        cluster.scale(jobs=len(cluster.worker_spec))  # the loop's _correct_state
        return capsys.readouterr().out.splitlines()

    assert poll(j1="PENDING") == ["sweep run: job 1 submitted"]
    assert poll(j1="RUNNING") == ["sweep run: job 1 RUNNING"]
    assert poll(j1="CANCELLED") == [
        "sweep run: job 1 ended (CANCELLED)",
        "sweep run: submitting a replacement for job 1 (1 of at most 2 without progress)",
    ]
    assert list(cluster.workers) == ["J-2"]  # a name never used before
    assert poll(j2="RUNNING")[0] == "sweep run: job 2 submitted"
    w.progressed()  # a chunk finished: the count starts again
    assert poll(j2="TIMEOUT")[-1].endswith("(1 of at most 2 without progress)")
    assert poll()[-1].endswith("(2 of at most 2 without progress)")  # job 3 no longer listed
    with pytest.raises(WorkersLost, match=r"job 4 ended \(NODE_FAIL\) after 2 replacement"):
        poll(j4="NODE_FAIL")


def test_no_worker_and_no_live_job_for_idle_timeout_ends_the_run():
    from sweep.config import ClusterSection
    from sweep.engine.jobwatch import JobWatch, WorkersLost

    cluster = _JobQueue()
    cluster.workers.clear()  # the submission failed: no job, no worker
    w = JobWatch(cluster, ClusterSection(kind="slurm", idle_timeout=30), print, lambda k: {})
    w.poll(100.0)
    w.poll(129.0)  # 29 s idle
    with pytest.raises(WorkersLost, match=r"no worker and no pending or running job for 30 s"):
        w.poll(131.0)
