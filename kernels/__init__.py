"""kernels: pure JAX models, control laws, metrics, descriptors and integrators (no I/O).

Importing this package changes no process state and imports no JAX: the records (control
laws, metrics, status codes, Table 2) and the process setup load without it, and every
JAX-backed name loads JAX on first use (PEP 562), so that a process that only needs names
(the sweep client: config, store template) never imports JAX. Entry points call
``configure_jax()`` (float64, the CPU's XLA flags) before JAX first computes.

The public names are the ``__all__`` of the submodules: those of ``_EAGER`` load with the
package, every other submodule's are read from its source (no import) and load with it on
first use. A name is public by being in its module's ``__all__``, and nowhere else.

Extension points: ``register_law(ControlLaw(...))``, ``register_metric(Metric(...))`` and
``register_model(Model(...))`` (docs/ARCHITECTURE.md says how).
"""

import ast
import importlib
from pathlib import Path

#: the submodules that import without JAX, loaded with the package (in dependency order)
_EAGER = (
    "_names", "_registry", "_rig", "_setup", "_philox", "_realism", "_control", "_metrics",
    "_models",
)  # fmt: skip


def _declared(path: Path) -> tuple[str, ...]:
    """The ``__all__ = [...]`` list of a submodule's source, read without importing it."""
    text = path.read_text(encoding="utf-8")
    start = text.find("\n__all__ = [")
    if start < 0:
        return ()
    start += len("\n__all__ = ")
    return tuple(ast.literal_eval(text[start : text.index("]", start) + 1]))


def _public_names() -> dict[str, str]:
    """public name -> submodule, the _EAGER ones first (each name in one __all__ only)."""
    owner: dict[str, str] = {}
    paths = sorted(Path(__file__).parent.glob("_*.py"))
    lazy = [p.stem for p in paths if not p.stem.startswith("__") and p.stem not in _EAGER]
    for module in (*_EAGER, *lazy):
        for name in _declared(Path(__file__).with_name(f"{module}.py")):
            if name in owner:
                raise ImportError(f"kernels.{owner[name]} and kernels.{module} export {name!r}")
            owner[name] = module
    return owner


_OWNER = _public_names()
for _module in _EAGER:
    _m = importlib.import_module(f"{__name__}.{_module}")
    globals().update({name: getattr(_m, name) for name in _m.__all__})
del _module, _m

#: public name -> submodule of the JAX-backed names, loaded on first use (PEP 562)
_LAZY = {name: module for name, module in _OWNER.items() if module not in _EAGER}

#: every public name: the JAX-free ones loaded above, then the lazy ones
__all__ = list(_OWNER)


def __getattr__(name: str):
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'kernels' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(__all__)
