"""The benchmark harness: what every script in benchmarks/ shares, so each keeps only what it
measures.

- ``Machine.current(env)``: the CPU (model name, vendor family and model, usable cores, the ISA
  features that matter, the width of its floating-point units where it can be told), the XLA
  flags and any ISA limit in effect, the library versions. ``Machine.line()`` is the CPU line
  of every RESULTS.md section; ``Machine.kind`` names the CPU kind a figure belongs to.
- ``child_env(cores=, isa=, xla_flags=, extra=)``: the environment of a child process (the repo
  and benchmarks/ on the path, thread counts, the ISA limit: ``--xla_cpu_max_isa`` for XLA,
  ``NUMBA_CPU_NAME``/``NUMBA_CPU_FEATURES`` for numba); ``reexec_under(isa)`` restarts the
  running script under such a limit (it must hold before JAX or numba compile anything).
- ``run_process`` (wall and CPU time, the load the rest of the machine put on it meanwhile,
  optionally the peak RSS of the process tree), ``call("module:function", payload, env=)`` (a
  function of benchmarks/ in a fresh interpreter, JSON in and out) and ``wait_quiet``.
- ``sweep_run`` / ``sweep_cold_warm``: `sweep run` in a child process with its workers'
  compilation cache in a fresh directory (cold), then the same command again (warm).
- ``xla_cost``: XLA's cost analysis of a jitted function (flops, transcendentals, bytes).
- ``append_section``: a section (title, command, CPU line, body) appended to the log of
  benchmarks/RESULTS.md; ``parse_args``: --quick, --isa, --results, --no-append and the size
  options, the same in every script.

The parent side imports neither JAX nor numba: versions come from the package metadata, so a
parent never sets up a backend that its children are meant to configure.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import importlib
import json
import math
import os
import platform
import re
import resource
import shutil
import subprocess
import sys
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
RESULTS = HERE / "RESULTS.md"

#: XLA_FLAGS as this process got them: a parent importing kernels later may add flags to its
#: own environment, which must not leak into the children it starts
USER_XLA_FLAGS = os.environ.get("XLA_FLAGS", "")

#: cpuinfo flag -> the name a report gives it; the features that decide the code paths here
ISA_FEATURES = {
    "sse4_2": "SSE4.2",
    "avx": "AVX",
    "avx2": "AVX2",
    "fma": "FMA",
    "avx512f": "AVX-512F",
}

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


# -- the machine ------------------------------------------------------------------------------


def parse_cpuinfo(text: str) -> dict[str, str]:
    """The first processor block of /proc/cpuinfo as {key: value}."""
    out: dict[str, str] = {}
    for line in text.splitlines():
        if not line.strip():
            if out:
                break
            continue
        key, _, value = line.partition(":")
        out.setdefault(key.strip(), value.strip())
    return out


def fp_unit_width(vendor: str, family: int | None, model: int | None, flags: Iterable[str]):
    """(bits or None, why): the width of the CPU's floating-point datapath, where it can be told.

    A wider vector ISA than the datapath is executed in several passes (first-generation Zen
    splits each 256-bit AVX2 operation in two; Zen 4 runs AVX-512 on 256-bit units), so the
    ISA alone does not say what a vector costs.
    """
    flags = set(flags)
    if vendor == "AuthenticAMD" and family is not None and model is not None:
        if family == 23 and model < 0x30:
            return (
                128,
                "Zen/Zen+ (family 23 model < 48): 128-bit FP units, 256-bit ops split in two",
            )
        if family == 23:
            return 256, "Zen 2 (family 23 model >= 48): 256-bit FP units"
        if family == 25 and "avx512f" in flags:
            return (
                256,
                "Zen 4 (family 25 with AVX-512F): 256-bit FP units, 512-bit ops in two passes",
            )
        if family == 25:
            return 256, "Zen 3 (family 25): 256-bit FP units"
        if family == 26:
            return (
                None,
                "Zen 5 (family 26): 512-bit FP units on desktop/server parts, 256 on mobile",
            )
        if family in (21, 22) and "avx" in flags:
            return 128, f"AMD family {family} (Bulldozer/Jaguar class): 128-bit FP units"
    if vendor == "GenuineIntel":
        if family == 6 and model == 0xBE:
            return 128, "Intel Gracemont E-cores (family 6 model 190): 128-bit FP units"
        if "avx512f" in flags:
            return 512, "Intel with AVX-512F: 512-bit FP units"
        if "avx" in flags:
            return 256, "Intel with AVX: 256-bit FP units"
    return None, "FP unit width not known for this CPU"


def _int(text: str | None) -> int | None:
    try:
        return int(text) if text is not None else None
    except ValueError:
        return None


def package_versions(names: Sequence[str] = ()) -> dict[str, str]:
    """Versions of the benchmark's packages from their metadata (nothing is imported)."""
    from importlib import metadata

    names = names or ("jax", "jaxlib", "numba", "llvmlite", "diffrax", "numpy", "scipy", "dask")
    out = {"python": platform.python_version()}
    for n in names:
        try:
            out[n] = metadata.version(n)
        except metadata.PackageNotFoundError:
            pass
    return out


