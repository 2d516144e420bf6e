"""The numerical environment a store's chunks are computed in: part of their provenance.

Two processes that differ in one of these may give other bits for the same chunk, so a store
records them (``numerics_*`` attributes) and a run in another environment is refused unless
it is asked to mix them (``--allow-mixed``; the store is then marked ``numerics_mixed``):

- ``jax``, ``jaxlib``: the installed versions (package metadata, nothing imported);
- ``xla_flags``: the process's XLA_FLAGS once ``kernels.configure_jax`` has run (what XLA
  reads when its CPU backend starts), whitespace normalised;
- ``isa``: the instruction set XLA:CPU compiles for: the machine, then the best tier the CPU's
  features give (``kernels.cpu_features``, /proc/cpuinfo: SSE4_2, AVX, AVX2 with FMA, AVX512),
  capped by ``--xla_cpu_max_isa`` where XLA_FLAGS sets one. JAX reports no ISA of its own (a
  CPU device's kind is "cpu"); XLA:CPU compiles for the host's features up to that cap,
  which is what this reads, cheaply and without starting a backend;
- ``precision``: the config's ``integrator.precision`` (JAX float64 is on in every worker).

Each process computes its own environment once (``process_environment``, cached). The
checks: a local run (its workers are this machine's processes, with this environment)
compares its own with the store's before anything changes; every run compares the workers
present when it starts; and each task carries the run's environment (``Records.environment``),
which a worker compares with its own once per run (``check_worker``), so a worker that joins
later in another environment refuses to compute.
"""

from __future__ import annotations

import datetime as _dt
import os
import platform
import shlex
import socket
from collections.abc import Mapping
from functools import cache
from importlib.metadata import PackageNotFoundError, version
from typing import Any

import kernels

from ..config import Config, ConfigError
from .jobwatch import wait_for_a_worker

#: the keys of an environment, in the order they are reported
KEYS = ("jax", "jaxlib", "xla_flags", "isa", "precision")
#: the store attribute of each key
ATTR = {k: f"numerics_{k}" for k in KEYS}
#: one line per run that computed in the store: "<UTC time> key=value ..." (shell quoting)
RUNS_ATTR = "numerics_runs"
#: 1 once chunks of more than one environment are in the store
MIXED_ATTR = "numerics_mixed"

#: x86 tiers in increasing order, with the feature flags each needs
_X86_TIERS = (("SSE4_2", ("sse4_2",)), ("AVX", ("avx",)), ("AVX2", ("avx2", "fma")),
              ("AVX512", ("avx512f",)))  # fmt: skip


class EnvironmentMismatch(ConfigError):
    """A run, or a worker, is in another numerical environment than the store's chunks."""


def _version(name: str) -> str:
    try:
        return version(name)
    except PackageNotFoundError:
        return "unknown"


def instruction_set(features: frozenset[str], flags: str, machine: str) -> str:
    """instruction_set(features, flags, machine) -> e.g. "x86_64 AVX2": the best tier of the
    CPU's ``features`` capped by ``--xla_cpu_max_isa`` in ``flags`` (x86; a cap at or above
    AVX512 leaves the tier); other machines: the machine and its vector extension (SVE,
    NEON) where the features name one."""
    if machine.lower() not in ("x86_64", "amd64", "i686", "i386"):
        ext = "SVE" if "sve" in features else "NEON" if features & {"asimd", "neon"} else ""
        return f"{machine} {ext}".strip()
    names = [name for name, _ in _X86_TIERS]
    rank = -1
    for i, (_, needs) in enumerate(_X86_TIERS):
        if all(f in features for f in needs):
            rank = i
    cap = kernels.xla_max_isa(flags)
    if cap is not None and cap in names[:-1]:
        rank = min(rank, names.index(cap))
    return f"{machine} {names[rank] if rank >= 0 else 'baseline'}"


