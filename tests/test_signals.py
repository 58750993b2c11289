"""Sum-of-sines design and frequency detection, against the seed's Table 2, closed forms,
scipy filter responses and the known truth of generated signals."""

import re

import numpy as np
import pytest
from scipy import signal

from seed_tables import TABLE2 as TABLE2_PRINTED

from pvid_jax import synthetic
from pvid_jax.signals import TABLE2, TABLE2_RUN_LENGTH, detect_frequencies, sum_of_sines, whole_cycle_segment

DT = 1.0 / 12.0



def _fine_crest(sines):
    """Crest factor of the continuous waveform, from a dense grid over one period."""
    t = np.linspace(0.0, sines.duration, max(20_001, 200 * int(sines.cycles.max())))
    x = np.sin(np.outer(t, sines.frequencies) + sines.phases) @ sines.amplitudes
    return np.max(np.abs(x)) / np.sqrt(np.sum(sines.amplitudes**2) / 2)


def test_table2_is_the_printed_table():
    np.testing.assert_array_equal(TABLE2, np.array(TABLE2_PRINTED))


def test_table2_frequencies_are_whole_cycles_of_1024_samples():
    # The printed frequencies are 2 pi cycles / (1024 samples * 1/12 s) to their 3 decimals...
    frequency, cycles = TABLE2[:, 0], TABLE2[:, 1]
    design = 2 * np.pi * cycles / (1024 * DT)
    assert np.all(np.abs(design - frequency) <= 0.0005 + 1e-12)
    # ...not of the 85.485 s run length: only the first row agrees with it (up to 0.028 rad/s off).
    at_run_length = 2 * np.pi * cycles / TABLE2_RUN_LENGTH
    agrees = np.abs(at_run_length - frequency) <= 0.0005
    assert agrees.tolist() == [True] + [False] * 10
    assert np.max(np.abs(at_run_length - frequency)) == pytest.approx(0.0284, abs=1e-4)


def test_default_design_is_table2_over_the_run_length():
    sines = sum_of_sines(TABLE2_RUN_LENGTH, DT)
    np.testing.assert_allclose(sines.frequencies, 2 * np.pi * TABLE2[:, 1] / 85.485, rtol=1e-15)
    np.testing.assert_array_equal(sines.amplitudes, TABLE2[:, 2])
    # Each sine is periodic in the run length: x(t + T) = x(t).
    t = np.linspace(0.0, 10.0, 101)
    np.testing.assert_allclose(sines(t + 85.485), sines(t), atol=1e-10)
    assert sines.sample(DT).shape == (1026,)  # round(85.485 * 12) samples
    # Table 2's cycles given in another order: each sine keeps its printed amplitude (the 2-cycle
    # sine got 0.00359, the 217-cycle sine's, when they came in reverse)
    reverse = sum_of_sines(TABLE2_RUN_LENGTH, DT, cycles=TABLE2[::-1, 1].astype(int))
    np.testing.assert_array_equal(reverse.cycles, TABLE2[:, 1])
    np.testing.assert_array_equal(reverse.amplitudes, TABLE2[:, 2])


def test_non_whole_cycles_raise_naming_the_frequency():
    duration = 85.485
    bad = 2 * np.pi * 2.5 / duration
    with pytest.raises(ValueError) as info:
        sum_of_sines(duration, DT, frequencies=[bad, 2 * np.pi * 7 / duration], amplitudes=[1, 1])
    message = str(info.value)
    assert f"{bad:.9g}" in message and "2.500000 cycles" in message
    # The nearest whole-cycle frequency: 2 or 3 cycles, round(2.5) = 2 (banker's), 0.147 rad/s.
    assert f"{2 * np.pi * 2 / duration:.9g}" in message
    with pytest.raises(ValueError, match=r"cycles must be whole numbers.*2\.5"):
        sum_of_sines(duration, DT, cycles=[2.5, 7], amplitudes=[1, 1])


def test_integral_multiple_raises_naming_both():
    duration = 60.0
    w = 2 * np.pi * np.array([3, 7, 21]) / duration
    for kwargs in ({"cycles": [3, 7, 21]}, {"frequencies": w}):
        with pytest.raises(ValueError) as info:
            sum_of_sines(duration, DT, amplitudes=[1, 1, 1], **kwargs)
        message = str(info.value)
        assert f"{w[2]:.6g} rad/s (21 cycles) is 7 times" in message
        assert f"{w[0]:.6g} rad/s (3 cycles)" in message
    with pytest.raises(ValueError, match=r"\(5 cycles\) is given twice"):
        sum_of_sines(duration, DT, cycles=[5, 5], amplitudes=[1, 1])
    # Accepted on request, and Table 2 (6 = 3*2, 38 = 2*19, ...) always, to reproduce the seed.
    assert sum_of_sines(duration, DT, cycles=[3, 7, 21], amplitudes=[1, 1, 1], allow_multiples=True).cycles.tolist() == [3, 7, 21]
    assert sum_of_sines(duration, DT, cycles=TABLE2[:, 1]).cycles.tolist() == TABLE2[:, 1].astype(int).tolist()


