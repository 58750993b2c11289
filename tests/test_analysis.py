"""Crossover, crossover-model fit, rho^2 and Wilcoxon against exact cases and scipy / python-control."""

import itertools

import control
import numpy as np
import pytest
import scipy.optimize
import scipy.signal
import scipy.stats

from pvid_jax.analysis import (
    compare_conditions,
    crossover,
    crossover_of,
    fit_crossover_model,
    linear_correlation,
    linear_correlation_coherence,
)
from pvid_jax.sampled import freqresp

GRID = np.geomspace(0.01, 100, 2000)  # rad/s


def crossover_model(wc, tau):
    return lambda omega: wc / (1j * omega) * np.exp(-1j * omega * tau)


@pytest.mark.parametrize("wc, tau", [(1.7, 0.2), (1.18, 0.35), (4.0, 0.05)])
def test_crossover_model_gives_back_wc_and_tau_e(wc, tau):
    expected_pm = 90 - np.degrees(wc * tau)
    for result in (crossover(GRID, crossover_model(wc, tau)(GRID)), crossover_of(crossover_model(wc, tau))):
        np.testing.assert_allclose(result["wc"], wc, rtol=1e-12)
        np.testing.assert_allclose(result["tau_e"], tau, rtol=1e-10)
        np.testing.assert_allclose(result["phase_margin_deg"], expected_pm, rtol=1e-10)


# L = K wn^2 / (s (s^2 + 2 zeta wn s + wn^2)): the seed's Yp Yc with K = 2, wn = 10, zeta = 0.2.
K, WN, ZETA = 2.0, 10.0, 0.2
NUM, DEN = [K * WN**2], [1.0, 2 * ZETA * WN, WN**2, 0.0]


def test_rational_loop_against_python_control_margins():
    _, pm, _, _, wgc, _ = control.stability_margins(control.tf(NUM, DEN))
    exact = crossover_of(lambda w: freqresp(NUM, DEN, w))
    np.testing.assert_allclose(exact["wc"], wgc, rtol=1e-7)
    np.testing.assert_allclose(exact["phase_margin_deg"], pm, rtol=1e-7)
    on_grid = crossover(GRID, freqresp(NUM, DEN, GRID))  # log interpolation on 2000 points
    np.testing.assert_allclose(on_grid["wc"], wgc, rtol=1e-5)
    np.testing.assert_allclose(on_grid["phase_margin_deg"], pm, rtol=1e-5)


def test_delayed_loop_against_brentq():
    tau = 0.15
    response = lambda w: freqresp(NUM, DEN, w, tau=tau)
    wc = scipy.optimize.brentq(lambda w: abs(response(w)) - 1, 0.5, 5.0, xtol=1e-14)
    _, pm_without_delay, *_ = control.stability_margins(control.tf(NUM, DEN))
    expected_pm = pm_without_delay - np.degrees(wc * tau)  # the delay only lowers the phase
    result = crossover_of(response)
    np.testing.assert_allclose(result["wc"], wc, rtol=1e-9)
    np.testing.assert_allclose(result["phase_margin_deg"], expected_pm, rtol=1e-6)
    np.testing.assert_allclose(result["tau_e"], np.radians(90 - expected_pm) / wc, rtol=1e-6)
    on_grid = crossover(GRID, response(GRID))
    np.testing.assert_allclose(on_grid["phase_margin_deg"], expected_pm, rtol=1e-5)


def test_batched_crossover_equals_loop_and_nan_without_crossing():
    responses = np.stack([
        crossover_model(1.7, 0.2)(GRID),
        freqresp(NUM, DEN, GRID, tau=0.15),
        np.full(GRID.size, 0.5 + 0j),  # |L| never reaches 1
    ]).reshape(3, 1, GRID.size)
    together = crossover(GRID, responses)
    assert together["wc"].shape == (3, 1)
    for i in range(2):
        alone = crossover(GRID, responses[i, 0])
        for key in together:
            np.testing.assert_allclose(together[key][i, 0], alone[key], rtol=1e-14)
    assert np.isnan(together["wc"][2, 0]) and np.isnan(together["tau_e"][2, 0])


