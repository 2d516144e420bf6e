"""The integrable model forms, as data: vector field, observation, conversions, series.

``FULL``: (6)-(7), 4 states. ``ENVELOPE``: the averaged model in complex envelopes (regular
at P = +-1), 4 states. ``EPD``: the averaged model (17) in (E, P, Delta), 3 states, singular at
P = +-1. Each ``rhs`` is a pure function (t, y, params, i1, i2) -> dy/dt with the state on
axis 0 and any batch shape behind it. A model owns its conversions: its initial state from
(E, P, Delta) or from the angles (phi1, v1, phi2, v2), and the angles and phase shift of a
saved trajectory, so that callers never branch on which model they hold.

Uncertain rigs (the plant is a sampled rig, the controller and the experimenter assume the
nominal one): ``observe_as(y, p_plant, p_obs)`` is the (E, P, Q) that an observer assuming
the rig p_obs reads from the plant's state, and ``from_epd_as(E, P, Delta, p_plant, p_obs)``
the plant's state when the experimenter sets the initial state that map (15) of p_obs gives.
Both return, bit for bit, ``observe(y, p)`` and ``from_epd(E, P, Delta, p)`` when the two
rigs are equal (the ratio of their Omega is then exactly 1.0).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

from ._control import Option
from ._lazy import LazyModule, jnp
from ._names import FRICTION_SMOOTHINGS
from ._registry import Registry

# the record module imports without JAX (the config lists the registered models); the
# functions reach the JAX modules on first use, inside traced code
_averaged = LazyModule("kernels._averaged")
_descriptors = LazyModule("kernels._descriptors")
_full = LazyModule("kernels._full")

__all__ = [
    "ANGLES",
    "ENVELOPE",
    "EPD",
    "EPD_PRINTED",
    "FULL",
    "FULL_ALGEBRAIC",
    "MODELS",
    "STEP_KEYS",
    "Model",
    "forms_of",
    "full_model",
    "model_kinds",
    "register_model",
]

#: the [integrator] keys a model's step can be
STEP_KEYS = ("dt", "averaged_dt")
#: the pendulum angles and velocities every model reports in a time series
ANGLES = ("phi1", "v1", "phi2", "v2")


@dataclass(frozen=True)
class Model:
    """One model form; every function takes the state on axis 0 (any batch shape behind it).

    Parameters
    ----------
    name : str
        Registry key (``MODELS``), e.g. "full".
    state_names : tuple of str
        Names of the state rows (n_state of them).
    rhs : callable
        ``rhs(t, y, params, i1, i2) -> dy/dt``, shape of y.
    observe : callable
        ``observe(y, params) -> (E, P, Q)``: E in rad^2/s^2, P, Q unitless, eqs. (9), (13).
    amplitude : callable
        ``amplitude(y, params)``: the largest pendulum angle amplitude, rad (validity test).
    from_epd : callable, optional
        ``from_epd(E, P, Delta, params) -> y0``: the state of (E, P, Delta) at fast phase
        delta = 0, eq. (15); arrays broadcast, state stacked on axis 0.
    from_angles : callable, optional
        ``from_angles(x, params) -> y0``: the state of x = (phi1, v1, phi2, v2) (rad, rad/s)
        at t = 0.
    series : callable, optional
        ``series(t, y, params, i1, i2) -> dict``: phi1, v1, phi2, v2 and Delta (rad) along a
        saved trajectory y of shape (n_state, T) at times t (T,), with its currents (T,).
        The three conversions are what sweeps and ``sweep simulate`` need; a model without
        them (a test's linear model) can still be integrated, and calling a missing one
        raises NotImplementedError naming the model.
    singular : bool
        The form is singular at |P| = 1 (status 3 stops it there).
    rhs_rows : callable, optional
        The same field returning a tuple of rows: the integrator then steps a tuple of (B,)
        arrays, which keeps XLA from re-emitting shared subexpressions once per stacked row.
    observe_as : callable, optional
        ``observe_as(y, p_plant, p_obs) -> (E, P, Q)`` read by an observer that assumes the
        rig p_obs from the state of a plant whose rig is p_plant. None (a state of angles
        and velocities, which no rig changes): ``observe(y, p_obs)`` (``observe_by``).
    from_epd_as : callable, optional
        ``from_epd_as(E, P, Delta, p_plant, p_obs) -> y0``: the plant's state when the
        experimenter sets the angles and velocities that (15) of the rig p_obs gives.
        None: ``from_epd(E, P, Delta, p_obs)`` (``from_epd_by``).
    kind : str
        The config's ``model.kind`` that selects this form ("full", "averaged"; default the
        name). Several forms of one kind are told apart by the kind's ``form`` option
        (``model.averaged_form``).
    step : str
        The [integrator] key of the step this form takes: "dt" (resolves the carrier
        oscillation) or "averaged_dt" (the slow flow).
    label : str
        How titles and store attributes name it, with the paper's equations.
    options : tuple of kernels.Option
        Static choices of the form ([model] keys, e.g. the full model's
        ``friction_smoothing``); ``bind(**options)`` returns the form they select.
    variants : callable, optional
        ``variants(**options) -> Model``: the form of those option values (default: this
        one, whatever they are).
    kick : callable, optional
        ``kick(t, y, du, params) -> y``: the state y (stacked, shape (n_state, ...)) at time t
        after an instantaneous change du = (Omega dphi1, dv1, Omega dphi2, dv2) of the
        angles and velocities (``kernels.Kick``); None: the form takes no kick.
    """

    name: str
    state_names: tuple[str, ...]
    rhs: Callable
    observe: Callable
    amplitude: Callable
    from_epd: Callable | None = None
    from_angles: Callable | None = None
    series: Callable | None = None
    singular: bool = False
    rhs_rows: Callable | None = None
    observe_as: Callable | None = None
    from_epd_as: Callable | None = None
    kind: str = ""
    step: str = "dt"
    label: str = ""
    options: tuple[Option, ...] = ()
    variants: Callable[..., Model] | None = None
    kick: Callable | None = None

    def __post_init__(self):
        for field in ("from_epd", "from_angles", "series"):
            if getattr(self, field) is None:
                object.__setattr__(self, field, _missing(self.name, field))
        if not self.kind:
            object.__setattr__(self, "kind", self.name)
        if not self.label:
            object.__setattr__(self, "label", f"{self.name} model")
        if self.step not in STEP_KEYS:
            raise ValueError(f"model {self.name}: step {self.step!r} must be one of {STEP_KEYS}")

    def bind(self, **options: str) -> Model:
        """bind(**options) -> the form these option values select (unknown names and values
        are ValueError naming the allowed ones); options this form lacks are ignored only
        when they hold their default."""
        mine = {o.name: o for o in self.options}
        for name, value in options.items():
            option = mine.get(name)
            if option is None:
                continue
            if value not in option.choices:
                raise ValueError(
                    f"model {self.name}: {name} = {value!r}; allowed: {', '.join(option.choices)}"
                )
        chosen = {n: options.get(n, o.default) for n, o in mine.items()}
        return self.variants(**chosen) if self.variants is not None else self

    def observe_by(self, y, p, p_obs):
        """observe_by(y, p, p_obs) -> (E, P, Q) an observer assuming the rig p_obs reads from
        the plant's state y (plant rig p): ``observe_as``, else ``observe(y, p_obs)``."""
        if self.observe_as is not None:
            return self.observe_as(y, p, p_obs)
        return self.observe(y, p_obs)

    def from_epd_by(self, E, P, Delta, p, p_obs):
        """from_epd_by(E, P, Delta, p, p_obs) -> the plant's (rig p) initial state when the
        experimenter sets the state (15) of the rig p_obs: ``from_epd_as``, else
        ``from_epd(E, P, Delta, p_obs)``."""
        if self.from_epd_as is not None:
            return self.from_epd_as(E, P, Delta, p, p_obs)
        return self.from_epd(E, P, Delta, p_obs)

    @property
    def option_names(self) -> tuple[str, ...]:
        return tuple(o.name for o in self.options)

    @property
    def n_state(self) -> int:
        return len(self.state_names)

    @property
    def reconstructs_angles(self) -> bool:
        """True when the angles of a time series are reconstructed, not the model's state."""
        return not set(ANGLES) <= set(self.state_names)