def xla_flag(flags: str, name: str) -> str | None:
    """The value of ``--name=value`` in an XLA_FLAGS string (the last one wins), else None."""
    found = re.findall(rf"--{re.escape(name)}=(\S+)", flags or "")
    return found[-1] if found else None


@dataclass(frozen=True)
class Machine:
    """What a benchmark figure was measured on (see ``Machine.current``).

    cpu: model name; vendor, family, model: from cpuinfo (None where unknown); cores: usable
    by this process (affinity), logical_cpus: of the machine; isa: the ISA_FEATURES present;
    fp_bits, fp_note: floating-point datapath width (``fp_unit_width``); xla_flags: XLA_FLAGS
    of the process described; xla_max_isa, numba_cpu: the ISA limits in effect (None: none);
    versions: python and packages.
    """

    cpu: str
    vendor: str
    family: int | None
    model: int | None
    cores: int
    logical_cpus: int
    isa: tuple[str, ...]
    fp_bits: int | None
    fp_note: str
    xla_flags: str = ""
    xla_max_isa: str | None = None
    numba_cpu: str | None = None
    versions: dict[str, str] = field(default_factory=dict)

    @classmethod
    def current(cls, env: Mapping[str, str] | None = None, cpuinfo: str | None = None) -> Machine:
        """Machine.current(env=None, cpuinfo=None) -> this machine as a process with ``env``
        (default: this process's environment) sees it; ``cpuinfo``: the text of
        /proc/cpuinfo (read from the machine if None)."""
        if cpuinfo is None:
            try:
                cpuinfo = Path("/proc/cpuinfo").read_text()
            except OSError:
                cpuinfo = ""
        info = parse_cpuinfo(cpuinfo)
        flags = info.get("flags", "").split()
        vendor = info.get("vendor_id", platform.machine())
        family, model = _int(info.get("cpu family")), _int(info.get("model"))
        bits, note = fp_unit_width(vendor, family, model, flags)
        try:
            cores = len(os.sched_getaffinity(0))
        except AttributeError:
            cores = os.cpu_count() or 1
        env = os.environ if env is None else env
        xla = env.get("XLA_FLAGS", "")
        numba_cpu = env.get("NUMBA_CPU_NAME")
        if numba_cpu is not None and env.get("NUMBA_CPU_FEATURES") is None:
            numba_cpu += " (features: the host's)"
        return cls(
            cpu=info.get("model name") or platform.processor() or "unknown CPU",
            vendor=vendor,
            family=family,
            model=model,
            cores=cores,
            logical_cpus=os.cpu_count() or cores,
            isa=tuple(name for flag, name in ISA_FEATURES.items() if flag in flags),
            fp_bits=bits,
            fp_note=note,
            xla_flags=xla,
            xla_max_isa=xla_flag(xla, "xla_cpu_max_isa"),
            numba_cpu=numba_cpu,
            versions=package_versions(),
        )

    @property
    def top_isa(self) -> str:
        """The widest vector ISA of the host: "AVX-512F", "AVX2+FMA", "AVX2", "AVX", ..."""
        if "AVX-512F" in self.isa:
            return "AVX-512F"
        if "AVX2" in self.isa:
            return "AVX2+FMA" if "FMA" in self.isa else "AVX2"
        return self.isa[-1] if self.isa else "no AVX"

    @property
    def kind(self) -> str:
        """The CPU kind a figure belongs to (SPEC section 7 sets targets per kind), with the
        ISA limit if one was in effect: "AVX-512F, 256-bit FP units (limited to AVX2)"."""
        fp = f"{self.fp_bits}-bit FP units" if self.fp_bits else "FP unit width unknown"
        limit = self.limit_text()
        return f"{self.top_isa}, {fp}" + (f" (limited: {limit})" if limit else "")

    def limit_text(self) -> str:
        """How the ISA was limited, "" if it was not."""
        parts = []
        if self.xla_max_isa:
            parts.append(f"XLA --xla_cpu_max_isa={self.xla_max_isa}")
        if self.numba_cpu:
            parts.append(f"numba NUMBA_CPU_NAME={self.numba_cpu}")
        return ", ".join(parts)

    def line(self) -> str:
        """One line for a RESULTS.md section: CPU, cores, ISA, FP width, XLA flags, limits."""
        where = f"family {self.family} model {self.model}" if self.family is not None else ""
        vend = {"AuthenticAMD": "AMD", "GenuineIntel": "Intel"}.get(self.vendor, self.vendor)
        cpu = f"{self.cpu} ({vend} {where})" if where else self.cpu
        limit = self.limit_text()
        v = self.versions
        libs = ", ".join(f"{k} {v[k]}" for k in ("python", "jax", "numba") if k in v)
        return (
            f"{cpu}, {self.cores} usable cores of {self.logical_cpus}; "
            f"{' '.join(self.isa) or 'no AVX'}; {self.fp_note}; "
            f"XLA_FLAGS: {self.xla_flags.strip() or '(none)'}; "
            f"ISA limit: {limit or 'none'}; {libs}"
        )

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Machine:
        return cls(**{**d, "isa": tuple(d["isa"])})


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
    ``module.function(payload)`` computed in a fresh interpreter (benchmarks/ on its path):
    payload and result travel as JSON. Raises RuntimeError if the child fails."""
    cmd = [sys.executable, str(Path(__file__).resolve()), "--call", target]
    run = run_process(cmd, env=env, input=json.dumps(payload), sample_rss=sample_rss).check()
    lines = run.stdout.strip().splitlines()
    if not lines:
        raise RuntimeError(f"{target}: the child printed no result")
    run.result = json.loads(lines[-1])
    return run


def _serve_call(target: str) -> int:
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


# -- `sweep run` ------------------------------------------------------------------------------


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


# -- checking an ISA limit --------------------------------------------------------------------


def _widest_register(asm: str) -> str | None:
    """ "zmm", "ymm" or "xmm": the widest vector register class named in assembly text."""
    for reg in ("zmm", "ymm", "xmm"):
        if re.search(rf"\b%?{reg}\d", asm):
            return reg
    return None


def probe_vector_registers(_payload: Any = None) -> dict[str, str | None]:
    """Child side of ``vector_registers``: compile a small float64 loop with numba and with XLA
    (512-bit vectors preferred) in this process's environment and name the widest vector
    registers each one's machine code uses; None where a tool (numba, objdump) is missing."""
    import tempfile

    out: dict[str, str | None] = {"numba": None, "xla": None}
    dump = tempfile.mkdtemp(prefix="magpend-isa-probe-")
    os.environ["XLA_FLAGS"] = merge_xla_flags(
        os.environ.get("XLA_FLAGS", ""),
        "--xla_cpu_prefer_vector_width=512",
        f"--xla_dump_to={dump}",
    )
    try:
        try:
            import numba
            import numpy as np
        except ImportError:
            pass
        else:

            @numba.njit
            def loop(x, y):
                for i in range(x.size):
                    y[i] = math.sqrt(x[i]) * 2.0 + x[i] * x[i]

            x = np.ones(1024)
            loop(x, np.empty_like(x))
            out["numba"] = _widest_register("\n".join(loop.inspect_asm().values()))
        objdump = shutil.which("objdump")
        if objdump:
            jax_process()
            import jax
            import jax.numpy as jnp

            a = jnp.linspace(0.0, 1.0, 4096)
            jax.jit(lambda a, b: jnp.tanh(a) * b + a * a)(a, a).block_until_ready()
            objs = [str(p) for p in Path(dump).rglob("*.o")]
            if objs:
                asm = subprocess.run([objdump, "-d", *objs], capture_output=True, text=True)
                out["xla"] = _widest_register(asm.stdout)
    finally:
        shutil.rmtree(dump, ignore_errors=True)
    return out