def test_an_absent_frequency_is_left_out_not_carried_along():
    # NaN marks an absent frequency (FourierResult). Before, the unwrapped phase carried it to
    # every later entry (PM and tau_e NaN while wc was reported) and a crossing across it was
    # missed; now each row is read over its finite entries, as the same grid without them.
    omega = np.geomspace(0.3, 10, 15)
    response = freqresp(NUM, DEN, omega, tau=0.15)
    k = int(np.argmax(np.abs(response) < 1))  # the first entry past the crossing
    for gap in (0, 3, k, k - 1):
        holed = response.copy()
        holed[gap] = np.nan
        kept = np.arange(omega.size) != gap
        expected = crossover(omega[kept], response[kept])
        result = crossover(omega, holed)
        for key in expected:
            np.testing.assert_allclose(result[key], expected[key], rtol=1e-14)
            assert np.isfinite(result[key])
        fitted = fit_crossover_model(omega, holed, band=(0.5, 5.0))
        alone = fit_crossover_model(omega[kept], response[kept], band=(0.5, 5.0))
        for key in ("wc", "tau_e", "rms_log_magnitude", "rms_phase_deg", "n_frequencies"):
            np.testing.assert_allclose(fitted[key], alone[key], rtol=1e-12)


def test_fit_crossover_model_refuses_an_unordered_grid():
    # Shuffled, it returned tau_e -0.24 s for 0.3 s (the phase unwrapped out of order).
    omega = np.geomspace(0.5, 8, 12)
    with pytest.raises(ValueError, match="ascending"):
        fit_crossover_model(omega[::-1], crossover_model(1.7, 0.3)(omega[::-1]))


def test_fit_crossover_model_is_exact_on_the_model():
    omega = np.geomspace(0.5, 8, 12)
    result = fit_crossover_model(omega, crossover_model(1.7, 0.21)(omega))
    np.testing.assert_allclose([result["wc"], result["tau_e"]], [1.7, 0.21], rtol=1e-12)
    assert result["rms_log_magnitude"] < 1e-12 and result["rms_phase_deg"] < 1e-10
    # a band whose phase is past -270 deg (-296 at 12 rad/s): unwrapped along the whole grid first
    omega = np.geomspace(0.5, 20, 40)
    result = fit_crossover_model(omega, crossover_model(1.7, 0.3)(omega), band=(10.0, 20.0))
    np.testing.assert_allclose([result["wc"], result["tau_e"]], [1.7, 0.3], rtol=1e-12)


def test_fit_crossover_model_against_scipy_least_squares():
    omega = np.geomspace(0.1, 20, 40)
    response = freqresp(NUM, DEN, omega, tau=0.15)
    band = (0.5, 5.0)
    inside = (omega >= band[0]) & (omega <= band[1])
    w, l = omega[inside], response[inside]

    def residuals(p):  # ln|L| - ln(wc/w) and phase + pi/2 + w tau (rad)
        wc, tau = p
        return np.r_[np.log(np.abs(l)) - np.log(wc / w), np.unwrap(np.angle(l)) + np.pi / 2 + w * tau]

    oracle = scipy.optimize.least_squares(residuals, [1.0, 0.1], xtol=1e-15, ftol=1e-15, gtol=1e-15).x
    result = fit_crossover_model(omega, response, band=band)
    np.testing.assert_allclose([result["wc"], result["tau_e"]], oracle, rtol=1e-8)
    assert result["n_frequencies"] == inside.sum()


