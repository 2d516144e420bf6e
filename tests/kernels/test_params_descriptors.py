"""Table 3 from Table 2 via (8); the inverse map (15) against (9)/(13); magnetic (2)-(3)."""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import quad

import kernels as K

# Table 3 of the paper, as printed: value and the number of printed significant digits
TABLE3 = {
    "large": {
        "Omega": 9.276,
        "beta": 6.849e-2,
        "zeta1": 1.985e-2,
        "zeta2": 1.270e-2,
        "alpha": 7.636e-4,
    },
    "small": {
        "Omega": 9.403,
        "beta": 7.969e-2,
        "zeta1": 2.918e-2,
        "zeta2": 2.534e-2,
        "alpha": 9.009e-4,
    },
}


# half a unit of the last printed digit of every Table 2 value (its rounding interval)
TABLE2_HALF_UNIT = {
    "large": {
        "a": 0.0005e-3,
        "b": 0.0005e-3,
        "c1": 0.0005e-4,
        "c2": 0.0005e-4,
        "ce": 0.0005e-6,
        "ke": 0.0005e-3,
        "J": 0.0005e-4,
        "mgs": 0.0005e-2,
    },
    "small": {
        "a": 0.0005e-3,
        "b": 0.0005e-3,
        "c1": 0.0005e-4,
        "c2": 0.0005e-4,
        "ce": 0.0005e-6,
        "ke": 0.0005e-3,
        "J": 0.0005e-4,
        "mgs": 0.0005e-2,
    },
}


@pytest.mark.parametrize("magnets", ["large", "small"])
@pytest.mark.parametrize("name", ["Omega", "beta", "zeta1", "zeta2", "alpha"])
def test_table3_reproduced_to_printed_digits(magnets, name):
    """(8) from Table 2 gives Table 3: the nominal value is within two units of the printed
    last digit (beta of the large set, 6.8476e-2 against a printed 6.849e-2, needs 1.4: the
    paper derived it from unrounded inputs), and the printed value lies in the range (8) takes
    over Table 2's own rounding intervals (each derived quantity is monotone in each input, so
    the corners of that box bound it)."""
    rig = K.PRESETS[magnets]
    printed = TABLE3[magnets][name]
    unit = 10.0 ** (np.floor(np.log10(printed)) - 3)  # 4 significant digits printed
    nominal = float(getattr(K.model_params(rig), name))
    assert abs(nominal - printed) <= 2 * unit
    half = TABLE2_HALF_UNIT[magnets]
    fields = list(half)
    corners = []
    for signs in itertools.product((-1.0, 1.0), repeat=len(fields)):
        shifted = {f: getattr(rig, f) + s * half[f] for f, s in zip(fields, signs, strict=True)}
        r = rig._replace(**shifted)
        corners.append(float(getattr(K.model_params(r), name)))
    assert min(corners) - unit / 2 <= printed <= max(corners) + unit / 2


def test_override_changes_derived():
    rig = K.PRESETS["small"]._replace(mgs=2 * K.PRESETS["small"].mgs)
    p0, p1 = K.model_params(K.PRESETS["small"]), K.model_params(rig)
    assert float(p1.Omega) == pytest.approx(np.sqrt(2) * float(p0.Omega), rel=1e-14)
    assert float(p1.beta) == pytest.approx(float(p0.beta) / 2, rel=1e-14)


rng = np.random.default_rng(0)
CASES = [
    (float(E), float(P), float(D), float(d))
    for E, P, D, d in zip(
        rng.uniform(0.1, 50, 12),
        rng.uniform(-0.99, 0.99, 12),
        rng.uniform(0, 2 * np.pi, 12),
        rng.uniform(0, 2 * np.pi, 12),
        strict=True,
    )
]


@pytest.mark.parametrize(("E", "P", "Delta", "delta"), CASES)
def test_inverse_map_returns_E_P_cosDelta(small, E, P, Delta, delta):
    y = K.state_from_epd(E, P, Delta, delta, small.Omega)
    E_, P_, Q_ = K.epq_from_state(y, small.Omega)
    assert float(E_) == pytest.approx(E, rel=1e-13)
    assert float(P_) == pytest.approx(P, abs=1e-13)
    assert float(Q_) == pytest.approx(np.cos(Delta), abs=1e-12)
    assert float(K.phase_shift(y, small.Omega)) == pytest.approx(Delta % (2 * np.pi), abs=1e-10)