def vector_registers(env: Mapping[str, str] | None = None) -> dict[str, str | None]:
    """vector_registers(env=None) -> {"numba": reg, "xla": reg}: the widest vector registers
    ("zmm" 512-bit, "ymm" 256, "xmm" 128) in code compiled by a child with ``env`` (default
    ``child_env()``): how to check that an ISA limit took effect (``child_env(isa="AVX2")``
    must give "ymm" on an AVX-512 machine)."""
    return call("_harness:probe_vector_registers", None, env=env).result


# -- XLA cost analysis ------------------------------------------------------------------------


def xla_cost(fn, *args, lanes: int = 1) -> dict[str, float]:
    """xla_cost(fn, *args, lanes=1) -> {"flops", "transcendentals", "bytes accessed"} of the
    XLA program ``jax.jit(fn)(*args)``, divided by ``lanes`` (the batch width: per trajectory).

    XLA's HloCostAnalysis counts every elementwise op as one flop; a loop body is counted
    once, so pass one step, not a loop."""
    import jax

    cost = jax.jit(fn).lower(*args).compile().cost_analysis()
    if isinstance(cost, list | tuple):
        cost = cost[0] if cost else {}
    keys = ("flops", "transcendentals", "bytes accessed")
    return {k: float(cost[k]) / lanes for k in keys if k in cost}