def sine_plus_noise_coefficients(snr_power, runs=4000, n=1024, cycles=(5, 23, 71), random_phase=False, seed=0):
    """Fourier coefficients (Eqs. 3-4 as a sum over whole cycles) of deterministic sines plus white noise.

    Noise of variance 1 gives E|C_noise|^2 = 1/n at each frequency; a sine of amplitude A
    gives |C|^2 = A^2/4. So A = 2 sqrt(S/n) sets the signal power S in units of the noise N.
    """
    rng = np.random.default_rng(seed)
    k = np.arange(n)
    amplitudes = 2 * np.sqrt(np.asarray(snr_power) / n)
    phases = rng.uniform(0, 2 * np.pi, (runs, 1)) * np.asarray(cycles) if random_phase else np.zeros((1, len(cycles)))
    angles = 2 * np.pi * np.outer(k, cycles) / n  # [samples, freqs]
    signal = np.einsum("f,rsf->rs", amplitudes, np.cos(angles[None] + phases[:, None, :]))
    x = signal + rng.standard_normal((runs, n))
    basis = np.exp(-1j * angles)
    output = x @ basis / n
    reference = np.exp(1j * phases) * np.ones((runs, len(cycles)))  # the forcing's own phase
    return output, reference


def test_linear_correlation_is_signal_over_total_power():
    snr = np.array([9.0, 1.0, 1 / 9])  # rho^2 = S/(S+N) = 0.9, 0.5, 0.1
    output, _ = sine_plus_noise_coefficients(snr)
    rho2 = linear_correlation(output)
    np.testing.assert_allclose(rho2, snr / (snr + 1), atol=0.03)


def test_linear_correlation_aligns_runs_by_the_forcing_phase():
    snr = np.array([9.0, 1.0, 1 / 9])
    output, reference = sine_plus_noise_coefficients(snr, random_phase=True, seed=1)
    assert np.all(linear_correlation(output) < 0.05)  # unaligned, the linear part averages out
    np.testing.assert_allclose(linear_correlation(output, reference_coefficients=reference), snr / (snr + 1), atol=0.03)


def test_coherence_estimate_of_linear_correlation():
    rng = np.random.default_rng(2)
    forcing = rng.standard_normal(2**15)
    output = scipy.signal.lfilter([0.5], [1, -0.5], forcing)  # |H|^2 = 0.25/(1.25 - cos(omega T))
    noisy = output + np.sqrt(0.2) * rng.standard_normal(forcing.size)
    omega, rho2 = linear_correlation_coherence(forcing, noisy, dt=0.1, nperseg=256)
    h2 = 0.25 / (1.25 - np.cos(omega * 0.1))
    # About 255 Welch segments: each estimate scatters by a few hundredths; the mean is unbiased.
    np.testing.assert_allclose(rho2, h2 / (h2 + 0.2), atol=0.1)
    assert abs(np.mean(rho2 - h2 / (h2 + 0.2))) < 0.01


def test_compare_conditions_against_mannwhitneyu_and_hand_rank_sum():
    rng = np.random.default_rng(3)
    three_g = rng.normal(1.71, 0.3, 33)
    level = rng.normal(1.18, 0.3, 10)
    values = np.r_[three_g, level, np.nan]
    labels = ["3g"] * 33 + ["level"] * 10 + ["level"]
    result = compare_conditions(values, labels)
    assert result["test"] == "wilcoxon-rank-sum" and result["conditions"] == ("3g", "level")
    assert result["n"] == (33, 10) and result["dropped"] == 1
    # Hand: W = rank sum of 3g; z = (W - n1 (N + 1)/2) / sqrt(n1 n2 (N + 1)/12).
    ranks = np.argsort(np.argsort(np.r_[three_g, level])) + 1
    w = ranks[:33].sum()
    z = (w - 33 * 44 / 2) / np.sqrt(33 * 10 * 44 / 12)
    np.testing.assert_allclose(result["rank_sum"], w)
    np.testing.assert_allclose(result["statistic"], z, rtol=1e-12)
    oracle = scipy.stats.mannwhitneyu(three_g, level, use_continuity=False, method="asymptotic")
    np.testing.assert_allclose(result["p"], oracle.pvalue, rtol=1e-10)
    np.testing.assert_allclose(result["mean"], (three_g.mean(), level.mean()))
    np.testing.assert_allclose(result["median"], (np.median(three_g), np.median(level)))


