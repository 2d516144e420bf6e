"""The batch jobs of a ``[cluster]`` run (kind slurm or pbs), watched while chunks remain.

Rules (docs/RELIABILITY.md, "Batch jobs"):

- A job that ends (cancelled, preempted, at its walltime, on a failed node, its workers
  retired) is replaced by a new submission while the run still has work: the run keeps
  ``cluster.jobs`` jobs.
- A replacement counts *without progress* until a chunk or batch finishes; after
  ``cluster.max_resubmits`` replacements in a row without progress the run ends
  (``WorkersLost``: exit 1, one line naming what happened and the command that resumes).
- With no worker connected and no job pending or running for ``cluster.idle_timeout`` seconds
  (a submission that fails, a queue that drops the jobs) the run ends the same way.
- Each submission and each end is one log line: the job id and the batch system's state.

The batch system's own view decides (``squeue`` for Slurm, ``qstat`` for PBS), polled at most
every ``POLL_S`` seconds from the client's waits (``sweep.engine.jobs.Tasks``), never from a
thread of its own: a ``WorkersLost`` is raised where the run waits.
"""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import time
import weakref
from collections.abc import Callable

from ..config import ClusterSection

#: seconds between two looks at the batch system
POLL_S = 2.0

#: batch states of a job that may still bring workers (everything else has ended)
ALIVE = {
    "slurm": {"PENDING", "CONFIGURING", "RUNNING", "SUSPENDED", "REQUEUED", "REQUEUE_HOLD",
              "REQUEUE_FED", "RESIZING", "SIGNALING", "STAGE_OUT"},
    "pbs": {"Q", "H", "W", "T", "R", "B", "S", "U"},
}  # fmt: skip
#: alive states that mean "not started yet"
PENDING = {
    "slurm": {"PENDING", "CONFIGURING", "REQUEUED", "REQUEUE_HOLD"},
    "pbs": {"Q", "H", "W", "T"},
}


class WorkersLost(RuntimeError):
    """A batch run that could not keep workers: the message names what happened; the store
    holds every chunk finished so far and the same command resumes it."""


def batch_states(kind: str, timeout: float = 10.0) -> dict[str, str] | None:
    """{job id: state} of this user's jobs as the batch system reports them (ended jobs while
    it keeps them: Slurm's MinJobAge, PBS's job history), or None when it does not answer."""
    if kind == "slurm":
        cmd = ["squeue", "--noheader", "--me", "--states=all", "--format=%i %T"]
    else:
        cmd = ["qstat", "-x", "-f", "-F", "json"]
    if shutil.which(cmd[0]) is None:
        return None
    try:
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, check=True)
    except (OSError, subprocess.SubprocessError):
        return None
    if kind == "slurm":
        return dict(line.split(None, 1) for line in out.stdout.splitlines() if " " in line)
    try:
        jobs = json.loads(out.stdout).get("Jobs", {})
    except ValueError:
        return None
    return {jid.split(".")[0]: str(info.get("job_state", "")) for jid, info in jobs.items()}


def lifetime_args(walltime: str) -> list[str]:
    """Worker arguments that retire a worker before its job's walltime (HH:MM:SS or
    D-HH:MM:SS): ``--lifetime`` = walltime - margin, margin = 20 % of the walltime, at least
    15 s and at most 10 min; ``--lifetime-stagger`` = a tenth of the margin, so the workers of
    a job do not all leave at once."""
    days, _, clock = walltime.rpartition("-")
    h, m, s = (int(x) for x in clock.split(":"))
    total = (int(days) if days else 0) * 86400 + h * 3600 + m * 60 + s
    margin = min(max(0.2 * total, 15.0), 600.0)
    life = max(total - margin, 5.0)
    return ["--lifetime", f"{life:.0f}s", "--lifetime-stagger", f"{margin / 10:.0f}s"]


