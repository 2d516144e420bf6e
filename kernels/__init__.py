"""kernels: pure JAX models, control laws, descriptors and integrators (no I/O).

Importing this package enables float64 in JAX (the project's default precision; through
JAX_ENABLE_X64 when JAX is not imported yet) and, unless
XLA_FLAGS already sets it, asks XLA:CPU for 512-bit vectors (--xla_cpu_prefer_vector_width=512:
+29 % on the benchmark's AVX-512 machine, benchmarks/RESULTS.md); it takes effect when kernels is
imported before JAX first computes, and child processes (Dask workers) inherit it. Names
(metric names, status codes, Table 2) import without JAX; everything else loads JAX on first
use.
"""

import importlib
import os
import sys

if "xla_cpu_prefer_vector_width" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (
        os.environ.get("XLA_FLAGS", "") + " --xla_cpu_prefer_vector_width=512"
    ).strip()

# float64 for every JAX computation: directly if JAX is already imported, else through the
# environment, which JAX reads when it is imported (child processes inherit it as well)
if "jax" in sys.modules:
    sys.modules["jax"].config.update("jax_enable_x64", True)
else:
    os.environ["JAX_ENABLE_X64"] = "1"

from ._names import METRIC_NAMES, STATUS_MEANINGS, Status
from ._rig import PRESETS, RIG_FIELDS, RigParams

#: public name -> submodule; the JAX-backed ones load on first use (PEP 562), so that a
#: process that only needs names (the sweep client: config, store template) never imports JAX
_LAZY = {
    "LinearCoefficients": "_averaged",
    "envelope_rhs": "_averaged",
    "epd_rhs": "_averaged",
    "fast_phase_rate": "_averaged",
    "inphase_damping_threshold": "_averaged",
    "linearized_coefficients": "_averaged",
    "linearized_rhs": "_averaged",
    "COILS": "_control",
    "Controller": "_control",
    "Gains": "_control",
    "LAWS": "_control",
    "EnergyMatrix": "_descriptors",
    "energy_matrix": "_descriptors",
    "envelope_from_epd": "_descriptors",
    "envelope_from_state": "_descriptors",
    "epd_from_envelope": "_descriptors",
    "epq_from_energy_matrix": "_descriptors",
    "epq_from_envelope": "_descriptors",
    "epq_from_state": "_descriptors",
    "phase_shift": "_descriptors",
    "state_from_epd": "_descriptors",
    "full_forces": "_full",
    "full_rhs": "_full",
    "smooth_sgn": "_full",
    "Thresholds": "_integrate",
    "closed_loop": "_integrate",
    "integrate_metrics": "_integrate",
    "integrate_trajectory": "_integrate",
    "n_steps_for": "_integrate",
    "bessel_gain": "_magnetic",
    "bessel_gain_reference": "_magnetic",
    "magnetic_potential": "_magnetic",
    "magnetic_torque": "_magnetic",
    "ENVELOPE": "_models",
    "EPD": "_models",
    "EPD_PRINTED": "_models",
    "FULL": "_models",
    "MODELS": "_models",
    "Model": "_models",
    "ModelParams": "_params",
    "model_params": "_params",
    "ButcherTableau": "_rk",
    "RK4": "_rk",
    "rk_step": "_rk",
    "EQUILIBRIUM_NAMES": "_stability",
    "MAXIMUM": "_stability",
    "MINIMUM": "_stability",
    "SADDLE": "_stability",
    "classify_equilibrium": "_stability",
    "eigenfrequencies_squared": "_stability",
}


def __getattr__(name: str):
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'kernels' has no attribute {name!r}")
    import jax

    jax.config.update("jax_enable_x64", True)  # a JAX imported with JAX_ENABLE_X64=0 set
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(__all__)


#: every public name: the JAX-free ones imported above, then the lazy ones
__all__ = [
    "METRIC_NAMES",
    "PRESETS",
    "RIG_FIELDS",
    "STATUS_MEANINGS",
    "RigParams",
    "Status",
    *_LAZY,
]
