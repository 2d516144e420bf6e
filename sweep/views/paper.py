"""The paper's cases as this project reruns them: the report's records (a statement, the
paper's value, this project's number, a verdict), the errata found in the printed equations
with the test that proves each, and the context that runs and caches the cases."""

from __future__ import annotations

import json
import math
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import xarray as xr

import kernels as K

from ..config.errors import ConfigError
from ..config.loading import apply_overrides
from ..config.schema import Config, config_from_dict
from ..config.sections import COMPARED_KINDS
from ..store.files import atomic_write

#: the figures `sweep reproduce` can rerun
FIGURES = (4, 5, 6, 7, 8, 10, 12, 13)


#: where the paper-case configs live in a source tree
CONFIGS = Path(__file__).resolve().parents[2] / "configs"


@dataclass
class Row:
    """One comparison: the paper's statement (quoted or paraphrased with its section), the
    paper's value ("" where it gives none), this project's number, and whether they agree
    (None: nothing to compare, e.g. a choice this project had to make)."""

    statement: str
    paper: str
    ours: str
    agrees: bool | None


@dataclass
class FigureReport:
    """What one figure's rerun found: rows, PNG file names (in the report folder), notes
    (choices made, caveats) and the numbers behind the rows (``values``)."""

    number: int
    title: str
    rows: list[Row] = field(default_factory=list)
    pngs: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    values: dict[str, float | int | str | bool] = field(default_factory=dict)

    def row(self, statement: str, paper: str, ours: str, agrees: bool | None) -> None:
        self.rows.append(Row(statement, paper, ours, agrees))


@dataclass(frozen=True)
class Erratum:
    """A printed equation this project found wrong: where, as printed, as derived, and the
    test (pytest node id) that proves the correction."""

    where: str
    printed: str
    derived: str
    test: str


ERRATA: tuple[Erratum, ...] = (
    Erratum(
        "(17), friction term of dP/dt",
        "(4/pi) (Omega^2/E^2) (zeta1 l2 sqrt(l1) - zeta2 l1 sqrt(l2))",
        "(4/pi) (Omega^4/E^2) (...): the printed factor has the unit s, not 1/s, and makes the "
        "friction-driven drift of P Omega^2 = 88 times too weak",
        "tests/kernels/test_averaged.py::test_corrected_17_tracks_full_model_printed_does_not",
    ),
    Erratum(
        "(20)-(21), Bessel functions",
        "I_n = I_n(E/(2 b Omega^2)), n = 1, 2",
        "n = 0, 1: the coefficients use I0 and I1 (the averaged torque is e^-z [I0(z) - I1(z)])",
        "tests/kernels/test_averaged.py::test_linearized_20_21_match_jacobian_of_17",
    ),
    Erratum(
        "(21), magnetic term of the P coefficient",
        "+ (a beta/(J b^2 Omega^2)) e^-z [(b Omega^2 + E) I1 - E I0] (i1 + i2), as in (20)",
        "the opposite sign: it enters through dDelta/dt exactly like the cubic E/8 term, whose "
        "sign (21) does flip",
        "tests/kernels/test_averaged.py::test_printed_21_magnetic_sign_would_fail",
    ),
    Erratum(
        "sentence after (21)",
        "sqrt(E) > (zeta1 + zeta2)/(2 nu pi), nu undefined",
        "nu is alpha: the damping 2 Omega (2 alpha - Z) of (21) changes sign there",
        "tests/kernels/test_averaged.py::test_inphase_damping_threshold_is_where_21_damping_changes_sign",
    ),
)


#: unit statements of the paper this project states differently (no equation changes)
UNITS_NOTES = (
    "E, E_kj of (9) are in rad^2/s^2 (the paper writes J): they are energies per unit "
    "moment of inertia; the coil Joule heat `coil_energy` is in J.",
    "zeta1, zeta2 of (8) carry 1/s (c_j/(2 J Omega) with c_j in N m); Table 3 calls them "
    "unitless. alpha is unitless.",
)


class Context:
    """Configs, the horizon cap, the output folder and a cache of the trajectories."""

    def __init__(self, configs: Path, out: Path, t_cap: float | None):
        self.configs = Path(configs)
        self.out = Path(out)
        self.t_cap = t_cap
        self._runs: dict[tuple, xr.Dataset] = {}
        self.horizons: dict[str, float] = {}

    def data(self, name: str) -> dict:
        path = self.configs / f"{name}.toml"
        try:
            return tomllib.loads(path.read_text())
        except OSError as err:
            raise ConfigError(
                f"--configs {str(self.configs)!r}: cannot read {path.name} ({err.strerror}); "
                "give the folder of the paper-case configs"
            ) from None

    def config(
        self, name: str, overrides: Sequence[str] = (), simulate: dict | None = None
    ) -> Config:
        """The paper-case config ``name`` with ``overrides``, [simulate] replaced by
        ``simulate`` if given, t_end capped at the context's cap."""
        data = self.data(name)
        if simulate is not None:
            data["simulate"] = {
                **simulate,
                "save_dt": data.get("simulate", {}).get("save_dt", 0.01),
            }
        cfg = config_from_dict(apply_overrides(data, list(overrides)))
        if self.t_cap is not None and cfg.integrator.t_end > self.t_cap:
            cfg = config_from_dict(
                apply_overrides(data, [*overrides, f"integrator.t_end={self.t_cap!r}"])
            )
        return cfg

    def run(
        self,
        name: str,
        overrides: Sequence[str] = (),
        *,
        averaged: bool = False,
        simulate: dict | None = None,
    ) -> xr.Dataset:
        """The trajectory of a paper case (cached): the config's model, or the averaged
        model of the same case (``sweep.views.simulate.other_model_overrides``)."""
        from .simulate import other_model_overrides
        from .simulate import simulate as run_simulate

        key = (name, tuple(overrides), averaged, json.dumps(simulate, sort_keys=True))
        if key not in self._runs:
            cfg = self.config(name, overrides, simulate)
            if averaged and cfg.model.kind == COMPARED_KINDS[0]:
                cfg = self.config(name, [*overrides, *other_model_overrides(cfg)], simulate)
            self._runs[key] = run_simulate(cfg, name=name)
            self.horizons[name] = cfg.integrator.t_end
        return self._runs[key]

    def params(self, name: str) -> K.ModelParams:
        from ..engine.batch import rig_params

        cfg = self.config(name)
        return K.model_params(rig_params(cfg), cfg.model.friction_eps)

    def save(self, fig, name: str) -> str:
        path = self.out / name
        atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=110))
        return name


def fmt(v: float, digits: int = 4) -> str:
    return "NaN" if not math.isfinite(v) else f"{v:.{digits}g}"


def first_time(t: np.ndarray, mask: np.ndarray) -> float:
    idx = np.flatnonzero(mask)
    return float(t[idx[0]]) if idx.size else math.nan


def until(ds: xr.Dataset, t_end: float) -> xr.Dataset:
    return ds.sel(t=slice(0.0, t_end))


def stop_text(ds: xr.Dataset) -> str:
    """How a run ended: "the energy floor stops it at 13.95 s" or "the run ends at 13 s"."""
    t_stop, t_end = float(ds.t_stop), float(ds.t.values[-1])
    if t_stop < t_end:
        return f"the energy floor stops it at {t_stop:.2f} s"
    return f"the run ends at {t_end:g} s"
