"""Child processes of the benchmarks: their environment (``child_env``: the repo and
benchmarks/ on the path, thread counts, an ISA limit; ``reexec_under``), timing from outside
(``run_process``: wall and CPU time, the load the rest of the machine put on it meanwhile,
optionally the peak RSS of the process tree), ``call`` (a function of benchmarks/ in a fresh
interpreter, JSON in and out) and ``wait_quiet``.

The parent side imports neither JAX nor numba, so a parent never sets up a backend that its
children are meant to configure.
"""

from __future__ import annotations

import importlib
import json
import math
import os
import resource
import subprocess
import sys
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent


#: XLA_FLAGS as this process got them: a parent importing kernels later may add flags to its
#: own environment, which must not leak into the children it starts
USER_XLA_FLAGS = os.environ.get("XLA_FLAGS", "")

#: ISA limit -> (XLA's --xla_cpu_max_isa value, the CPU numba is told to compile for).
#: numba takes the host's features unless NUMBA_CPU_FEATURES is set, so a limit sets it empty:
#: the named CPU's own features then apply.
ISA_LIMITS = {
    "SSE4_2": ("SSE4_2", "nehalem"),
    "AVX": ("AVX", "sandybridge"),
    "AVX2": ("AVX2", "haswell"),
    "AVX512": ("AVX512", "skylake-avx512"),
}

#: environment marker of a script restarted under an ISA limit (reexec_under)
ISA_MARKER = "MAGPEND_BENCH_ISA"


# -- environments -----------------------------------------------------------------------------


def merge_xla_flags(*groups: str) -> str:
    """One XLA_FLAGS string from several; a later ``--name=value`` replaces an earlier one."""
    out: dict[str, str] = {}
    for group in groups:
        for flag in (group or "").split():
            out[flag.split("=", 1)[0]] = flag
    return " ".join(out.values())


def isa_env(isa: str) -> dict[str, str]:
    """The environment that limits XLA and numba to ``isa`` (a key of ISA_LIMITS) in a new
    process: XLA_FLAGS gets ``--xla_cpu_max_isa``; numba compiles for a CPU of that ISA."""
    key = isa.upper().replace("-", "").replace(".", "_")
    if key not in ISA_LIMITS:
        raise ValueError(f"isa = {isa!r} is not a known limit; allowed: {', '.join(ISA_LIMITS)}")
    xla, numba_cpu = ISA_LIMITS[key]
    return {
        "XLA_FLAGS": f"--xla_cpu_max_isa={xla}",
        "NUMBA_CPU_NAME": numba_cpu,
        "NUMBA_CPU_FEATURES": "",
        ISA_MARKER: key,
    }


def child_env(
    cores: int | None = None,
    isa: str | None = None,
    xla_flags: Iterable[str] = (),
    extra: Mapping[str, str] | None = None,
) -> dict[str, str]:
    """child_env(cores=None, isa=None, xla_flags=(), extra=None) -> environment of a child.

    The repo and benchmarks/ lead PYTHONPATH (this checkout, not an installed copy). cores:
    JAX gets that many CPU devices (``--xla_force_host_platform_device_count``), numba that many
    threads, BLAS/OpenMP one. isa: an ISA limit (``isa_env``). xla_flags: more XLA flags, after
    the user's own (a later flag of the same name wins). extra: set last.
    """
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(
        p for p in (str(ROOT), str(HERE), os.environ.get("PYTHONPATH", "")) if p
    )
    flags = [USER_XLA_FLAGS]
    if cores:
        flags.append(f"--xla_force_host_platform_device_count={cores}")
        env["NUMBA_NUM_THREADS"] = str(cores)
        for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
            env[k] = "1"
    if isa:
        limit = isa_env(isa)
        flags.append(limit.pop("XLA_FLAGS"))
        env.update(limit)
    flags.extend(xla_flags)
    merged = merge_xla_flags(*flags)
    if merged:
        env["XLA_FLAGS"] = merged
    else:
        env.pop("XLA_FLAGS", None)
    env.update(extra or {})
    return env


def reexec_under(isa: str | None) -> None:
    """Restart this script under the ISA limit ``isa`` unless it already runs under it (no-op
    for None). Call it first in main(): the limit must be set before JAX or numba start."""
    if not isa:
        return
    key = isa_env(isa)[ISA_MARKER]
    if os.environ.get(ISA_MARKER) == key:
        return
    sys.stdout.flush()
    sys.stderr.flush()
    argv = [sys.executable, *sys.orig_argv[1:]]
    os.execve(sys.executable, argv, child_env(isa=key))


def jax_process() -> None:
    """Set this process up for the benchmarks' JAX work, as every entry point does:
    ``kernels.configure_jax()`` (float64 on, the CPU's XLA flags; call before JAX computes)."""
    import kernels

    kernels.configure_jax()


# -- child processes --------------------------------------------------------------------------


def _cpu_busy() -> float:
    """System-wide busy CPU seconds (all cores) so far, from /proc/stat; NaN elsewhere."""
    try:
        with open("/proc/stat") as f:
            vals = [float(v) for v in f.readline().split()[1:]]
    except OSError:
        return math.nan
    idle = vals[3] + (vals[4] if len(vals) > 4 else 0.0)
    return (sum(vals[:8]) - idle) / os.sysconf("SC_CLK_TCK")