@cache
def process_environment() -> dict[str, str]:
    """process_environment() -> {jax, jaxlib, xla_flags, isa} of this process, computed once
    (call it after ``kernels.configure_jax``: the CLI and every worker setup do)."""
    flags = " ".join(os.environ.get("XLA_FLAGS", "").split())
    return {
        "jax": _version("jax"),
        "jaxlib": _version("jaxlib"),
        "xla_flags": flags,
        "isa": instruction_set(kernels.cpu_features(), flags, platform.machine()),
    }


def environment(cfg: Config) -> dict[str, str]:
    """environment(cfg) -> this process's environment for ``cfg`` (its precision added)."""
    return {**process_environment(), "precision": str(cfg.integrator.precision)}


def stored_environment(attrs: Mapping[str, Any]) -> dict[str, str] | None:
    """The environment a store records (None: a store of an earlier version records none)."""
    if ATTR["isa"] not in attrs:
        return None
    return {k: str(attrs.get(ATTR[k], "")) for k in KEYS}


def differences(want: Mapping[str, str], have: Mapping[str, str]) -> list[tuple[str, str, str]]:
    """(key, wanted value, actual value) of every key on which two environments differ (a
    key one of them lacks is not compared)."""
    return [(k, want[k], have[k]) for k in KEYS if k in want and k in have and want[k] != have[k]]


def _diff_text(diff: list[tuple[str, str, str]], theirs: str, mine: str) -> str:
    return "; ".join(f"{k}: {theirs} {a!r}, {mine} {b!r}" for k, a, b in diff)


def check_environment(
    store: str, stored: Mapping[str, str] | None, have: Mapping[str, str], allow_mixed: bool
) -> bool:
    """Whether this run's environment ``have`` differs from the store's ``stored``;
    EnvironmentMismatch (exit 2, naming each key and both values) when it does and
    ``allow_mixed`` is off."""
    diff = differences(stored, have) if stored else []
    if diff and not allow_mixed:
        raise EnvironmentMismatch(
            f"store {store!r} was computed in another numerical environment ("
            f"{_diff_text(diff, 'store', 'this run')}): its chunks would mix results that "
            "need not be bitwise equal; run it in the store's environment, or pass "
            "--allow-mixed to mix them (the store is then marked mixed)"
        )
    return bool(diff)


def worker_environments(client, cfg: Config) -> dict[str, dict[str, str]]:
    """{worker address: environment} of the workers the client has now, once at least one
    has joined (a batch cluster's jobs start after the run; each worker computes its own
    environment once per process)."""
    if not client.nthreads():
        wait_for_a_worker(client)  # a batch run's jobs are watched meanwhile
    found = client.run(process_environment)
    precision = str(cfg.integrator.precision)
    return {addr: {**env, "precision": precision} for addr, env in sorted(found.items())}


def check_worker_environments(
    client, cfg: Config, store: str, stored: Mapping[str, str] | None, allow_mixed: bool
) -> tuple[list[dict[str, str]], bool]:
    """The environments of the workers present (in first-seen order) and whether they mix
    with the store's ``stored`` or one another.

    Raises
    ------
    EnvironmentMismatch
        A worker differs from the store's environment (or, for a new store, from the first
        worker) and ``allow_mixed`` is off; the message names the worker, keys and values.
    """
    found = worker_environments(client, cfg)
    envs: list[dict[str, str]] = []
    for env in found.values() or [environment(cfg)]:
        if env not in envs:
            envs.append(env)
    want = dict(stored) if stored else envs[0]
    for addr, env in found.items():
        diff = differences(want, env)
        if diff and not allow_mixed:
            first = next(iter(found))
            whose = f"store {store!r}" if stored else f"the run's first worker {first}"
            label = "store" if stored else "first worker"
            raise EnvironmentMismatch(
                f"worker {addr} computes in another numerical environment than {whose} "
                f"({_diff_text(diff, label, 'worker')}); start the workers in one environment "
                "(the store's), or pass --allow-mixed to mix them (the store is then marked "
                "mixed)"
            )
    mixed = any(differences(want, env) for env in envs)
    return envs, mixed