class JobWatch:
    """JobWatch(cluster, section, log, states=batch_states): replaces the ended jobs of a
    dask-jobqueue cluster while a run has work (module docstring for the rules)."""

    def __init__(
        self,
        cluster,
        section: ClusterSection,
        log: Callable[[str], None],
        states: Callable[[str], dict[str, str] | None] = batch_states,
        label: str = "sweep run",
    ):
        self.cluster, self.section, self.log, self.states = cluster, section, log, states
        self.label = label
        self.kind = section.kind
        self.known: dict[str, str] = {}  # job id -> last state logged ("" once submitted)
        self.ended: set[str] = set()
        self.without_progress = 0
        self.replaced = 0
        self.idle_since: float | None = None
        self.last_poll = -math.inf

    def progressed(self) -> None:
        """A chunk or batch finished: replacements count from zero again."""
        self.without_progress = 0

    def _jobs(self) -> dict[str, str]:
        """{job name: job id} of the jobs the cluster has submitted (an id once sbatch said)."""
        return {
            name: str(job.job_id)
            for name, job in list(self.cluster.workers.items())
            if getattr(job, "job_id", None)
        }

    def poll(self, now: float | None = None) -> None:
        """Look at the batch system (at most every POLL_S s): log submissions and ends,
        replace ended jobs, raise WorkersLost by the rules."""
        now = time.monotonic() if now is None else now
        if now - self.last_poll < POLL_S:
            return
        self.last_poll = now
        jobs = self._jobs()
        for jid in jobs.values():
            if jid not in self.known:
                self.known[jid] = ""
                self.log(f"{self.label}: job {jid} submitted")
        states = self.states(self.kind)
        if states is None:
            return  # the batch system did not answer: nothing is decided on no news
        alive = pending = 0
        for name, jid in jobs.items():
            state = states.get(jid, "ENDED (no longer listed)")
            base = state.split()[0].rstrip("+")
            if base in ALIVE[self.kind]:
                alive += 1
                pending += base in PENDING[self.kind]
                if self.known.get(jid) != base:
                    if self.known.get(jid) or base not in PENDING[self.kind]:
                        self.log(f"{self.label}: job {jid} {base}")
                    self.known[jid] = base
                continue
            if jid in self.ended:
                continue
            self.ended.add(jid)
            self.log(f"{self.label}: job {jid} ended ({state})")
            self._replace(name, jid, state)
        workers = len(self.cluster.scheduler_info.get("workers", {}))
        if workers or alive:
            self.idle_since = None
        elif self.idle_since is None:
            self.idle_since = now
        elif now - self.idle_since >= self.section.idle_timeout:
            raise WorkersLost(
                f"no worker and no pending or running job for {self.section.idle_timeout:g} s "
                "(cluster.idle_timeout)"
            )

    def _replace(self, name: str, jid: str, state: str) -> None:
        if self.without_progress >= self.section.max_resubmits:
            raise WorkersLost(
                f"job {jid} ended ({state}) after {self.without_progress} replacement jobs "
                f"ended with no chunk finished (cluster.max_resubmits = "
                f"{self.section.max_resubmits})"
            )
        self.without_progress += 1
        self.replaced += 1
        self.log(
            f"{self.label}: submitting a replacement for job {jid} ({self.without_progress} "
            f"of at most {self.section.max_resubmits} without progress)"
        )
        cluster = self.cluster

        def resubmit() -> None:  # on the cluster's event loop: its state is not shared
            # one job more while the ended one still holds its name, so the new job gets a
            # name never used (a late loss notice of the old name cannot close the new job);
            # then the ended job's spec goes: its record is closed (scancel of an ended job)
            cluster.scale(jobs=len(cluster.worker_spec) + 1)
            cluster.worker_spec.pop(name, None)

        cluster.loop.add_callback(resubmit)


#: the watch of each batch client (``batch_client``); a client without one is not watched
_WATCHES: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def watch(client, job_watch: JobWatch) -> None:
    """Watch ``client``'s batch jobs with ``job_watch`` while the run waits on it."""
    _WATCHES[client] = job_watch


def watch_of(client) -> JobWatch | None:
    """The JobWatch of ``client``, or None (local workers, a scheduler of its own)."""
    try:
        return _WATCHES.get(client)
    except TypeError:
        return None


def wait_for_a_worker(client) -> None:
    """Block until a worker has joined; a watched client polls its jobs meanwhile (a run
    whose jobs all end before any worker joins ends instead of waiting)."""
    job_watch = watch_of(client)
    if job_watch is None:
        client.wait_for_workers(1)
        return
    while not client.nthreads():
        job_watch.poll()
        try:
            client.wait_for_workers(1, timeout=POLL_S)
        except TimeoutError:
            continue