def _missing(name: str, field: str) -> Callable:
    def f(*args, **kwargs):
        raise NotImplementedError(f"model {name!r} has no {field} conversion")

    return f


def _angles(state, Delta) -> dict:
    return {**dict(zip(ANGLES, state, strict=True)), "Delta": Delta}


# -- full model (6)-(7) --------------------------------------------------------------------


def _full_amplitude(y, p):
    return jnp.maximum(jnp.abs(y[0]), jnp.abs(y[2]))


def _full_series(t, y, p, i1, i2):
    return _angles(y, _descriptors.phase_shift(y, p.Omega))


# -- averaged model in complex envelopes ---------------------------------------------------


def _envelope_amplitude(w, p):  # times 1/Omega: uniform and per-lane rigs agree bit for bit
    return jnp.sqrt(jnp.maximum(w[0] ** 2 + w[1] ** 2, w[2] ** 2 + w[3] ** 2)) * (1.0 / p.Omega)


def _envelope_series(t, w, p, i1, i2):
    """z_j = w_j exp(-i Omega t): phi_j = Re z_j / Omega, v_j = Im z_j."""
    W = p.Omega
    rot = jnp.exp(-1j * W * t)
    z1 = (w[0] + 1j * w[1]) * rot
    z2 = (w[2] + 1j * w[3]) * rot
    state = jnp.stack([z1.real / W, z1.imag, z2.real / W, z2.imag])
    return _angles(state, _descriptors.phase_shift(state, W))


