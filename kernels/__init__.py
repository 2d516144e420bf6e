"""kernels: pure JAX models, control laws, descriptors and integrators (no I/O).

Importing this package enables float64 in JAX (the project's default precision) and, unless
XLA_FLAGS already sets it, asks XLA:CPU for 512-bit vectors (--xla_cpu_prefer_vector_width=512:
+29 % on the benchmark's AVX-512 machine, benchmarks/RESULTS.md); it takes effect when kernels is
imported before JAX first computes, and child processes (Dask workers) inherit it.
"""

import os

if "xla_cpu_prefer_vector_width" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (
        os.environ.get("XLA_FLAGS", "") + " --xla_cpu_prefer_vector_width=512"
    ).strip()

import jax

jax.config.update("jax_enable_x64", True)

from ._averaged import (  # noqa: E402
    LinearCoefficients,
    envelope_rhs,
    epd_rhs,
    fast_phase_rate,
    inphase_damping_threshold,
    linearized_coefficients,
    linearized_rhs,
)
from ._control import COILS, LAWS, Controller, Gains  # noqa: E402
from ._descriptors import (  # noqa: E402
    EnergyMatrix,
    energy_matrix,
    envelope_from_epd,
    envelope_from_state,
    epd_from_envelope,
    epq_from_energy_matrix,
    epq_from_envelope,
    epq_from_state,
    phase_shift,
    state_from_epd,
)
from ._full import full_forces, full_rhs, smooth_sgn  # noqa: E402
from ._integrate import (  # noqa: E402
    METRIC_NAMES,
    STATUS_MEANINGS,
    Status,
    Thresholds,
    closed_loop,
    integrate_metrics,
    integrate_trajectory,
    n_steps_for,
)
from ._magnetic import (  # noqa: E402
    bessel_gain,
    bessel_gain_reference,
    magnetic_potential,
    magnetic_torque,
)
from ._models import ENVELOPE, EPD, EPD_PRINTED, FULL, MODELS, Model  # noqa: E402
from ._params import PRESETS, RIG_FIELDS, ModelParams, RigParams, model_params  # noqa: E402
from ._rk import RK4, ButcherTableau, rk_step  # noqa: E402
from ._stability import (  # noqa: E402
    EQUILIBRIUM_NAMES,
    MAXIMUM,
    MINIMUM,
    SADDLE,
    classify_equilibrium,
    eigenfrequencies_squared,
)

__all__ = [
    "COILS",
    "ENVELOPE",
    "EPD",
    "EPD_PRINTED",
    "EQUILIBRIUM_NAMES",
    "FULL",
    "LAWS",
    "MAXIMUM",
    "METRIC_NAMES",
    "MINIMUM",
    "MODELS",
    "PRESETS",
    "RIG_FIELDS",
    "RK4",
    "SADDLE",
    "STATUS_MEANINGS",
    "ButcherTableau",
    "Controller",
    "EnergyMatrix",
    "Gains",
    "LinearCoefficients",
    "Model",
    "ModelParams",
    "RigParams",
    "Status",
    "Thresholds",
    "bessel_gain",
    "bessel_gain_reference",
    "classify_equilibrium",
    "closed_loop",
    "eigenfrequencies_squared",
    "energy_matrix",
    "envelope_from_epd",
    "envelope_from_state",
    "envelope_rhs",
    "epd_from_envelope",
    "epd_rhs",
    "epq_from_energy_matrix",
    "epq_from_envelope",
    "epq_from_state",
    "fast_phase_rate",
    "full_forces",
    "full_rhs",
    "inphase_damping_threshold",
    "integrate_metrics",
    "integrate_trajectory",
    "linearized_coefficients",
    "linearized_rhs",
    "magnetic_potential",
    "magnetic_torque",
    "model_params",
    "n_steps_for",
    "phase_shift",
    "rk_step",
    "smooth_sgn",
    "state_from_epd",
]
