"""The registry records a config resolves to, and how they travel to Dask workers.

A sweep task needs, besides the config, the records of ``kernels`` the config names: its
model form, its control law and the metrics to stream. They are resolved once, in the client
(``Records.from_config``), and every task carries them (``pack``/``unpack``), so a worker
never looks a name up in its own registry. That is what lets a model, a law or a metric
registered by a module the workers never import (a test file, a user's script) run on real worker
processes: the records of ``kernels`` and ``sweep`` and of installed packages travel by
reference (the worker imports them), every other record's functions travel by value
(cloudpickle). A worker unpacks each distinct payload once, so that its records are the same
objects for every chunk and the compiled kernels are reused.
"""

from __future__ import annotations

import sys
import sysconfig
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from types import ModuleType

import kernels as K

from ..config import Config

#: packages whose records the workers import by name
_BY_REFERENCE = ("kernels", "sweep")
#: the functions a model record holds
_MODEL_FUNCTIONS = (
    "rhs", "observe", "amplitude", "from_epd", "from_angles", "series", "rhs_rows",
    "observe_as", "from_epd_as", "variants",
)  # fmt: skip


@dataclass(frozen=True)
class Records:
    """Records(law, metrics, model): the control law, the metric records and the model form
    of one sweep.

    Parameters
    ----------
    law : kernels.ControlLaw
    metrics : tuple of kernels.Metric
        In store order.
    model : kernels.Model
        The form the run integrates (the first of a multi-fidelity sweep), bound to the
        config's [model] options.
    environment : tuple of (str, str)
        The run's numerical environment (``sweep.engine.environment.expectation``): a worker in
        another one refuses the task (``unpack``); empty: not checked (--allow-mixed).
    """

    law: K.ControlLaw
    metrics: tuple[K.Metric, ...]
    model: K.Model
    environment: tuple[tuple[str, str], ...] = ()

    @classmethod
    def from_config(cls, cfg: Config, kind: str | None = None) -> Records:
        """Records.from_config(cfg, kind=None) -> the law ``cfg.control.law``, every
        registered metric (kernels.METRICS; a coarse-screen multi-fidelity run also the
        kernels.SCREEN_METRICS its trust rule reads) and the model form of ``kind`` (default
        the first kind the run integrates), from this process's registries."""
        model = cfg.model.model_record(kind)
        metrics = tuple(K.METRICS.values())
        if cfg.coarse_screen:
            metrics += tuple(K.SCREEN_METRICS.values())
        return cls(K.LAWS[cfg.control.law], metrics, model)

    def model_for(self, cfg: Config) -> K.Model:
        """The model form ``cfg`` integrates: the records' own when it is that form (a
        model registered by a module the worker never imported), else the form of this
        process's registry (a config derived by a trust tool, ``Config.with_model``)."""
        name = cfg.model.form
        if self.model.name == name:
            return self.model.bind(**{n: getattr(cfg.model, n) for n in self.model.option_names})
        return cfg.model.model_record()

    @property
    def metric_names(self) -> tuple[str, ...]:
        return tuple(m.name for m in self.metrics)

    def functions(self):
        """Every function the records hold."""
        yield self.law.currents
        for name in _MODEL_FUNCTIONS:
            f = getattr(self.model, name)
            if f is not None:
                yield f
        for m in self.metrics:
            yield from (f for f in (m.init, m.update, m.finish) if f is not None)


def _installed(module: ModuleType) -> bool:
    """A module of an installed package or of the standard library (importable anywhere
    the same environment is installed)."""
    top = module.__name__.split(".")[0]
    if top in _BY_REFERENCE or top in sys.builtin_module_names:
        return True
    path = getattr(module, "__file__", None)
    if path is None:
        return True
    paths = sysconfig.get_paths()
    roots = {Path(paths[k]).resolve() for k in ("stdlib", "platstdlib", "purelib", "platlib")}
    here = Path(path).resolve()
    return any(here.is_relative_to(root) for root in roots)


def pack(records: Records) -> bytes:
    """pack(records) -> bytes for a task.

    Functions of modules that are neither installed nor part of kernels/sweep are pickled by
    value (cloudpickle.register_pickle_by_value, undone afterwards), the others by reference.

    Parameters
    ----------
    records : Records

    Returns
    -------
    bytes
        A cloudpickle payload; ``unpack`` reads it in any process of the same environment.
    """
    import cloudpickle

    modules = {sys.modules.get(f.__module__) for f in records.functions()}
    by_value = [
        m for m in modules if m is not None and m.__name__ != "__main__" and not _installed(m)
    ]
    registered = set(cloudpickle.list_registry_pickle_by_value())
    added = [m for m in by_value if m.__name__ not in registered]
    for m in added:
        cloudpickle.register_pickle_by_value(m)
    try:
        return cloudpickle.dumps(records)
    finally:
        for m in added:
            cloudpickle.unregister_pickle_by_value(m)


@lru_cache(maxsize=16)
def unpack(blob: bytes) -> Records:
    """unpack(blob) -> Records; each distinct payload is unpickled once per process, its
    numerical environment checked against this process's (``environment.check_worker``:
    EnvironmentMismatch, not cached, so every task of the run refuses), and its model
    registered where this process's registry lacks it."""
    import cloudpickle

    from .environment import check_worker

    records = cloudpickle.loads(blob)
    if not isinstance(records, Records):
        raise TypeError(f"a task's records unpickled to {type(records).__name__}")
    check_worker(records.environment)
    if records.model.name not in K.MODELS:
        # a model of a module this process never imported: registered here as in the client,
        # so that the config's views of its kind (form, step) resolve on the worker too
        K.register_model(records.model)
    return records
