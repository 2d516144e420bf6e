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

Where each lives: ``harness_machine`` (the machine, its peak), ``harness_procs``
(environments, child processes, ``call``), ``harness_sweep`` (`sweep run`), ``harness_isa``
(vector registers under an ISA limit, ``xla_cost``), ``harness_results`` (RESULTS.md, the
common options). This module gathers them under one name, ``import _harness as H``, and is
the entry point of ``call``'s children (``python benchmarks/_harness.py --call module:fn``).
"""

from __future__ import annotations

import sys

from harness_isa import (
    probe_vector_registers,
    vector_registers,
    xla_cost,
)
from harness_machine import (
    ISA_FEATURES,
    Machine,
    fma_units,
    fp_unit_width,
    measure_clock_ghz,
    package_versions,
    parse_cpuinfo,
    peak_gflops,
    xla_flag,
)
from harness_procs import (
    HERE,
    ISA_LIMITS,
    ISA_MARKER,
    ROOT,
    USER_XLA_FLAGS,
    ChildRun,
    call,
    child_env,
    isa_env,
    jax_process,
    merge_xla_flags,
    other_load,
    reexec_under,
    run_process,
    serve_call,
    wait_quiet,
)
from harness_results import (
    NEW_RESULTS,
    RESULTS,
    SIZES,
    add_common_args,
    append_section,
    command_line,
    next_log_number,
    parse_args,
    publish,
)
from harness_sweep import (
    SweepRun,
    sweep_cold_warm,
    sweep_command,
    sweep_run,
)

__all__ = [
    "HERE",
    "ISA_FEATURES",
    "ISA_LIMITS",
    "ISA_MARKER",
    "NEW_RESULTS",
    "RESULTS",
    "ROOT",
    "SIZES",
    "USER_XLA_FLAGS",
    "ChildRun",
    "Machine",
    "SweepRun",
    "add_common_args",
    "append_section",
    "call",
    "child_env",
    "command_line",
    "fma_units",
    "fp_unit_width",
    "isa_env",
    "jax_process",
    "measure_clock_ghz",
    "merge_xla_flags",
    "next_log_number",
    "other_load",
    "package_versions",
    "parse_args",
    "parse_cpuinfo",
    "peak_gflops",
    "probe_vector_registers",
    "publish",
    "reexec_under",
    "run_process",
    "serve_call",
    "sweep_cold_warm",
    "sweep_command",
    "sweep_run",
    "vector_registers",
    "wait_quiet",
    "xla_cost",
    "xla_flag",
]


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--call":
        sys.exit(serve_call(sys.argv[2]))
    print(Machine.current().line())
