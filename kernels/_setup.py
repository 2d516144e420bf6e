"""Process setup for JAX, done by entry points, never by an import: float64 and XLA:CPU flags.

``configure_jax()`` is the one function that changes process state: the CLI, the Dask worker
setup (``sweep.engine.workers.setup_worker_process``), the test conftest and the benchmarks call it
before JAX first computes. Importing ``kernels`` changes nothing.

XLA options that depend on the CPU are chosen from the CPU's features (``cpu_features``), so
that a flag measured to help on one CPU kind is never assumed on another: the 512-bit vector
preference is asked for only where AVX-512 is present (the measurements: benchmarks/RESULTS.md).
A flag the user already put in XLA_FLAGS always wins.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Iterable

import numpy as np

__all__ = [
    "PrecisionError",
    "check_dtype",
    "configure_jax",
    "cpu_features",
    "xla_cpu_flags",
    "xla_max_isa",
]

#: where Linux lists the CPU's feature flags
CPUINFO = "/proc/cpuinfo"


class PrecisionError(RuntimeError):
    """float64 was asked for while JAX computes in float32 (x64 off in this process)."""


def cpu_features(path: str = CPUINFO) -> frozenset[str]:
    """cpu_features(path="/proc/cpuinfo") -> the CPU's feature flags, lower case.

    Parameters
    ----------
    path : str
        The Linux CPU description; its first ``flags`` line is read.

    Returns
    -------
    frozenset of str
        E.g. {"avx2", "fma", "avx512f", ...}; empty where the file is missing or unreadable
        (other systems), so that only the CPU-independent defaults apply there.
    """
    try:
        with open(path, encoding="ascii", errors="replace") as f:
            for line in f:
                key, sep, value = line.partition(":")
                if sep and key.strip().lower() == "flags":
                    return frozenset(value.lower().split())
    except OSError:
        pass
    return frozenset()


def xla_cpu_flags(features: Iterable[str] | None = None) -> tuple[str, ...]:
    """xla_cpu_flags(features=None) -> the XLA:CPU flags this project asks for on that CPU.

    Parameters
    ----------
    features : iterable of str, optional
        CPU feature flags; default ``cpu_features()``.

    Returns
    -------
    tuple of str
        ``--xla_cpu_prefer_vector_width=512`` where AVX-512 (``avx512f``) is present, else
        nothing (XLA's own default).
    """
    feats = cpu_features() if features is None else frozenset(f.lower() for f in features)
    return ("--xla_cpu_prefer_vector_width=512",) if "avx512f" in feats else ()


def xla_max_isa(flags: str) -> str | None:
    """xla_max_isa(flags) -> the ISA an XLA_FLAGS string caps XLA:CPU at
    (``--xla_cpu_max_isa=AVX2``, ...), upper case, or None."""
    for f in flags.split():
        if _flag_name(f) == "xla_cpu_max_isa" and "=" in f:
            return f.split("=", 1)[1].upper()
    return None


def _flag_name(flag: str) -> str:
    return flag.lstrip("-").split("=", 1)[0]


def merged_xla_flags(current: str, wanted: Iterable[str]) -> str:
    """merged_xla_flags(current, wanted) -> XLA_FLAGS text with each wanted flag appended
    unless ``current`` sets that flag already (to any value: the user's setting wins)."""
    have = {_flag_name(f) for f in current.split()}
    extra = [f for f in wanted if _flag_name(f) not in have]
    return " ".join([*current.split(), *extra])


def configure_jax(*, x64: bool = True, features: Iterable[str] | None = None) -> None:
    """configure_jax(*, x64=True) -> None: float64 and the CPU's XLA flags for this process.

    Call it before JAX's first computation (XLA reads XLA_FLAGS when its CPU backend starts).
    It writes XLA_FLAGS (user-set flags win; an ``--xla_cpu_max_isa`` below AVX-512 counts as
    a CPU without it) and turns JAX float64 on: through
    ``jax.config`` if JAX is imported, else through JAX_ENABLE_X64, which JAX reads when it is
    imported. Child processes (local Dask workers) inherit both. Safe to call twice.

    Parameters
    ----------
    x64 : bool
        Enable float64 (the project's precision; ``precision = "float32"`` configs still
        compute in float32 with it on).
    features : iterable of str, optional
        CPU feature flags to choose the XLA flags from; default ``cpu_features()``.
    """
    current = os.environ.get("XLA_FLAGS", "")
    feats = cpu_features() if features is None else frozenset(f.lower() for f in features)
    cap = xla_max_isa(current)
    if cap is not None and not cap.startswith("AVX512"):  # an ISA capped below AVX-512
        feats = frozenset(f for f in feats if not f.startswith("avx512"))
    flags = merged_xla_flags(current, xla_cpu_flags(feats))
    if flags:
        os.environ["XLA_FLAGS"] = flags
    if "jax" in sys.modules:
        sys.modules["jax"].config.update("jax_enable_x64", x64)
    else:
        os.environ["JAX_ENABLE_X64"] = "1" if x64 else "0"


def check_dtype(dtype) -> np.dtype:
    """check_dtype(dtype) -> np.dtype(dtype), after checking that JAX can compute in it.

    Parameters
    ----------
    dtype : numpy dtype-like
        The precision a caller asks for (float64 or float32).

    Returns
    -------
    numpy.dtype

    Raises
    ------
    PrecisionError
        float64 is asked for while JAX float64 is off in this process (JAX would silently
        compute in float32).
    """
    dtype = np.dtype(dtype)
    if dtype == np.float64:
        import jax

        if not jax.config.jax_enable_x64:
            raise PrecisionError(
                "float64 was requested but JAX float64 is off in this process: call "
                "kernels.configure_jax() before the first JAX computation (or set "
                "JAX_ENABLE_X64=1 before starting Python)"
            )
    return dtype
