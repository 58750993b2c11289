"""Sampled-data conversion against scipy oracles and the structures of the seed's Table 1."""

import numpy as np
import pytest
import scipy.signal

from pvid_jax.sampled import freqresp, table1, w_prime, w_prime_frequency, zoh

DT = 1 / 12  # the seed's sample time, s
# Named column-3 parameters (rad/s, dimensionless); each entry takes the ones it names.
PARAMS = dict(K=2.0, a=1.5, b=3.0, zeta=0.3, omega=8.0)
OTHER_PARAMS = dict(K=0.7, a=0.4, b=6.0, zeta=0.7, omega=12.0)


def params_for(entry, values=PARAMS):
    return {name: values[name] for name in table1(entry).parameters}


def oracle_zoh(num, den, dt):
    numd, dend, _ = scipy.signal.cont2discrete((num, den), dt, method="zoh")
    return np.ravel(numd), np.ravel(dend)


@pytest.mark.parametrize("values", [PARAMS, OTHER_PARAMS])
@pytest.mark.parametrize("entry", range(1, 9))
def test_zoh_equals_cont2discrete(entry, values):
    num, den = table1(entry).continuous(**params_for(entry, values))
    numd, dend = zoh(num, den, DT)
    oracle_num, oracle_den = oracle_zoh(num, den, DT)
    # Same rational function (cross-multiplied, so a common factor in the oracle is allowed).
    np.testing.assert_allclose(np.polymul(numd, oracle_den), np.polymul(oracle_num, dend), atol=1e-13)
    if len(oracle_den) == len(dend):  # all but entry 1, where scipy keeps a cancelled factor
        np.testing.assert_allclose(numd, oracle_num, atol=1e-14)
        np.testing.assert_allclose(dend, oracle_den, atol=1e-14)


@pytest.mark.parametrize("values", [PARAMS, OTHER_PARAMS])
@pytest.mark.parametrize("entry", range(1, 9))
def test_column2_structure_of_zoh_of_column3(entry, values):
    """ZOH of column 3 (times z^-1 for biproper H) has exactly column 2's a's and b's."""
    structure = table1(entry)
    numd, dend = structure.discrete(DT, **params_for(entry, values))
    assert dend[0] == 1.0 and numd[0] == 0.0  # G(z) starts at z^-1
    b = numd[1:]  # coefficients of z^-1, z^-2, ...
    a = -dend[1:]
    tiny = 1e-12
    assert np.all(np.abs(b[: structure.n_b]) > tiny) and np.all(np.abs(b[structure.n_b:]) < tiny)
    assert np.all(np.abs(a[: structure.n_a]) > tiny) and np.all(np.abs(a[structure.n_a:]) < tiny)
    # The oracle agrees with the whole column-2 G(z), delay included (compared on the unit circle).
    oracle_num, oracle_den = oracle_zoh(*structure.continuous(**params_for(entry, values)), DT)
    z = np.exp(1j * np.linspace(0.01, 3.1, 40))
    column2 = np.polyval(numd, z) / np.polyval(dend, z)
    oracle = np.polyval(oracle_num, z) / np.polyval(oracle_den, z) * z ** -structure.delay_samples
    np.testing.assert_allclose(column2, oracle, rtol=1e-11)


def test_entry2_is_b1_T_over_integrator():
    K = 2.5
    numd, dend = table1(2).discrete(DT, K=K)
    np.testing.assert_allclose(dend, [1.0, -1.0], atol=0)  # a_1 = 1 exactly
    np.testing.assert_allclose(numd, [0.0, K * DT], rtol=1e-15)  # b_1 T with b_1 = K


def test_entry3_closed_form():
    # ZOH of K a/(s + a): b_1 = K (1 - e^{-aT}), a_1 = e^{-aT}.
    K, a = 2.0, 1.5
    numd, dend = table1(3).discrete(DT, K=K, a=a)
    np.testing.assert_allclose(numd, [0.0, K * (1 - np.exp(-a * DT))], rtol=1e-13)
    np.testing.assert_allclose(dend, [1.0, -np.exp(-a * DT)], rtol=1e-14)


@pytest.mark.parametrize("entry", range(1, 9))
def test_w_prime_at_j_nu_equals_g_on_unit_circle(entry):
    numd, dend = table1(entry).discrete(DT, **params_for(entry))
    num_w, den_w = w_prime(numd, dend, DT)
    omega = np.linspace(0.05, 0.95 * np.pi / DT, 200)
    _, g_on_circle = scipy.signal.freqz(numd, dend, worN=omega * DT)
    nu = w_prime_frequency(omega, DT)
    np.testing.assert_allclose(freqresp(num_w, den_w, nu), g_on_circle, rtol=1e-9)


