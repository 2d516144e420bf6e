"""The machine a benchmark figure belongs to: the CPU (model name, vendor family and model,
usable cores, the ISA features that matter, the width of its floating-point units where it can
be told), the XLA flags and any ISA limit in effect, the library versions (``Machine``), and
its float64 peak (``fma_units``, ``measure_clock_ghz``, ``peak_gflops``).

Nothing here imports JAX: versions come from the package metadata.
"""

from __future__ import annotations

import math
import os
import platform
import re
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

#: cpuinfo flag -> the name a report gives it; the features that decide the code paths here
ISA_FEATURES = {
    "sse4_2": "SSE4.2",
    "avx": "AVX",
    "avx2": "AVX2",
    "fma": "FMA",
    "avx512f": "AVX-512F",
}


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
