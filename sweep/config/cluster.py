"""[cluster]: where the workers come from (local, a scheduler, a batch system)."""

from __future__ import annotations

import math
import re
from typing import Literal

from pydantic import field_validator, model_validator

from .fields import StrictSection, key

# -- [cluster]: where the workers come from ---------------------------------------------------

#: least memory a worker process may get (a JAX worker holds its compiled chunk programs)
MIN_WORKER_MEMORY = 512 * 2**20
_UNITS = {"B": 1, "kB": 10**3, "KB": 10**3, "MB": 10**6, "GB": 10**9, "TB": 10**12,
          "KiB": 2**10, "MiB": 2**20, "GiB": 2**30, "TiB": 2**40}  # fmt: skip


def _bytes(size: str) -> float:
    m = re.match(r"^(\d+(?:\.\d+)?)\s*([A-Za-z]+)$", size.strip())
    return float(m[1]) * _UNITS[m[2]] if m and m[2] in _UNITS else math.nan


_MEMORY = re.compile(r"^\d+(\.\d+)?\s*(B|kB|KB|MB|GB|TB|KiB|MiB|GiB|TiB)$")
_WALLTIME = re.compile(r"^(\d+-)?\d{1,3}:[0-5]\d:[0-5]\d$")
_ENV_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


class ClusterSection(StrictSection):
    """[cluster]: local processes (default), a running scheduler, or batch jobs through
    dask-jobqueue (SLURM, PBS) with one single-threaded worker process per core."""

    kind: Literal["local", "scheduler", "slurm", "pbs"] = key(
        "local", doc="where the workers come from: local processes, a running scheduler, batch jobs"
    )
    address: str | None = key(
        None, doc='kind = "scheduler": the scheduler\'s address (--scheduler wins)'
    )
    queue: str | None = key(None, doc="batch kinds: the queue (partition)")
    account: str | None = key(None, doc="batch kinds: the account")
    cores: int = key(8, ge=1, le=1024, doc="cores of ONE job (one worker process each)")
    memory: str | None = key(
        None, doc='memory of one job, e.g. "16GB" (default 2 GB per core); each worker gets '
        "memory / cores",
    )  # fmt: skip
    walltime: str = key("01:00:00", doc="walltime of one job, HH:MM:SS or D-HH:MM:SS")
    jobs: int = key(1, ge=1, le=10_000, doc="batch jobs to submit")
    python: str | None = key(None, doc="the python of the worker environment")
    prologue: list[str] = key([], doc="shell lines run before the worker starts")
    env: dict[str, str] = key({}, doc="environment variables of the workers")
    interface: str | None = key(None, doc='network interface of the workers, e.g. "ib0"')
    directives: list[str] = key([], doc="extra scheduler directives")
    log_directory: str | None = key(None, doc="folder of the job logs")

    @field_validator("memory")
    @classmethod
    def _memory(cls, v: str | None) -> str | None:
        if v is not None and not _MEMORY.match(v.strip()):
            raise ValueError(f'cluster.memory = {v!r}: expected a size such as "8GB" or "512MiB"')
        return None if v is None else v.strip()

    @property
    def job_memory(self) -> str:
        """The memory of one job: ``memory``, or 2 GB per core."""
        return self.memory or f"{2 * self.cores}GB"

    @field_validator("walltime")
    @classmethod
    def _walltime(cls, v: str) -> str:
        if not _WALLTIME.match(v.strip()):
            raise ValueError(
                f'cluster.walltime = {v!r}: expected HH:MM:SS or D-HH:MM:SS, e.g. "01:00:00"'
            )
        return v.strip()

    @field_validator("env")
    @classmethod
    def _env(cls, v: dict[str, str]) -> dict[str, str]:
        for var in v:
            if not _ENV_NAME.match(var):
                raise ValueError(f"cluster.env var {var!r} is not an environment variable name")
        return v

    @model_validator(mode="after")
    def _per_worker_memory(self):
        per_worker = _bytes(self.job_memory) / self.cores
        if per_worker < MIN_WORKER_MEMORY:
            raise ValueError(
                f"cluster.memory = {self.job_memory!r} for cluster.cores = {self.cores}: "
                f"{per_worker / 2**20:.0f} MiB per worker process, below the "
                f"{MIN_WORKER_MEMORY / 2**20:.0f} MiB a JAX worker needs; give more memory"
            )
        return self

    @model_validator(mode="after")
    def _address(self):
        if self.kind == "scheduler" and not self.address:
            raise ValueError(
                "cluster.address is missing: cluster.kind = 'scheduler' needs the address of a "
                'running scheduler, e.g. "tcp://10.0.0.1:8786" (or give --scheduler)'
            )
        return self


#: settings that cannot change a result, left out of the fingerprint (section -> keys; None:
#: the whole section): where and how fast a sweep runs, and how big it may be