@pytest.mark.filterwarnings("ignore::scipy.signal.BadCoefficients")  # scipy's round-off leading ~1e-17
@pytest.mark.parametrize("entry", range(1, 9))
def test_w_prime_inverts_scipy_bilinear(entry):
    """scipy's bilinear (s -> (2/T)(z-1)/(z+1)) maps our w' function back to G(z)."""
    numd, dend = table1(entry).discrete(DT, **params_for(entry))
    num_w, den_w = w_prime(numd, dend, DT)
    back_num, back_den = scipy.signal.bilinear(num_w, den_w, fs=1 / DT)
    back_num, back_den = back_num / back_den[0], back_den / back_den[0]
    size = len(dend)
    pad = lambda p: np.concatenate([np.zeros(size - len(p)), p])
    np.testing.assert_allclose(pad(back_num), numd, atol=1e-12)
    np.testing.assert_allclose(pad(back_den), dend, atol=1e-12)


@pytest.mark.parametrize("entry", [3, 4, 5, 8])
def test_w_prime_of_zoh_approaches_h_at_low_frequency(entry):
    """Well below the sampling frequency w' of ZOH[H] resembles H; the error is the hold's
    half-sample lag and the zeros' shift, first order in omega T (|ratio - 1| < omega T here), which vanishes as omega -> 0."""
    num, den = table1(entry).continuous(**params_for(entry))
    num_w, den_w = w_prime(*zoh(num, den, DT), DT)
    omega = np.geomspace(1e-3, 1.0, 50)
    ratio = freqresp(num_w, den_w, omega) / freqresp(num, den, omega)
    error = np.abs(ratio - 1)
    assert np.all(error < omega * DT)
    assert error[0] < 1e-4


def test_w_prime_frequency_maps_unit_circle_to_imaginary_axis():
    omega = np.array([0.147, 1.0, 15.978, 30.0])
    z = np.exp(1j * omega * DT)
    w = (2 / DT) * (z - 1) / (z + 1)  # the w' transform of the point
    np.testing.assert_allclose(w.real, 0, atol=1e-12)
    np.testing.assert_allclose(w.imag, w_prime_frequency(omega, DT), rtol=1e-12)
    # nu' of 16 rad/s at T = 1/12 s: 24 tan(2/3) = 18.91 rad/s (hand computation).
    np.testing.assert_allclose(w_prime_frequency(16.0, DT), 24 * np.tan(16 / 24), rtol=1e-15)


def test_freqresp_equals_scipy_freqs_times_delay():
    num, den = [2.0], [0.01, 0.04, 1.0, 0.0]  # 2/((s/10)^2 + 0.04 s + 1)/s, the seed's Yp Yc
    omega = np.geomspace(0.1, 20, 64)
    _, oracle = scipy.signal.freqs(num, den, worN=omega)
    np.testing.assert_allclose(freqresp(num, den, omega, tau=0.15), oracle * np.exp(-0.15j * omega), rtol=1e-12)


def test_errors_name_the_problem():
    with pytest.raises(ValueError, match="proper"):
        zoh([1.0, 0.0, 0.0], [1.0, 1.0], DT)
    with pytest.raises(ValueError, match="entry: 9"):
        table1(9)
    with pytest.raises(ValueError, match="missing"):
        table1(5).continuous(K=1.0)
    # each was accepted (w' of dt = 0 or -0.1: the constant G(1) or garbage) or a bare numpy error
    for dt in (0.0, -0.1, np.inf, None):
        with pytest.raises(ValueError, match="dt must be a positive number of seconds"):
            w_prime([0.5], [1.0, -0.5], dt)
    with pytest.raises(ValueError, match="dt must be a positive number of seconds"):
        w_prime_frequency([1.0], 0.0)
    with pytest.raises(ValueError, match="dt must be a positive number of seconds"):
        zoh([1.0], [1.0, 1.0], None)
    np.testing.assert_array_equal(zoh([1.0], [1.0, 1.0], np.asarray(DT))[1], zoh([1.0], [1.0, 1.0], DT)[1])  # 0-d
    for samples in (np.nan, np.inf, 1.5, -1):
        with pytest.raises(ValueError, match="delay_samples must be a whole number >= 0"):
            zoh([1.0], [1.0, 1.0], DT, delay_samples=samples)
