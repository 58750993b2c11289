"""Fourier coefficients (Eqs. 2-4) against analytic sines, scipy.signal.lsim and the known
truth of the simulated seed loop."""

import numpy as np
import pytest
from scipy import signal

from pvid_jax.fourier import fourier_coefficients
from pvid_jax.runs import Runs, stack_runs
from pvid_jax.signals import TABLE2

DT = 1.0 / 12.0
RUN_LENGTH = 85.485  # s: 1025.82 samples, so the sines do not end on whole samples


def _sines(t, amplitudes, frequencies, phases):
    return np.sin(np.outer(t, frequencies) + phases) @ amplitudes


def _coefficient(amplitude, phase):
    """Eqs. (3)-(4) of A sin(w t + phi) over whole cycles: (A/2)(sin phi - j cos phi)."""
    return amplitude / 2 * (np.sin(phase) - 1j * np.cos(phase))


def _one_run(u, y, forcing=None):
    return Runs(input=u[None], output=y[None], dt=DT, names=("run",), conditions=("",),
                forcing=None if forcing is None else forcing[None])


def _seed_loop_truth(omega):
    """Yp Yc(j omega) of the seed's loop (Eqs. 7-8) by scipy: 2 e^{-0.15 s}/((s/10)^2 + 0.04 s + 1)/s."""
    _, response = signal.freqs([2.0], np.polymul([0.01, 0.04, 1.0], [1.0, 0.0]), worN=omega)
    return response * np.exp(-1j * omega * 0.15)


@pytest.mark.parametrize("n_samples", [1026, 1024])
def test_pure_sines_give_their_amplitude_and_phase(n_samples):
    omega = 2 * np.pi * np.array([2, 13, 54, 217]) / RUN_LENGTH
    amplitudes = np.array([1.3, 0.4, 0.05, 0.002])
    phases = np.array([0.3, 2.0, -1.2, 4.0])
    t = np.arange(n_samples) * DT
    x = _sines(t, amplitudes, omega, phases) + 0.7  # a bias is no sine
    result = fourier_coefficients(_one_run(x, 2 * x), frequencies=omega)
    np.testing.assert_allclose(result.input_coefficients[0], _coefficient(amplitudes, phases), rtol=0, atol=1e-10)
    np.testing.assert_allclose(result.ratio[0], 2.0, rtol=1e-10)
    assert np.all(result.magnitude_db == pytest.approx(20 * np.log10(2.0), abs=1e-10))


def test_plain_sum_is_exact_on_whole_sample_periods():
    # 1024 samples hold whole cycles of every sine on whole samples: the literal discrete
    # Eqs. (3)-(4) are exact and equal the least-squares reading.
    omega = 2 * np.pi * np.array([3, 11, 40]) / (1024 * DT)
    amplitudes, phases = np.array([1.0, 0.3, 0.01]), np.array([1.0, -0.5, 2.5])
    x = _sines(np.arange(1024) * DT, amplitudes, omega, phases)
    for method in ("sum", "least-squares"):
        result = fourier_coefficients(_one_run(x, x), frequencies=omega, method=method)
        np.testing.assert_allclose(result.input_coefficients[0], _coefficient(amplitudes, phases), atol=1e-12)


def test_first_order_system_by_lsim():
    # u: three sines, whole cycles in 1024 samples; y = u through 1/(0.5 s + 1), simulated by
    # scipy.signal.lsim on a grid 20x finer for two periods (the first lets the transient die).
    period = 1024 * DT
    omega = 2 * np.pi * np.array([5, 23, 61]) / period  # 0.37, 1.69, 4.49 rad/s
    amplitudes, phases = np.array([1.0, 0.5, 0.2]), np.array([0.2, 1.1, -2.0])
    fine = 20
    t_fine = np.arange(2 * 1024 * fine) * DT / fine
    u_fine = _sines(t_fine, amplitudes, omega, phases)
    _, y_fine, _ = signal.lsim(([1.0], [0.5, 1.0]), u_fine, t_fine)
    record = slice(1024 * fine, None, fine)
    result = fourier_coefficients(_one_run(u_fine[record], y_fine[record]), frequencies=omega)
    expected = 1.0 / (0.5j * omega + 1.0)
    # lsim's linear interpolation of u over h = DT/20 leaves about (omega h)^2/12 = 3e-5
    # relative at the highest sine.
    np.testing.assert_allclose(result.ratio[0], expected, rtol=1e-4)
    np.testing.assert_allclose(result.phase_deg[0], np.degrees(np.angle(expected)), atol=1e-3)


