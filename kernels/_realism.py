"""Sensor and actuator imperfections of the closed loop (the rig of Table 1 is real hardware).

``Realism`` names the stages that are on; a field left None is off, and the integrator then
computes exactly what the ideal loop computes. The stages, in signal order:

- sensors (``encoder_step``, ``noise_std``): the controller measures the angles only, at
  the DAQ instants: every ``daq_every`` integration steps (None: every step), i.e. at the DAQ
  period T = daq_every dt: phi_m = q round((phi + noise) / q), noise ~ N(0, noise_std^2)
  drawn from Philox keyed by (seed, grid index, sample index, DAQ sample number k = t / T).
  The velocities it uses are estimated as a digital controller does: the three-point
  backward difference (3 phi_k - 4 phi_(k-1) + phi_(k-2)) / (2 T) of the measured angles
  (second order: no half-sample lag, exact for a quadratic), low-passed by a first-order
  filter of time constant ``velocity_filter`` (backward Euler: v <- v + a (raw - v), a = T /
  (tau + T); tau = 0: no filter). Between DAQ instants the samples and the estimate are held.
  The estimator starts settled at t = 0 (sample k = 0): the true velocities, and a history
  of angles extrapolated back from them by T (as if it ran before the release). The sensor
  model depends on T only: halving dt at a fixed T changes the numerics, not the samples'
  instants or noise draws.
- update (``update_every``): the law is evaluated every that many steps on the measured
  state and its output held in between (zero-order hold). A sensor stage without an update
  period updates at every DAQ instant (with one, its period is a whole number of DAQ
  periods); without sensors or update period the law is evaluated on the exact state at
  every RK stage (the ideal continuous controller). The first command is the law's at t = 0
  (on the sample k = 0 with a sensor stage), held up to the first update at t = update_every
  dt (or the first DAQ instant).
- limits: the driver's current limit is a runtime gain ``i_max`` of the controller
  (``Controller.currents`` clips at +-i_max); ``Controller.limit`` drops one the law cannot
  reach (at or above ``ControlLaw.peak``), so that a limit above the law's peak changes no
  bit; a supply limit v_max of a coil driver (V = R i_cmd within +-v_max) is the current
  limit v_max / R, folded into i_max by the caller.
- coil (``coil_L``): first-order coil currents L di/dt = R (i_cmd - i) as two extra states,
  integrated with the plant's RK steps (explicit RK4: stable for dt < 2.8 L/R); the plant,
  the Joule heat and i_peak see the coil currents. The coil starts settled at its first
  command: i(0) = the law's command at t = 0.

Every field is a float or an array broadcastable to the batch (0-d unless it varies per
lane); which fields are None is static (part of the jitted structure). This module imports
without JAX.
"""

from __future__ import annotations

from typing import Any, NamedTuple

from ._lazy import jnp
from ._philox import STREAM_NOISE, NoiseKey, normal_pair, philox4x32

__all__ = ["Realism"]


class Realism(NamedTuple):
    """Realism(encoder_step=None, noise_std=None, velocity_filter=None, update_every=None,
    coil_L=None, noise_key=None, daq_every=None): the loop's imperfections; None: off.

    Parameters
    ----------
    encoder_step : float or array, optional
        Angle quantization step, rad (the rig's HEDS-9040: 0.36 degree).
    noise_std : float or array, optional
        Standard deviation of additive noise on the measured angles, rad (needs noise_key).
    velocity_filter : float or array, optional
        Time constant of the velocity estimator's low-pass, s (needed with a sensor stage).
    update_every : int or int array, optional
        Control update period in integration steps (zero-order hold).
    coil_L : float or array, optional
        Coil inductance, H: the coil currents become states (with the rig's R).
    noise_key : NoiseKey, optional
        What keys the noise draws of each lane.
    daq_every : int or int array, optional
        DAQ period of the sensor stage in integration steps (None: every step); the update
        period is a whole number of it.
    """

    encoder_step: Any = None
    noise_std: Any = None
    velocity_filter: Any = None
    update_every: Any = None
    coil_L: Any = None
    noise_key: NoiseKey | None = None
    daq_every: Any = None

    @property
    def sensing(self) -> bool:
        """A sensor stage is on: the controller sees measured angles, estimated velocities."""
        return self.encoder_step is not None or self.noise_std is not None

    @property
    def sampled(self) -> bool:
        """The law runs at sample instants and its output is held (not at every RK stage)."""
        return self.sensing or self.update_every is not None

    @property
    def coil(self) -> bool:
        return self.coil_L is not None

    @property
    def active(self) -> bool:
        """Any stage on (False: the ideal loop)."""
        return self.sampled or self.coil

    def check(self) -> None:
        """Raise ValueError for a combination the loop cannot run (a stage missing what it
        needs)."""
        if self.noise_std is not None and self.noise_key is None:
            raise ValueError("Realism.noise_std needs a noise_key (what keys the draws)")
        if self.sensing and self.velocity_filter is None:
            raise ValueError("a sensor stage needs Realism.velocity_filter (s; 0: no filter)")


def measure(phi1, phi2, rz: Realism, step):
    """measure(phi1, phi2, rz, step) -> the measured angles (rad) at DAQ sample number
    ``step``: noise added (Philox, two normals per sample and lane), then quantized."""
    if rz.noise_std is not None:
        k = rz.noise_key
        c0 = jnp.asarray(step).astype(jnp.uint32)
        words = philox4x32((c0, STREAM_NOISE, k.c2, k.c3), (k.k0, k.k1), jnp)
        z1, z2 = normal_pair(words, jnp)
        phi1 = phi1 + rz.noise_std * z1.astype(phi1.dtype)
        phi2 = phi2 + rz.noise_std * z2.astype(phi2.dtype)
    if rz.encoder_step is not None:
        q = rz.encoder_step
        inv_q = 1.0 / q
        phi1 = q * jnp.round(phi1 * inv_q)
        phi2 = q * jnp.round(phi2 * inv_q)
    return phi1, phi2


def estimate(phi_new, phi_old, phi_older, v_old, rz: Realism, dt):
    """estimate(phi_new, phi_old, phi_older, v_old, rz, dt) -> the velocity estimate (rad/s):
    the three-point backward difference of the measured angles at t, t - dt, t - 2 dt (dt:
    the DAQ period), low-passed with time constant velocity_filter."""
    raw = (3.0 * phi_new - 4.0 * phi_old + phi_older) * (0.5 / dt)
    a = dt / (rz.velocity_filter + dt)
    return v_old + a * (raw - v_old)