# -- the machine's peak -----------------------------------------------------------------------


def fma_units(vendor: str, family: int | None, flags: Iterable[str]) -> tuple[int, str]:
    """(FMA pipes per core, why): how many vector fused multiply-adds a core starts per cycle.

    AMD Zen 1-5 have two FMA-capable FP pipes; Intel cores with AVX2 or AVX-512 two (some
    Xeon Silver/Bronze parts fuse one 512-bit unit: the figure is then an upper bound).
    """
    flags = set(flags)
    if vendor == "AuthenticAMD" and family in (23, 25, 26):
        return 2, "AMD Zen: 2 FMA pipes per core"
    if vendor == "GenuineIntel" and "fma" in flags:
        return 2, "Intel with FMA: 2 FMA ports per core (1 on some Xeon Silver/Bronze)"
    return 1, "FMA pipes not known for this CPU: 1 assumed"


def _clock_kernel():
    import numba

    @numba.njit
    def chain(n, a, b):
        x = a
        for _ in range(n):  # 4 dependent one-cycle integer ops per iteration
            x = (x + a) ^ b
            x = (x + b) ^ a
        return x

    return chain


def measure_clock_ghz(n: int = 100_000_000, repeats: int = 5) -> float:
    """The core clock (GHz) as a chain of dependent one-cycle integer ops runs it: 4 n adds and
    xors in sequence, whose latency is one cycle on every x86 core, over the thread's CPU time;
    the best of ``repeats``."""
    chain = _clock_kernel()
    chain(10, 3, 5)
    best = math.inf
    for _ in range(repeats):
        t = time.thread_time()  # CPU time: a preempted thread's waits are not cycles
        chain(n, 12345, 678)
        best = min(best, time.thread_time() - t)
    return 4 * n / best / 1e9


def peak_gflops(machine: Machine, clock_ghz: float, cores: int | None = None) -> dict[str, Any]:
    """Float64 peak of ``cores`` (default: the machine's usable cores) at ``clock_ghz``:
    cores x lanes (FP unit width / 64) x FMA pipes x 2 flops x clock; with the terms."""
    cores = cores or machine.cores
    bits = machine.fp_bits or (512 if "AVX-512F" in machine.isa else 256)
    lanes = bits // 64
    units, why = fma_units(machine.vendor, machine.family, {f.lower() for f in machine.isa})
    return {
        "gflops": cores * lanes * units * 2 * clock_ghz,
        "cores": cores,
        "lanes": lanes,
        "fma_units": units,
        "clock_ghz": clock_ghz,
        "text": f"{cores} cores x {lanes} float64 lanes ({bits}-bit FP units) x {units} FMA "
        f"pipes x 2 flops x {clock_ghz:.2f} GHz = {cores * lanes * units * 2 * clock_ghz:.1f} "
        f"GFLOP/s ({why})",
    }


# -- RESULTS.md -------------------------------------------------------------------------------

NEW_RESULTS = """# Benchmark results

## Current summary

| target | CPU | measured | met | section |
| --- | --- | --- | --- | --- |

## Log

Sections appended by the benchmark scripts (`_harness.append_section`), never rewritten.
"""