def expectation(env: Mapping[str, str]) -> tuple[tuple[str, str], ...]:
    """What a task carries (``Records.environment``): the process keys of ``env``."""
    return tuple((k, env[k]) for k in KEYS if k in env and k != "precision")


def check_worker(expected: tuple[tuple[str, str], ...]) -> None:
    """In a worker, before it computes a run's task: EnvironmentMismatch unless this process
    is in the run's environment ``expected`` (nothing expected: nothing checked)."""
    if not expected:
        return
    diff = differences(dict(expected), process_environment())
    if diff:
        who = f"{socket.gethostname()}:{os.getpid()}"
        raise EnvironmentMismatch(
            f"worker {who} computes in another numerical environment than its run "
            f"({_diff_text(diff, 'run', 'worker')}); it computes nothing "
            "for it (pass --allow-mixed to the run to mix environments)"
        )


def run_line(env: Mapping[str, str]) -> str:
    """One line of ``numerics_runs``: the UTC time, then key=value of each key."""
    now = _dt.datetime.now(_dt.UTC).replace(microsecond=0).isoformat()
    return shlex.join([now, *(f"{k}={env.get(k, '')}" for k in KEYS)])


def parse_line(line: str) -> dict[str, str]:
    """The environment of one ``numerics_runs`` line ({} if it cannot be read)."""
    try:
        parts = shlex.split(line)
    except ValueError:
        return {}
    return dict(p.split("=", 1) for p in parts[1:] if "=" in p)


def record_update(
    attrs: Mapping[str, Any], envs: list[dict[str, str]], mixed: bool
) -> dict[str, Any]:
    """The root attributes a run that computes writes: the store's environment where it
    records none yet (a new store: this run's), one ``numerics_runs`` line per environment of
    this run, and ``numerics_mixed`` = 1 once environments mix."""
    out: dict[str, Any] = {}
    if stored_environment(attrs) is None:
        out.update({ATTR[k]: envs[0].get(k, "") for k in KEYS})
    out[RUNS_ATTR] = [*attrs.get(RUNS_ATTR, []), *(run_line(e) for e in envs)]
    out[MIXED_ATTR] = int(bool(attrs.get(MIXED_ATTR, 0)) or mixed or len(envs) > 1)
    return out


def describe(env: Mapping[str, str]) -> str:
    """One line: "jax 0.4.38, jaxlib 0.4.38, isa x86_64 AVX2, XLA_FLAGS '...', float64"."""
    return (
        f"jax {env.get('jax')}, jaxlib {env.get('jaxlib')}, isa {env.get('isa')}, "
        f"XLA_FLAGS {env.get('xla_flags', '')!r}, {env.get('precision')}"
    )


def status_lines(attrs: Mapping[str, Any]) -> list[str]:
    """The lines of `sweep status` (and of --verify): the store's environment, and, for a
    mixed store, every environment its runs computed in and the keys that differ."""
    stored = stored_environment(attrs)
    if stored is None:
        return ["numerics         - (not recorded: a store of an earlier version)"]
    lines = [f"numerics         {describe(stored)}"]
    if not int(attrs.get(MIXED_ATTR, 0) or 0):
        return lines
    envs: list[dict[str, str]] = [stored]
    for line in attrs.get(RUNS_ATTR, []):
        env = parse_line(str(line))
        if env and env not in envs and differences(stored, env):
            envs.append(env)
    keys = [k for k in KEYS if len({e.get(k) for e in envs}) > 1]
    what = "; ".join(f"{k} " + " / ".join(repr(e.get(k, "")) for e in envs) for k in keys)
    lines.append(
        f"mixed            chunks of {len(envs)} numerical environments ({what}): resumed "
        "with --allow-mixed, its values need not be bitwise those of one environment"
    )
    return lines