def test_steady_state_seed_loop_is_exact():
    # The seed's loop in periodic steady state, written out analytically: e and beta are the
    # Table 2 sines through 1/(1 + L) and L/(1 + L), L = Yp Yc, sampled over 85.485 s.
    omega = 2 * np.pi * TABLE2[:, 1] / RUN_LENGTH
    amplitudes = TABLE2[:, 2]
    phases = np.random.default_rng(3).uniform(0, 2 * np.pi, omega.size)
    loop = _seed_loop_truth(omega)
    t = np.arange(1026) * DT

    def through(h):
        return _sines(t, amplitudes * np.abs(h), omega, phases + np.angle(h))

    error, beta = through(1 / (1 + loop)), through(loop / (1 + loop))
    result = fourier_coefficients(_one_run(error, beta, forcing=through(np.ones_like(loop))), frequencies=omega)
    np.testing.assert_allclose(result.ratio[0], loop, rtol=1e-9)
    np.testing.assert_allclose(result.phase_deg[0], np.degrees(np.unwrap(np.angle(loop))), atol=1e-7)
    np.testing.assert_allclose(result.forcing_coefficients[0], _coefficient(amplitudes, phases), atol=1e-12)
    # The truncated plain sum leaks the 1.17-amplitude sine into the 0.0036 one: several dB off.
    plain = fourier_coefficients(_one_run(error, beta), frequencies=omega, method="sum")
    assert np.abs(plain.magnitude_db[0, -1] - 20 * np.log10(np.abs(loop[-1]))) > 0.5


def test_noise_free_simulated_loop_matches_true_open_loop():
    synthetic = pytest.importorskip("pvid_jax.synthetic")
    if not hasattr(synthetic, "seed_loop"):
        pytest.skip("pvid_jax.synthetic.seed_loop is not written yet")
    runs = synthetic.seed_loop(noise="none")
    omega = 2 * np.pi * TABLE2[:, 1] / RUN_LENGTH  # the Table 2 forcing frequencies
    result = fourier_coefficients(runs, frequencies=omega)
    truth = _seed_loop_truth(omega)
    # Issue 2: better than 0.05 dB and 0.5 deg (measured: 0.002 dB, 0.007 deg).
    np.testing.assert_allclose(result.magnitude_db[0], 20 * np.log10(np.abs(truth)), atol=0.05)
    np.testing.assert_allclose(result.phase_deg[0], np.degrees(np.unwrap(np.angle(truth))), atol=0.5)


def _three_runs():
    """Runs of 1026, 900 and 700 samples, each a different sum of sines through a known gain."""
    rng = np.random.default_rng(11)
    signals, truths = [], []
    frequencies = np.array([[0.18, 0.79, 1.49, 3.23], [0.2, 0.8, 1.5, 3.2], [0.17, 0.81, 1.47, 3.3]])
    for n, omega in zip([1026, 900, 700], frequencies):
        t = np.arange(n) * DT
        amplitudes, phases = rng.uniform(0.2, 1.0, 4), rng.uniform(0, 2 * np.pi, 4)
        gain = 1.0 / (1j * omega + 2.0)  # a known response per frequency
        u = _sines(t, amplitudes, omega, phases)
        y = _sines(t, amplitudes * np.abs(gain), omega, phases + np.angle(gain))
        signals.append({"input": u, "output": y, "forcing": u})
        truths.append(gain)
    runs = stack_runs(signals, dt=DT, names=["a", "b", "c"], conditions=["", "", ""])
    return runs, frequencies, np.array(truths)


def test_masked_runs_use_their_own_length():
    runs, frequencies, truth = _three_runs()
    result = fourier_coefficients(runs, frequencies=frequencies)
    # The padding (last value repeated) would spoil the shorter runs if it were used.
    np.testing.assert_allclose(result.ratio, truth, rtol=1e-9)
    expected_cycles = np.floor(frequencies * np.array([1026, 900, 700])[:, None] * DT / (2 * np.pi))
    np.testing.assert_array_equal(result.cycles, expected_cycles)
    assert np.all(result.segment_samples <= np.array([1026, 900, 700])[:, None])


def test_batch_equals_loop_over_runs():
    runs, frequencies, _ = _three_runs()
    batched = fourier_coefficients(runs, frequencies=frequencies)
    for i in range(runs.n_runs):
        single = fourier_coefficients(runs.select(i), frequencies=frequencies[i])
        for name in ("ratio", "input_coefficients", "output_coefficients", "forcing_coefficients",
                     "magnitude_db", "phase_deg", "segment_samples"):
            np.testing.assert_allclose(getattr(batched, name)[i], getattr(single, name)[0], rtol=1e-13, atol=0)
    # One frequency list for all runs is the same as repeating it per run.
    shared = fourier_coefficients(runs, frequencies=frequencies[0])
    repeated = fourier_coefficients(runs, frequencies=np.tile(frequencies[0], (3, 1)))
    np.testing.assert_array_equal(shared.ratio, repeated.ratio)