def test_a_repeated_sine_or_no_power_is_refused():
    # [3, 3] cycles reported rms 1.0 for an actual 1.414; all-zero amplitudes gave NaN amplitudes.
    with pytest.raises(ValueError, match=r"\(3 cycles\) is given twice"):
        sum_of_sines(10.0, 0.1, cycles=[3, 3], amplitudes=[1, 1], allow_multiples=True)
    with pytest.raises(ValueError, match="not all zero"):
        sum_of_sines(10.0, 0.1, cycles=[3, 7], amplitudes=[0, 0], rms=1.0)


def test_nyquist_and_options_raise():
    with pytest.raises(ValueError, match="Nyquist"):
        sum_of_sines(10.0, 0.1, cycles=[3, 160], amplitudes=[1, 1])  # 100.5 rad/s > 31.4
    with pytest.raises(ValueError, match="unknown phases 'zero'"):
        sum_of_sines(10.0, 0.1, cycles=[3, 7], amplitudes=[1, 1], phases="zero")
    with pytest.raises(ValueError, match="needs 11 sines, got 2"):
        sum_of_sines(10.0, 0.1, cycles=[3, 7])


def test_schroeder_phases_closed_form_and_crest_factor():
    n = 11
    k = np.arange(1, n + 1)
    sines = sum_of_sines(60.0, DT, cycles=k, amplitudes=np.ones(n), phases="schroeder", allow_multiples=True)
    # Schroeder (1970), equal amplitudes: phi_k = -pi k (k - 1) / N.
    closed_form = -np.pi * k * (k - 1) / n
    np.testing.assert_allclose(np.exp(1j * sines.phases), np.exp(1j * closed_form), atol=1e-12)
    # In phase the crest factor would be sqrt(2N) = 4.69; Schroeder's is 1.906 here.
    assert _fine_crest(sines) < 1.95
    random_crests = [
        _fine_crest(sum_of_sines(60.0, DT, cycles=k, amplitudes=np.ones(n), seed=s, allow_multiples=True))
        for s in range(20)
    ]
    assert _fine_crest(sines) < np.median(random_crests)  # median of random phases: about 2.5


@pytest.mark.parametrize(
    "kwargs, bound",
    [
        ({"cycles": np.arange(11, 22), "amplitudes": np.ones(11)}, 1.75),  # measured 1.70 (Schroeder 1.87)
        ({}, 1.70),  # Table 2 amplitudes: measured 1.63 (Schroeder 2.17, random seed 0: 2.27)
    ],
)
def test_min_crest_beats_schroeder(kwargs, bound):
    schroeder = sum_of_sines(TABLE2_RUN_LENGTH, DT, phases="schroeder", **kwargs)
    min_crest = sum_of_sines(TABLE2_RUN_LENGTH, DT, phases="min-crest", **kwargs)
    np.testing.assert_array_equal(min_crest.amplitudes, schroeder.amplitudes)
    assert _fine_crest(min_crest) <= _fine_crest(schroeder)
    assert _fine_crest(min_crest) < bound
    # Samples never peak above the waveform.
    assert min_crest.crest_factor(DT) <= _fine_crest(min_crest) + 1e-9


def test_rms_scaling():
    # 1024 samples at 1/12 s hold whole cycles of every sine, so the sample rms is exact.
    sines = sum_of_sines(1024 * DT, DT, rms=0.37, seed=4)
    x = sines.sample(DT)
    assert np.sqrt(np.mean(x**2)) == pytest.approx(0.37, rel=1e-12)
    np.testing.assert_allclose(sines.amplitudes / sines.amplitudes[0], TABLE2[:, 2] / TABLE2[0, 2], rtol=1e-14)


def test_random_phases_are_seeded():
    a = sum_of_sines(TABLE2_RUN_LENGTH, DT, seed=7)
    b = sum_of_sines(TABLE2_RUN_LENGTH, DT, seed=7)
    c = sum_of_sines(TABLE2_RUN_LENGTH, DT, seed=8)
    np.testing.assert_array_equal(a.phases, b.phases)
    assert not np.allclose(a.phases, c.phases)
    assert np.all((a.phases >= 0) & (a.phases < 2 * np.pi))