def _observer_factor(p, p_obs):
    """(1 + r^2)/2, r = Omega_obs / Omega: the fast-phase average of the energy matrix (9)
    that an observer computes with its own Omega from the angles phi_j = Re z_j / Omega and
    velocities v_j = Im z_j of the plant; every entry E11, E12, E22 scales alike, so P and Q
    do not change. Exactly 1.0 for equal rigs."""
    r = p_obs.Omega / p.Omega
    return jnp.where(p_obs.Omega == p.Omega, 1.0, (1.0 + r * r) * 0.5)


def _envelope_observe_as(w, p, p_obs):
    E, P, Q = _descriptors.epq_from_envelope(w)
    return E * _observer_factor(p, p_obs), P, Q


def _envelope_from_epd_as(E, P, Delta, p, p_obs):
    """The experimenter sets phi_j = Re w_j / Omega_obs, v_j = Im w_j at t = 0; the plant's
    envelope is then Omega phi_j + i v_j: the real parts scale by Omega / Omega_obs."""
    w = _descriptors.envelope_from_epd(E, P, Delta)
    s = jnp.where(p.Omega == p_obs.Omega, 1.0, p.Omega / p_obs.Omega)
    return jnp.stack([w[0] * s, w[1], w[2] * s, w[3]])


# -- averaged model (17) in (E, P, Delta) --------------------------------------------------


def _epd_observe(y, p):
    return y[0], y[1], jnp.cos(y[2])


def _epd_amplitude(y, p):
    return jnp.sqrt(jnp.maximum(y[0] * (1.0 + jnp.abs(y[1])), 0.0)) * (1.0 / p.Omega)


def _epd_printed_rhs(t, y, p, i1, i2):
    return _averaged.epd_rhs_printed(t, y, p, i1, i2)


def _epd_from_epd(E, P, Delta, p):
    return jnp.stack([E + 0 * P, P + 0 * E, Delta + 0 * E])


def _epd_from_angles(x, p):
    return jnp.stack(_descriptors.epd_from_envelope(_descriptors.envelope_from_state(x, p.Omega)))


def _epd_observe_as(y, p, p_obs):
    return y[0] * _observer_factor(p, p_obs), y[1], jnp.cos(y[2])