def other_load(seconds: float = 1.0) -> float:
    """Cores busy on this machine over the next ``seconds`` (none of them ours)."""
    b0, t0 = _cpu_busy(), time.perf_counter()
    time.sleep(seconds)
    return (_cpu_busy() - b0) / (time.perf_counter() - t0)


def wait_quiet(max_load: float, timeout: float) -> float:
    """Wait (up to ``timeout`` s) until other processes use less than ``max_load`` cores;
    returns the last load seen. Other users of a shared machine skew every wall time."""
    if timeout <= 0:
        return math.nan
    t_end = time.perf_counter() + timeout
    load = other_load()
    while load > max_load and time.perf_counter() < t_end:
        load = other_load(2.0)
    return load


@dataclass
class ChildRun:
    """A finished child process: returncode, wall (s, start to exit), cpu_s (its CPU time and
    that of the children it waited for), other_cores (cores the rest of the machine used
    meanwhile), stdout, stderr, peak_rss_mb (process tree, sampled; NaN unless asked for),
    result (what ``call`` parsed from its last stdout line)."""

    cmd: list[str]
    returncode: int
    wall: float
    cpu_s: float
    other_cores: float
    stdout: str
    stderr: str
    peak_rss_mb: float = math.nan
    result: Any = None

    def check(self) -> ChildRun:
        """self, or RuntimeError with the tail of its output if it failed."""
        if self.returncode != 0:
            tail = (self.stderr or self.stdout).strip().splitlines()[-8:]
            raise RuntimeError(
                f"{Path(self.cmd[1]).name if len(self.cmd) > 1 else self.cmd[0]} exited "
                f"{self.returncode}: " + " | ".join(tail)
            )
        return self


def _tree_rss(proc) -> int:
    import psutil

    total = 0
    for p in [proc, *proc.children(recursive=True)]:
        try:
            total += p.memory_info().rss
        except psutil.Error:
            pass
    return total


def run_process(
    cmd: Sequence[str],
    *,
    env: Mapping[str, str] | None = None,
    input: str | None = None,
    cwd: Path | str = ROOT,
    sample_rss: bool = False,
    timeout: float | None = None,
) -> ChildRun:
    """run_process(cmd, env=None, input=None, cwd=ROOT, sample_rss=False) -> ChildRun.

    Timed from outside (interpreter start to exit). sample_rss: the resident set size of the
    whole process tree (the child and its workers) every 0.2 s, with psutil.
    """
    env = dict(child_env() if env is None else env)
    ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    busy0, t0 = _cpu_busy(), time.perf_counter()
    peak = math.nan
    if sample_rss:
        import psutil

        proc = psutil.Popen(
            list(cmd),
            env=env,
            cwd=cwd,
            stdin=subprocess.PIPE if input is not None else subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        import threading  # communicate() in a thread; this one samples meanwhile

        box: dict[str, str] = {}

        def talk():
            box["out"], box["err"] = proc.communicate(input)

        th = threading.Thread(target=talk, daemon=True)
        th.start()
        peak_b = 0
        while th.is_alive():
            try:
                peak_b = max(peak_b, _tree_rss(proc))
            except psutil.Error:
                pass
            th.join(0.2)
        out, err, rc = box.get("out", ""), box.get("err", ""), proc.returncode
        peak = peak_b / 2**20
    else:
        p = subprocess.run(
            list(cmd), env=env, cwd=cwd, input=input, capture_output=True, text=True,
            timeout=timeout,
        )  # fmt: skip
        out, err, rc = p.stdout, p.stderr, p.returncode
    wall, busy1 = time.perf_counter() - t0, _cpu_busy()
    ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    own = (ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime)
    other = max((busy1 - busy0) - own, 0.0) / wall if wall > 0 else math.nan
    return ChildRun(list(cmd), rc, wall, own, other, out, err, peak)


def call(
    target: str,
    payload: Any = None,
    *,
    env: Mapping[str, str] | None = None,
    sample_rss: bool = False,
) -> ChildRun:
    """call("module:function", payload, env=None) -> ChildRun whose ``result`` is
    ``module.function(payload)`` computed in a fresh interpreter (``_harness.py --call``,
    benchmarks/ on its path): payload and result travel as JSON. Raises RuntimeError if the
    child fails."""
    cmd = [sys.executable, str(HERE / "_harness.py"), "--call", target]
    run = run_process(cmd, env=env, input=json.dumps(payload), sample_rss=sample_rss).check()
    lines = run.stdout.strip().splitlines()
    if not lines:
        raise RuntimeError(f"{target}: the child printed no result")
    run.result = json.loads(lines[-1])
    return run


def serve_call(target: str) -> int:
    """The child side of ``call``: payload on stdin, the JSON result as the last stdout line."""
    sys.path[:0] = [str(ROOT), str(HERE)]
    jax_process()  # the child's entry point: before the target can start JAX
    module, _, name = target.partition(":")
    fn = getattr(importlib.import_module(module), name)
    payload = json.loads(sys.stdin.read() or "null")
    result = fn(payload)
    sys.stdout.flush()
    print("\n" + json.dumps(result, default=_json_default), flush=True)
    return 0


def _json_default(v):
    if hasattr(v, "tolist"):
        return v.tolist()
    if isinstance(v, Path):
        return str(v)
    raise TypeError(f"not JSON serializable: {type(v).__name__}")