def test_turbulence_shapes_follow_filter_gain():
    duration = 85.485
    cycles = np.arange(11, 22)  # equally spaced (equal bands), no multiples
    omega = 2 * np.pi * cycles / duration
    bandwidth = 1.5
    first = sum_of_sines(duration, DT, cycles=cycles, amplitudes=("first-order", bandwidth))
    _, gain = signal.freqs([1.0], [1.0 / bandwidth, 1.0], worN=omega)
    np.testing.assert_allclose(first.amplitudes / first.amplitudes[0], np.abs(gain / gain[0]), rtol=1e-12)

    zeta = 0.4
    second = sum_of_sines(duration, DT, cycles=cycles, amplitudes=("second-order", bandwidth, zeta))
    _, gain = signal.freqs([bandwidth**2], [1.0, 2 * zeta * bandwidth, bandwidth**2], worN=omega)
    np.testing.assert_allclose(second.amplitudes / second.amplitudes[0], np.abs(gain / gain[0]), rtol=1e-12)

    # Unequal spacing: A ∝ |F| sqrt(d omega), d omega the band each sine stands for.
    shaped = sum_of_sines(duration, DT, cycles=TABLE2[:, 1], amplitudes=("first-order", bandwidth))
    omega = 2 * np.pi * TABLE2[:, 1] / duration
    _, gain = signal.freqs([1.0], [1.0 / bandwidth, 1.0], worN=omega)
    expected = np.abs(gain) * np.sqrt(np.gradient(omega))
    np.testing.assert_allclose(shaped.amplitudes, expected / expected.max(), rtol=1e-12)


# ------------------------------------------------------------------------------------------
# detection of drifting sines
# ------------------------------------------------------------------------------------------

# The seed's flight frequencies (rad/s) with a Table-2-like falling amplitude.
FLIGHT = np.array([0.18, 0.79, 1.00, 1.49, 2.49, 3.23, 5.09, 7.00])
FLIGHT_AMPLITUDES = np.array([1.17, 0.726, 0.5, 0.3, 0.2, 0.12, 0.08, 0.05])


def _drifting_sum(relative_drift, kind, n_samples=1026, seed=0):
    """Sines whose frequency drifts with average exactly FLIGHT over the record.

    linear: omega(t) = w (1 + r (2t/T - 1)); sine: omega(t) = w (1 + r sin(2 pi t / T)).
    Both average to w over [0, T] and are symmetric about T/2, as any window weights them.
    """
    t = np.arange(n_samples) * DT
    span = n_samples * DT
    phases = np.random.default_rng(seed).uniform(0, 2 * np.pi, FLIGHT.size)
    signs = np.where(np.arange(FLIGHT.size) % 2, 1.0, -1.0)
    x = np.zeros(n_samples)
    for w, a, p, r in zip(FLIGHT, FLIGHT_AMPLITUDES, phases, relative_drift * signs):
        if kind == "linear":
            angle = w * (t + r * (t**2 / span - t))
        else:
            angle = w * (t + r * span / (2 * np.pi) * (1 - np.cos(2 * np.pi * t / span)))
        x += a * np.sin(angle + p)
    return x


@pytest.mark.parametrize("kind", ["linear", "sine"])
@pytest.mark.parametrize("relative_drift", [0.0, 0.02])
def test_detect_recovers_average_of_drifting_frequencies(kind, relative_drift):
    x = _drifting_sum(relative_drift, kind)
    found = detect_frequencies(x, DT)
    assert found.frequencies.size == FLIGHT.size
    # Measured worst: 0.0041 rad/s (0.79 rad/s, sine drift), against a bin of 2 pi/85.5 s = 0.073 rad/s.
    np.testing.assert_allclose(found.frequencies, FLIGHT, atol=0.006)
    # Each segment is the longest holding whole cycles: end within half a sample of a whole
    # cycle, and one more cycle would not fit in the record.
    cycles = found.frequencies * found.segment_samples * DT / (2 * np.pi)
    assert np.all(np.abs(cycles - found.cycles) <= found.frequencies * DT / (4 * np.pi) + 1e-12)
    assert np.all(found.segment_samples <= x.size)
    assert np.all((found.cycles + 1) * 2 * np.pi / found.frequencies > x.size * DT)


def test_detect_exact_sines_and_power_fractions():
    sines = sum_of_sines(TABLE2_RUN_LENGTH, DT, seed=2)
    found = detect_frequencies(sines.sample(DT), DT)
    # all eleven of Table 2's sines, down to the last, which holds 5.5e-6 of the power (300 times
    # smaller in amplitude than the first): before 2026-12-21 only the six above 1e-3 of the power
    share = sines.amplitudes**2 / np.sum(sines.amplitudes**2)
    assert found.frequencies.size == 11
    np.testing.assert_allclose(found.frequencies, sines.frequencies, atol=2e-4)
    np.testing.assert_allclose(found.power_fraction, share, rtol=0.02)