def _epd_from_epd_as(E, P, Delta, p, p_obs):
    """As for the envelope form (real parts of w_j scaled by s = Omega / Omega_obs), written as
    corrections proportional to s^2 - 1 and 1 - s so that equal rigs give (E, P, Delta) bit
    for bit: with w1 = A1 (psi1 = 0) and w2 = A2 exp(-i Delta), E_jj' = E_jj (1 + c_j^2 (s^2 -
    1)), c1 = 1, c2 = cos(Delta), and psi2' = atan2(sin psi2, s cos psi2)."""
    E, P, Delta = jnp.broadcast_arrays(E, P, Delta)
    s = jnp.where(p.Omega == p_obs.Omega, 1.0, p.Omega / p_obs.Omega)
    d = s * s - 1.0
    E11 = 0.5 * E * (1.0 + P)
    E22 = 0.5 * E * (1.0 - P)
    c2 = jnp.cos(Delta)
    dE11 = E11 * d
    dE22 = E22 * (c2 * c2) * d
    E_new = E + (dE11 + dE22)
    P_new = P + ((1.0 - P) * dE11 - (1.0 + P) * dE22) / E_new
    sD = jnp.sin(Delta)
    # psi2' - psi2 = atan2(sin psi2 cos psi2 (1 - s), cos^2 psi2 s + sin^2 psi2), psi2 = Delta
    dpsi = jnp.arctan2(sD * c2 * (1.0 - s), 1.0 + c2 * c2 * (s - 1.0))
    return jnp.stack([E_new, P_new, Delta + dpsi])


def _epd_series(t, y, p, i1, i2):
    """The map (15) with the fast phase delta integrated from (18) by the trapezoid rule."""
    rate = _averaged.fast_phase_rate(y, p, i1)
    steps = 0.5 * (rate[1:] + rate[:-1]) * jnp.diff(t)
    delta = jnp.concatenate([jnp.zeros(1, t.dtype), jnp.cumsum(steps)])
    state = _descriptors.state_from_epd(y[0], y[1], y[2], delta, p.Omega)
    return _angles(state, jnp.mod(y[2], 2.0 * jnp.pi))


def _full_rhs(t, y, p, i1, i2):
    return _full.full_rhs(t, y, p, i1, i2)


def _full_observe(y, p):
    return _descriptors.epq_from_state(y, p.Omega)


def _full_from_epd(E, P, Delta, p):
    return _descriptors.state_from_epd(E, P, Delta, 0.0, p.Omega)


def _full_from_angles(x, p):
    return x


def _full_kick(t, y, du, p):
    w = 1.0 / p.Omega
    return y + jnp.stack([du[0] * w, du[1], du[2] * w, du[3]])


def _full_variants(friction_smoothing):
    return full_model(friction_smoothing)


FULL = Model(
    "full",
    ANGLES,
    _full_rhs,
    _full_observe,
    _full_amplitude,
    from_epd=_full_from_epd,
    from_angles=_full_from_angles,
    series=_full_series,
    label="full (6)-(7)",
    kick=_full_kick,
    options=(
        Option(
            "friction_smoothing",
            FRICTION_SMOOTHINGS,
            FRICTION_SMOOTHINGS[0],
            "the smooth sign of the friction (7): tanh(v / eps) or v / sqrt(v^2 + eps^2)",
        ),
    ),
    variants=_full_variants,
)


def _full_rhs_algebraic(t, y, p, i1, i2):
    return _full.full_rhs(t, y, p, i1, i2, smoothing="algebraic")


#: the full model with the algebraic smooth sign v / sqrt(v^2 + eps^2) (``full_model``)
FULL_ALGEBRAIC = replace(FULL, rhs=_full_rhs_algebraic)


def full_model(smoothing: str = "tanh") -> Model:
    """full_model(smoothing="tanh") -> the full model with that smooth sign of the friction.

    Parameters
    ----------
    smoothing : str
        "tanh" (``FULL``, the default) or "algebraic" (``FULL_ALGEBRAIC``); see
        ``kernels.smooth_sgn``.

    Returns
    -------
    Model

    Raises
    ------
    ValueError
        An unknown smoothing (naming the allowed ones).
    """
    if smoothing not in FRICTION_SMOOTHINGS:
        raise ValueError(
            f"friction smoothing must be one of {FRICTION_SMOOTHINGS}, got {smoothing!r}"
        )
    return FULL if smoothing == "tanh" else FULL_ALGEBRAIC


