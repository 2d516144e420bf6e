"""[cluster]: where the workers come from (local, a scheduler, a batch system)."""

from __future__ import annotations

import datetime
import math
import re
import unicodedata
from typing import Any, Literal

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
_ENV_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
#: a network interface name (the worker command takes it as one argument)
_INTERFACE = re.compile(r"[A-Za-z0-9_.:@-]+")
#: what a Dask scheduler address looks like: PROTOCOL://HOST:PORT or HOST:PORT (fullmatch)
SCHEDULER_ADDRESS = re.compile(
    r"((tcp|tls|ucx|ws|wss)://)?(\[[0-9a-fA-F:]+\]|[A-Za-z0-9_.-]+)(:\d{1,5})?|inproc://\S+"
)
#: the directive prefix of each batch kind: a job script's header lines start with it
DIRECTIVE_PREFIX = {"slurm": "#SBATCH", "pbs": "#PBS"}
#: Unicode categories no [cluster] string may hold: control characters (newline, carriage
#: return, tab, NEL, ...), invisible format characters, line and paragraph separators
_FORBIDDEN = {"Cc", "Cf", "Cs", "Zl", "Zp"}
#: the [cluster] strings that become one word of a directive or of the worker command
_WORDS = ("queue", "account", "interface", "log_directory")
_NAMED = {"\n": "a newline", "\r": "a carriage return", "\t": "a tab"}
_ONE_LINE = (
    "allowed: printable characters on one line (no newline, carriage return, tab or other "
    "control character)"
)


def _shown(value: str, end: int) -> str:
    """The value up to and including position ``end``, as repr, '...' if cut: an error never
    prints what follows a line break."""
    cut = value[: end + 1]
    return f"{cut!r}... ({len(value)} characters)" if len(cut) < len(value) else repr(cut)


def check_one_line(key_name: str, value: str) -> str:
    """``value``, or ValueError naming ``key_name``, the value and its first control
    character: a [cluster] string goes into a job script line or a command as it is."""
    for i, ch in enumerate(value):
        if unicodedata.category(ch) in _FORBIDDEN:
            name = unicodedata.name(ch, "")
            what = _NAMED.get(ch) or (f"the character {name}" if name else "a control character")
            raise ValueError(
                f"{key_name} = {_shown(value, i)}: holds {what} (U+{ord(ch):04X}) at position "
                f"{i}; {_ONE_LINE}"
            )
    return value


def check_word(key_name: str, value: str) -> str:
    """``value`` without whitespace (one word of a directive line), or ValueError."""
    check_one_line(key_name, value)
    if not value:
        raise ValueError(f"{key_name} = '': allowed: a name; leave the key out for none")
    for i, ch in enumerate(value):
        if ch.isspace():
            raise ValueError(
                f"{key_name} = {_shown(value, i)}: holds a space at position {i}; allowed: one "
                "word without spaces (it is one argument of a directive)"
            )
    return value


def _strings(key_name: str, value: Any) -> None:
    """Every string of a raw [cluster] value (a string, a list, a table's keys and values)
    on one line."""
    if isinstance(value, str):
        check_one_line(key_name, value)
    elif isinstance(value, list):
        for i, v in enumerate(value):
            _strings(f"{key_name}[{i}]", v)
    elif isinstance(value, dict):
        for k, v in value.items():
            if isinstance(k, str):
                check_one_line(f"{key_name} key", k)
            _strings(f"{key_name}.{k}", v)


