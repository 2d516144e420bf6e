"""``jnp``: jax.numpy, imported on first attribute access.

The record modules (control laws, metrics) must import without JAX, because the sweep client
builds its config schema and store template from them and never loads JAX; their functions
only run inside traced (jitted) code, where JAX is loaded anyway. ``from ._lazy import jnp``
then reads like ``import jax.numpy as jnp`` and costs one attribute lookup at trace time.
"""

from __future__ import annotations

import importlib
from types import ModuleType

__all__ = []


class LazyModule:
    """A stand-in for a module that imports it on first attribute access."""

    def __init__(self, name: str):
        self._name = name
        self._module: ModuleType | None = None

    def __getattr__(self, attr: str):
        if attr.startswith("__") or attr in ("_name", "_module"):
            raise AttributeError(attr)  # copy and pickle look these up before __init__
        if self._module is None:
            self._module = importlib.import_module(self._name)
        return getattr(self._module, attr)

    def __reduce__(self):
        return LazyModule, (self._name,)  # travels by name, never as the module

    def __repr__(self) -> str:
        return f"<lazy module {self._name!r}>"


jnp = LazyModule("jax.numpy")