def test_compare_conditions_is_exact_for_small_groups_and_corrects_for_ties():
    # 3 against 3, fully separated: the exact two-sided p is 2 of the C(6, 3) = 20 arrangements;
    # the normal approximation (scipy.stats.ranksums) gave 0.0495
    result = compare_conditions([1.0, 1.1, 1.2, 2.0, 2.1, 2.2], ["a"] * 3 + ["b"] * 3)
    assert result["method"] == "exact" and result["p"] == pytest.approx(2 / 20, rel=1e-12)
    # small tied groups: every split of the pooled values, counted here by hand (the normal
    # approximation gave 0.105 for [1, 2, 2] against [2, 3, 4]; the exact p is 6 of 20 splits)
    pooled = np.array([1.0, 2.0, 2.0, 2.0, 3.0, 4.0])
    ranks = scipy.stats.rankdata(pooled)
    sums = np.array([ranks[list(split)].sum() for split in itertools.combinations(range(6), 3)])
    observed = ranks[:3].sum()
    by_hand = np.mean(np.abs(sums - sums.mean()) >= abs(observed - sums.mean()) - 1e-12)
    result = compare_conditions(pooled, ["a"] * 3 + ["b"] * 3)
    assert result["method"] == "permutation" and by_hand == pytest.approx(0.3) and result["p"] == pytest.approx(by_hand)
    # tied values in groups too large to enumerate: the normal approximation with the tie
    # correction (ranksums has none)
    rng = np.random.default_rng(4)
    a, b = np.round(rng.normal(1.7, 0.1, 30), 1), np.round(rng.normal(1.6, 0.1, 25), 1)
    result = compare_conditions(np.r_[a, b], ["a"] * 30 + ["b"] * 25)
    oracle = scipy.stats.mannwhitneyu(a, b, use_continuity=False, method="asymptotic")
    assert result["method"] == "asymptotic" and result["p"] == pytest.approx(oracle.pvalue, rel=1e-12)
    # z by hand: (W - na (N + 1)/2) / sqrt(na nb / 12 (N + 1 - sum(t^3 - t) / (N (N - 1))))
    _, counts = np.unique(np.r_[a, b], return_counts=True)
    w = scipy.stats.rankdata(np.r_[a, b])[:30].sum()
    z = (w - 30 * 56 / 2) / np.sqrt(30 * 25 / 12 * (56 - np.sum(counts**3 - counts) / (55 * 54)))
    assert result["statistic"] == pytest.approx(z, rel=1e-12) and 2 * scipy.stats.norm.sf(abs(z)) == pytest.approx(
        result["p"], rel=1e-12)
    # every value tied: every arrangement has the same rank sum, so p = 1 (the tie-corrected
    # variance is 0; this gave NaN)
    result = compare_conditions([1.0] * 6, ["a"] * 3 + ["b"] * 3)
    assert result["p"] == 1.0 and result["statistic"] == 0.0
    # labels compared as text, the pair too (pair=(1, 0) said "condition 1 not found; the labels are ['0', '1']")
    result = compare_conditions([1.0, 1.1, 1.2, 2.0, 2.1, 2.2], [0, 0, 0, 1, 1, 1], pair=(1, 0))
    assert result["conditions"] == ("1", "0") and result["mean"] == pytest.approx((2.1, 1.1))


def test_compare_conditions_needs_two_labels():
    with pytest.raises(ValueError, match="3 labels"):
        compare_conditions([1, 2, 3], ["a", "b", "c"])
    result = compare_conditions([1, 2, 3, 4], ["a", "b", "c", "b"], pair=("b", "a"))
    assert result["conditions"] == ("b", "a") and result["n"] == (2, 1)
    with pytest.raises(ValueError, match="'b' with itself"):
        compare_conditions([1, 2, 3, 4], ["a", "b", "c", "b"], pair=("b", "b"))