class ClusterSection(StrictSection):
    """[cluster]: local processes (default), a running scheduler, or batch jobs through
    dask-jobqueue (SLURM, PBS) with one single-threaded worker process per core.

    Every string is one line of printable characters (it goes into a job script or a
    scheduler call as it is); queue, account, interface, log_directory and address are one
    word each; a directive is one directive with its kind's prefix."""

    kind: Literal["local", "scheduler", "slurm", "pbs"] = key(
        "local", doc="where the workers come from: local processes, a running scheduler, batch jobs"
    )
    address: str | None = key(
        None, doc='kind = "scheduler": the scheduler\'s address (--scheduler wins)'
    )
    queue: str | None = key(None, doc="batch kinds: the queue (partition), one word")
    account: str | None = key(None, doc="batch kinds: the account, one word")
    cores: int = key(8, ge=1, le=1024, doc="cores of ONE job (one worker process each)")
    memory: str | None = key(
        None, doc='memory of one job, e.g. "16GB" (default 2 GB per core); each worker gets '
        "memory / cores",
    )  # fmt: skip
    walltime: str = key("01:00:00", doc="walltime of one job, HH:MM:SS or D-HH:MM:SS")
    jobs: int = key(
        1, ge=1, le=10_000, doc="batch jobs to keep: an ended job is replaced while chunks remain"
    )
    max_resubmits: int = key(
        5, ge=0, le=10_000,
        doc="batch kinds: replacement jobs in a row without a chunk finished before the run ends "
        "(exit 1, the resume command named)",
    )  # fmt: skip
    idle_timeout: float = key(
        300.0, gt=0, le=7 * 86400, units="s",
        doc="batch kinds: the run ends (exit 1) after this long with no worker and no pending "
        "or running job",
    )  # fmt: skip
    python: str | None = key(
        None, doc="the python of the worker environment (shell-quoted in the worker command)"
    )
    prologue: list[str] = key(
        [], doc="shell lines run before the worker starts, one line each, no directive"
    )
    env: dict[str, str] = key({}, doc="environment variables of the workers (values shell-quoted)")
    interface: str | None = key(None, doc='network interface of the workers, e.g. "ib0"')
    directives: list[str] = key(
        [], doc='extra batch directives, one each with the kind\'s prefix, e.g. "#SBATCH '
        '--gres=gpu:1" (slurm) or "#PBS -l place=excl" (pbs)',
    )  # fmt: skip
    log_directory: str | None = key(None, doc="folder of the job logs")
    connect_timeout: float = key(
        20.0, gt=0, le=300, units="s",
        doc="the longest a connection to a running scheduler (kind \"scheduler\", --scheduler) "
        "may take, connect and handshake together",
    )  # fmt: skip

    @model_validator(mode="before")
    @classmethod
    def _one_line_strings(cls, data: Any):
        # before any other check: no value with a line break reaches a job script or an error
        if isinstance(data, dict):
            for name, value in data.items():
                _strings(f"cluster.{name}", value)
        return data

    @field_validator(*_WORDS)
    @classmethod
    def _words(cls, v: str | None, info) -> str | None:
        if v is not None:
            check_word(f"cluster.{info.field_name}", v)
        if v is not None and info.field_name == "interface" and not _INTERFACE.fullmatch(v):
            raise ValueError(
                f"cluster.interface = {v!r}: not a network interface name; allowed: letters, "
                'digits and . _ : @ -, e.g. "ib0"'
            )
        return v

    @field_validator("address")
    @classmethod
    def _scheduler_address(cls, v: str | None) -> str | None:
        if v is not None and not SCHEDULER_ADDRESS.fullmatch(check_word("cluster.address", v)):
            raise ValueError(
                f"cluster.address = {v!r}: not a scheduler address; allowed: "
                'PROTOCOL://HOST:PORT or HOST:PORT, e.g. "tcp://10.0.0.1:8786"'
            )
        return v

    @field_validator("prologue")
    @classmethod
    def _prologue(cls, v: list[str]) -> list[str]:
        for i, line in enumerate(v):
            if line.lstrip().startswith(tuple(DIRECTIVE_PREFIX.values())):
                raise ValueError(
                    f"cluster.prologue[{i}] = {line!r}: a directive line; allowed: shell "
                    "lines (a directive goes in cluster.directives)"
                )
        return v

    @model_validator(mode="after")
    def _directives(self):
        prefixes = (
            (DIRECTIVE_PREFIX[self.kind],)
            if self.kind in DIRECTIVE_PREFIX
            else tuple(DIRECTIVE_PREFIX.values())
        )
        for i, d in enumerate(self.directives):
            if not any(re.fullmatch(rf"{re.escape(p)} -\S.*", d) for p in prefixes):
                want = " or ".join(f'"{p} -OPTION"' for p in prefixes)
                raise ValueError(
                    f"cluster.directives[{i}] = {d!r}: allowed: one directive, {want} "
                    f'(cluster.kind = {self.kind!r}), e.g. "{prefixes[0]} '
                    f'{"--exclusive" if prefixes[0] == "#SBATCH" else "-l place=excl"}"'
                )
        return self

    def directive_options(self) -> list[str]:
        """The directives without their prefix and its space (dask-jobqueue writes them)."""
        return [d.split(" ", 1)[1] for d in self.directives]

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

    @field_validator("walltime", mode="before")
    @classmethod
    def _walltime_as_written(cls, v: Any) -> Any:
        # TOML reads 01:00:00 unquoted (a file, --set) as a local time: the walltime it means
        if isinstance(v, datetime.time) and not v.microsecond:
            return v.strftime("%H:%M:%S")
        return v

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
            if not _ENV_NAME.fullmatch(var):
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