@pytest.mark.parametrize(("E", "P", "Delta", "delta"), CASES[:4])
def test_envelope_descriptors_match_state(small, E, P, Delta, delta):
    w = K.envelope_from_epd(E, P, Delta)
    E_, P_, Q_ = K.epq_from_envelope(w)
    y = K.state_from_epd(E, P, Delta, 0.0, small.Omega)
    np.testing.assert_allclose(K.envelope_from_state(y, small.Omega), w, atol=1e-12)
    assert float(E_) == pytest.approx(E, rel=1e-13)
    assert float(P_) == pytest.approx(P, abs=1e-13)
    assert float(Q_) == pytest.approx(np.cos(Delta), abs=1e-12)
    _, _, D_ = K.epd_from_envelope(w)
    assert float(D_) == pytest.approx(Delta % (2 * np.pi), abs=1e-10)


def test_Q_finite_for_a_pendulum_at_rest(small):
    y = jnp.array([0.3, 0.0, 0.0, 0.0])
    _E, P, Q = K.epq_from_state(y, small.Omega)
    assert np.isfinite(float(Q)) and float(P) == 1.0


def test_magnetic_torque_is_derivative_of_potential_and_repels():
    a, b = K.PRESETS["large"].a, K.PRESETS["large"].b
    phis = jnp.linspace(-1.0, 1.0, 41)
    dU = jax.vmap(jax.grad(lambda x: K.magnetic_potential(x, a, b)))(phis)
    np.testing.assert_allclose(K.magnetic_torque(phis, a, b), dU, rtol=1e-12, atol=1e-15)
    # positive current repels: the torque i M(phi) points away from phi = 0
    assert float(K.magnetic_torque(0.1, a, b)) > 0 and float(K.magnetic_torque(-0.1, a, b)) < 0
    # peak torque at phi = sqrt(b/2), Fig. 3
    fine = jnp.linspace(0, 1, 100001)
    assert float(fine[jnp.argmax(K.magnetic_torque(fine, a, b))]) == pytest.approx(
        np.sqrt(b / 2), abs=1e-4
    )


@pytest.mark.parametrize("z", [0.0, 0.01, 0.5, 2.0, 10.0, 40.0])
def test_bessel_gain_is_fast_phase_average(z):
    # G(z) = 2 <cos^2 exp(-2 z cos^2)>, the average of the torque (3) times cos over a period
    avg = quad(
        lambda th: np.cos(th) ** 2 * np.exp(-2 * z * np.cos(th) ** 2),
        0,
        2 * np.pi,
        epsabs=1e-14,
        epsrel=1e-13,
    )[0] / (2 * np.pi)
    assert float(K.bessel_gain(z)) == pytest.approx(2 * avg, rel=1e-11)


def test_fast_bessel_gain_error_bound():
    """The fast G (one polynomial in (z-8)/(z+8)) is within 1e-11 relative of scipy's
    i0e - i1e over the range the model reaches (z <= 64 is |phi| <= 2.4 rad for Table 2's b)
    and keeps its asymptotic 1/(2 z sqrt(2 pi z)) behaviour far beyond."""
    from scipy.special import i0e, i1e

    z = np.concatenate([np.linspace(0, 1, 5001), np.linspace(1, 64, 50001)])
    fast = np.asarray(K.bessel_gain(jnp.asarray(z)))
    assert np.max(np.abs(fast / (i0e(z) - i1e(z)) - 1)) < 1e-11
    ref = np.asarray(K.bessel_gain_reference(jnp.asarray(z)))
    assert np.max(np.abs(ref / (i0e(z) - i1e(z)) - 1)) < 1e-12
    big = np.array([1e3, 1e5, 1e7])
    asym = (0.5 / big + 0.1875 / big**2) / np.sqrt(2 * np.pi * big)
    np.testing.assert_allclose(np.asarray(K.bessel_gain(jnp.asarray(big))), asym, rtol=1e-6)
