"""Shared fixtures: float64 JAX (via kernels) and the Table 2 parameter sets."""

import jax
import pytest

import kernels as K

jax.config.update("jax_numpy_dtype_promotion", "standard")


@pytest.fixture(scope="session")
def small():
    return K.model_params(K.PRESETS["small"], 1e-3)


@pytest.fixture(scope="session")
def large():
    return K.model_params(K.PRESETS["large"], 1e-3)