def test_detect_finds_the_campaigns_weak_drifting_sines_and_no_sidebands():
    # The simulated campaign's drive: the eight flight frequencies, each wandering in frequency
    # (rms 3 %) and amplitude; the truth is their average frequencies. The highest two hold
    # 1e-4 to 3e-4 of the power, and a strong sine's amplitude wander puts sidebands at up to
    # 1 % of its power beside it (0.34 rad/s beside 0.18).
    runs = synthetic.campaign()
    complete = extra = 0
    for i in range(runs.n_runs):
        found = detect_frequencies(runs.forcing[i], runs.dt).frequencies
        near = np.abs(found[:, None] / synthetic.FLIGHT_FREQUENCIES[None, :] - 1) < 0.06
        complete += bool(np.all(np.any(near, axis=0)))
        extra += int(np.sum(~np.any(near, axis=1)))
    # measured: 42 of 43 complete (one run's 0.79 and 1.00 rad/s drift into one cluster), one
    # extra frequency in all; before 2026-12-21 no run was complete (5 or 6 found) and 15 extra
    assert complete >= 40
    assert extra <= 3


@pytest.mark.parametrize("snr_db", [40, 20])
def test_detect_stands_sines_above_the_noise_floor(snr_db):
    rng = np.random.default_rng(4)
    assert detect_frequencies(rng.standard_normal(4000), DT).frequencies.size == 0  # noise alone
    sines = sum_of_sines(TABLE2_RUN_LENGTH, DT, seed=2)
    x = sines.sample(DT)
    noisy = x + rng.standard_normal(x.size) * x.std() * 10 ** (-snr_db / 20)
    found = detect_frequencies(noisy, DT).frequencies
    near = np.abs(found[:, None] / sines.frequencies[None, :] - 1) < 0.01
    assert not np.any(~np.any(near, axis=1))  # nothing but Table 2's sines
    # Hann window: a sine's peak power (A N / 4)² against the noise's mean sigma² 3N/8, so it
    # stands 30 median (ln 2 means) noise powers up where A > 11 sigma / sqrt(N); with a
    # margin, every sine with A > 25 sigma / sqrt(N) is found (at 40 dB nine of the eleven, at 20 dB four)
    sigma = x.std() * 10 ** (-snr_db / 20)
    clear = sines.amplitudes > 25 * sigma / np.sqrt(x.size)
    assert np.all(np.any(near, axis=0)[clear])
    assert np.sum(clear) == {40: 9, 20: 4}[snr_db]


def test_whole_cycle_segment_examples():
    # 2 cycles in 85.485 s: 1025.82 samples, rounded to 1026 (the whole record of 1026).
    cycles, samples = whole_cycle_segment(2 * np.pi * 2 / 85.485, 1026, DT)
    assert (cycles, samples) == (2, 1026)
    # 1 rad/s in 800 samples (66.67 s): 10 cycles = 62.83 s = 753.98 samples -> 754.
    cycles, samples = whole_cycle_segment(1.0, 800, DT)
    assert (cycles, samples) == (10, 754)


def test_detect_rejects_bad_input():
    with pytest.raises(ValueError, match="constant"):
        detect_frequencies(np.ones(100), DT)
    with pytest.raises(ValueError, match=re.escape("[samples]")):
        detect_frequencies(np.ones((2, 100)), DT)
    x = np.sin(np.arange(1026) * DT)
    x[400] = np.nan
    with pytest.raises(ValueError, match=r"sample 400 \(t = 33\.3333 s\) is nan"):
        detect_frequencies(x, DT)


@pytest.mark.parametrize("kind, primes", [("fo", [2, 3, 5, 7, 11, 13, 17, 19, 23, 29, 31]),
                                          ("so", [2, 3, 5, 7, 11, 13, 17])])
def test_detect_finds_the_real_disturbances_sines(cphs_dir, kind, primes):
    # The recordings' disturbance: sines at prime multiples of 0.05 Hz, amplitudes as 1/prime
    # (the data's README), 45 s at 60 Hz. The lowest two, 0.10 and 0.15 Hz, are 2.25 bins apart,
    # which the Hann window does not always resolve: one cluster between them may stand for both.
    from pvid_jax import load_runs

    columns = "time,realtime,ref,inp,dis,q" + (",dq" if kind == "so" else "")
    runs = load_runs(sorted(cphs_dir.glob(f"*/*_{kind}_*.csv")), input="dis", output="inp", columns=columns)
    designed = 2 * np.pi * 0.05 * np.array(primes)
    assert runs.n_runs == 20
    for i in range(runs.n_runs):
        found = detect_frequencies(runs.input[i, : runs.lengths[i]], runs.dt).frequencies
        near = np.abs(found[:, None] / designed[None, :] - 1) < 0.03
        between = (found > designed[0]) & (found < designed[1])
        assert np.all(np.any(near, axis=1) | between), (runs.names[i], found)  # nothing else
        assert np.all(np.any(near, axis=0)[2:]), (runs.names[i], found)  # every sine from 0.25 Hz up