def next_log_number(text: str) -> int:
    """The number of the next log section: one more than the highest ``### L<n>.`` heading."""
    nums = [int(n) for n in re.findall(r"^### L(\d+)\.", text, flags=re.M)]
    return max(nums, default=0) + 1


def command_line(script: str, argv: Sequence[str]) -> str:
    """The command as run, for a section: machine paths reduced to ``<scratch>/NAME``."""
    words = []
    for w in argv:
        if os.path.isabs(w):
            w = f"<scratch>/{Path(w).name}"
        words.append(f"'{w}'" if " " in w else w)
    return " ".join([f"python benchmarks/{script}", *words])


def append_section(
    title: str,
    body: str | Sequence[str],
    *,
    command: str,
    machine: Machine,
    path: Path | str = RESULTS,
) -> str:
    """Append ``### L<n>. TITLE, <UTC time>`` with the command, the CPU line and the body to the
    log of RESULTS.md (created with an empty summary if missing); returns the heading."""
    path = Path(path)
    if not path.exists():
        path.write_text(NEW_RESULTS)
    text = path.read_text()
    stamp = _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    heading = f"### L{next_log_number(text)}. {title}, {stamp}"
    body = body if isinstance(body, str) else "\n".join(body)
    section = f"{heading}\n\nCommand: `{command}`\n\nCPU: {machine.line()}.\n\n{body.strip()}\n"
    with path.open("a") as f:
        f.write(("\n" if text.endswith("\n") else "\n\n") + section)
    return heading


def add_common_args(ap: argparse.ArgumentParser, quick: str) -> argparse.ArgumentParser:
    """--quick (help text ``quick``: a smoke run, printed, never appended), --isa, --results,
    --no-append."""
    ap.add_argument("--quick", action="store_true", help=f"smoke run ({quick}); never appended")
    ap.add_argument(
        "--isa",
        type=str.upper,
        choices=sorted(ISA_LIMITS),
        help="run under this ISA limit (XLA --xla_cpu_max_isa, numba NUMBA_CPU_NAME/FEATURES)",
    )
    ap.add_argument("--results", default=str(RESULTS), help="the RESULTS.md to append to")
    ap.add_argument("--no-append", action="store_true", help="print only")
    return ap


#: size options: name -> (type, help)
SIZES = {
    "points": (int, "trajectories"),
    "t_end": (float, "horizon, s"),
    "repeats": (int, "timed repeats"),
}


def parse_args(
    ap: argparse.ArgumentParser, argv: Sequence[str] | None, *, quick: str, **sizes: tuple
) -> argparse.Namespace:
    """The common options (``add_common_args``) and the size options named in ``sizes``
    (points=(full, quick), t_end=..., repeats=...: --points, --t-end, --repeats, their
    defaults without and with --quick) added to ``ap``; argv (None: sys.argv[1:]) parsed and
    kept as ``args.argv``, the sizes resolved, the script restarted under --isa if given
    (``reexec_under``)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    add_common_args(ap, quick)
    for name, (full, small) in sizes.items():
        kind, what = SIZES[name]
        flag = "--" + name.replace("_", "-")
        ap.add_argument(flag, type=kind, help=f"{what} ({full:g}; {small:g} with --quick)")
    args = ap.parse_args(argv)
    args.argv = argv
    for name, (full, small) in sizes.items():
        if getattr(args, name) is None:
            setattr(args, name, small if args.quick else full)
    reexec_under(args.isa)
    return args


def publish(
    args: argparse.Namespace,
    title: str,
    body: str | Sequence[str],
    *,
    script: str,
    machine: Machine | None = None,
) -> None:
    """Print a section; append it to RESULTS.md unless --quick or --no-append (``args`` from
    ``parse_args``; the command line of the section is ``script`` with ``args.argv``)."""
    machine = machine or Machine.current()
    text = body if isinstance(body, str) else "\n".join(body)
    print(f"\n{title}\nCPU: {machine.line()}\n\n{text}")
    if args.quick or args.no_append:
        return
    heading = append_section(
        title, text, command=command_line(script, args.argv), machine=machine, path=args.results
    )
    print(f"\nappended to {args.results}: {heading}")


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--call":
        sys.exit(_serve_call(sys.argv[2]))
    print(Machine.current().line())