def _envelope_observe(w, p):
    return _descriptors.epq_from_envelope(w)


def _envelope_from_epd(E, P, Delta, p):
    return _descriptors.envelope_from_epd(E, P, Delta)


def _envelope_from_angles(x, p):
    return _descriptors.envelope_from_state(x, p.Omega)


def _envelope_kick(t, w, du, p):
    """z_j = w_j exp(-i Omega t) = Omega phi_j + i v_j, so dw_j = (du_re + i du_im)
    exp(i Omega t)."""
    c, s = jnp.cos(p.Omega * t), jnp.sin(p.Omega * t)
    return w + jnp.stack(
        [du[0] * c - du[1] * s, du[0] * s + du[1] * c, du[2] * c - du[3] * s, du[2] * s + du[3] * c]
    )


def _epd_kick(t, y, du, p):
    """Through the envelope of (E, P, Delta) at fast phase 0 (psi1 = 0): the averaged state
    holds no fast phase, so the kick's phase is taken relative to pendulum 1's carrier."""
    w = _descriptors.envelope_from_epd(y[0], y[1], y[2])
    w = w + du
    return jnp.stack(_descriptors.epd_from_envelope(w))


def _envelope_rhs(t, w, p, i1, i2):
    return _averaged.envelope_rhs(t, w, p, i1, i2)


def _envelope_rhs_rows(t, w, p, i1, i2):
    return _averaged.envelope_rhs_rows(t, w, p, i1, i2)


def _epd_rhs(t, y, p, i1, i2):
    return _averaged.epd_rhs(t, y, p, i1, i2)


ENVELOPE = Model(
    "envelope",
    ("w1_re", "w1_im", "w2_re", "w2_im"),
    _envelope_rhs,
    _envelope_observe,
    _envelope_amplitude,
    from_epd=_envelope_from_epd,
    from_angles=_envelope_from_angles,
    series=_envelope_series,
    rhs_rows=_envelope_rhs_rows,
    observe_as=_envelope_observe_as,
    from_epd_as=_envelope_from_epd_as,
    kind="averaged",
    step="averaged_dt",
    label="averaged (envelope)",
    kick=_envelope_kick,
)
EPD = Model(
    "epd",
    ("E", "P", "Delta"),
    _epd_rhs,
    _epd_observe,
    _epd_amplitude,
    from_epd=_epd_from_epd,
    from_angles=_epd_from_angles,
    series=_epd_series,
    singular=True,
    observe_as=_epd_observe_as,
    from_epd_as=_epd_from_epd_as,
    kind="averaged",
    step="averaged_dt",
    label="averaged (epd)",
    kick=_epd_kick,
)
#: (17) exactly as printed (with the Omega^2/E^2 erratum); for tests and comparisons only:
#: not registered (no config selects it)
EPD_PRINTED = replace(
    EPD, name="epd_printed", rhs=_epd_printed_rhs, label="averaged (17) as printed"
)


def _check_model(model: Model, others: Registry[Model]) -> None:
    """A form joins the registry if its options do not clash with those of its kind."""
    for other in others.values():
        if other.kind == model.kind and other.step != model.step:
            raise ValueError(
                f"model {model.name}: kind {model.kind!r} steps with {other.step!r} in "
                f"{other.name!r}; the forms of one kind share their step"
            )


#: every model form by name (the config's model.kind and averaged_form choices)
MODELS: Registry[Model] = Registry("model", _check_model)


def register_model(model: Model, *, replace: bool = False) -> Model:
    """register_model(model, *, replace=False) -> model: ``model.kind = model.kind`` (and, for
    a kind of several forms, its form option) selects it in a config."""
    return MODELS.register(model, replace=replace)


def model_kinds() -> tuple[str, ...]:
    """The registered model kinds, in registration order."""
    return tuple(dict.fromkeys(m.kind for m in MODELS.values()))


def forms_of(kind: str) -> tuple[str, ...]:
    """The names of the registered forms of ``kind``."""
    return tuple(m.name for m in MODELS.values() if m.kind == kind)


for _model in (FULL, ENVELOPE, EPD):
    register_model(_model)