def test_ragged_per_run_frequencies_are_nan_padded():
    runs, frequencies, truth = _three_runs()
    ragged = [frequencies[0], frequencies[1][:3], frequencies[2]]
    result = fourier_coefficients(runs, frequencies=ragged)
    assert np.isnan(result.ratio[1, 3]) and np.isnan(result.phase_deg[1, 3])
    # Run b's last sine is then unmodelled: its first three are still close (not exact).
    np.testing.assert_allclose(result.ratio[[0, 2]], truth[[0, 2]], rtol=1e-9)


def test_phase_is_unwrapped_along_frequency():
    # A pure 1 s delay: phase -omega * 180/pi deg, far below -180 deg at 10 rad/s.
    omega = 2 * np.pi * np.array([13, 29, 41, 59, 71, 89, 109, 131]) / RUN_LENGTH  # 0.96 ... 9.6 rad/s
    t = np.arange(1026) * DT
    amplitudes, phases = np.full(omega.size, 0.5), np.linspace(0, 3, omega.size)
    u = _sines(t, amplitudes, omega, phases)
    y = _sines(t, amplitudes, omega, phases - omega * 1.0)
    result = fourier_coefficients(_one_run(u, y), frequencies=omega)
    np.testing.assert_allclose(result.phase_deg[0], -np.degrees(omega), atol=1e-8)


def test_bad_frequencies_raise():
    runs, _, _ = _three_runs()
    with pytest.raises(ValueError, match=r"run 'a'.*Nyquist"):
        fourier_coefficients(runs, frequencies=[1.0, 40.0])
    with pytest.raises(ValueError, match=r"run 'c': frequency 0.1 rad/s does not complete one cycle in the run's 700 samples"):
        fourier_coefficients(runs, frequencies=[[0.1], [0.1], [0.1]])  # 0.1 rad/s: 62.8 s; run c is 58.3 s
    with pytest.raises(ValueError, match=r"\[3 runs, freqs\]"):
        fourier_coefficients(runs, frequencies=np.ones((2, 4)))
    with pytest.raises(ValueError, match="unknown method"):
        fourier_coefficients(runs, frequencies=[1.0], method="fft")
    with pytest.raises(ValueError, match="frequencies holds none"):  # was numpy's reshape error
        fourier_coefficients(runs, frequencies=[])


@pytest.mark.parametrize("lag, order", [
    (lambda w: np.pi / 2 + 0.3 * w, [3, 0, 1, 2]),   # 1/s e^{-0.3 s}: -90 - 17.2 w deg
    (lambda w: np.pi + 0.1 * w, [0, 1, 2, 3]),       # 1/s² e^{-0.1 s}: -180 - 5.7 w deg
])
def test_phase_is_continuous_in_frequency_whatever_the_order_given(lag, order):
    # A unit-gain output lagging the input by lag(w) rad: the phase must be -lag(w) in deg,
    # unwrapped in ascending frequency and on analysis' branch (the lowest in (-270, 90]),
    # whatever order the frequencies are passed in. Before: unwrapped in the order given
    # (267.5 instead of -92.5 deg), and a type-2 loop read 360 deg off (179.2 for -180.8).
    t = np.arange(1024) * DT
    omega = 2 * np.pi * np.array([2, 13, 19, 77]) / (1024 * DT)
    amplitudes, phases = np.array([1.0, 0.5, 0.3, 0.1]), np.array([0.3, 1.0, 2.0, -1.0])
    u = _sines(t, amplitudes, omega, phases)
    y = _sines(t, amplitudes, omega, phases - lag(omega))
    order = np.array(order)
    result = fourier_coefficients(_one_run(u, y), frequencies=omega[order])
    np.testing.assert_allclose(result.phase_deg[0], -np.degrees(lag(omega[order])), atol=1e-6)


@pytest.mark.parametrize("separation", [0.0, 1e-5])
def test_frequencies_closer_than_half_a_cycle_are_refused(separation):
    # Two copies of a sine split its coefficient between them (0.25 and 0.25 for 0.5), and a
    # near-copy corrupted the joint fit (12.9 dB for 6.0 with 1 % noise); refused, naming both.
    t = np.arange(1024) * DT
    omega = 2 * np.pi * np.array([3, 11]) / (1024 * DT)
    u = _sines(t, np.ones(2), omega, np.zeros(2))
    twice = np.array([omega[0], omega[0] * (1 + separation), omega[1]])
    with pytest.raises(ValueError, match=r"run 'run': frequencies 0\.2\d+ and 0\.2\d+ rad/s are closer than half"):
        fourier_coefficients(_one_run(u, 2 * u), frequencies=twice)
