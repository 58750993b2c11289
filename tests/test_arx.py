"""ARX least squares against simulated difference equations, numpy oracles and the seed's Table 3."""

import json
import warnings
from pathlib import Path

import numpy as np
import pytest
import scipy.optimize
import scipy.signal
import scipy.stats

from pvid_jax import arx as arx_module
from pvid_jax.arx import arx_model, fit_arx
from pvid_jax.runs import DataError, Runs, stack_runs
from pvid_jax.sampled import table1, w_prime_frequency, freqresp
from seed_tables import TABLE2, TABLE3

DT = 1 / 12
SEED_TABLES = Path(__file__).resolve().parents[2] / "shared" / "reference" / "seed_tables.json"
# Column-3 parameters used to make true ARX coefficients for every Table 1 entry.
PARAMS = dict(K=2.0, a=1.5, b=3.0, zeta=0.3, omega=8.0)


def true_coefficients(entry):
    """(a, b) of Table 1 column 2 from scipy's ZOH of column 3 (times z^-1 for biproper H)."""
    structure = table1(entry)
    num, den = structure.continuous(**{k: PARAMS[k] for k in structure.parameters})
    numd, dend, _ = scipy.signal.cont2discrete((num, den), DT, method="zoh")
    numd, dend = np.ravel(numd), np.ravel(dend)
    if structure.delay_samples:
        numd, dend = np.r_[0.0, numd], np.r_[dend, 0.0]
    a = -dend[1:1 + structure.n_a]
    b = numd[1:1 + structure.n_b]
    return a, b


def simulate(a, b, u, bias=0.0, noise=None):
    """y_n = sum a_i y_{n-i} + sum b_i u_{n-i} + B (+ noise_n), zero initial conditions, by lfilter."""
    den = np.r_[1.0, -np.asarray(a)]
    excitation = scipy.signal.lfilter(np.r_[0.0, b], [1.0], u) + bias
    if noise is not None:
        excitation = excitation + noise
    return scipy.signal.lfilter([1.0], den, excitation)


def one_run(y, u, name="run"):
    return Runs(input=u[None], output=y[None], dt=DT, names=(name,), conditions=("",))


def regressors(y, u, na, nb, bias=True):
    """Observation matrix built independently with numpy (rows n = L..N-1)."""
    lag = max(na, nb)
    n = len(y)
    columns = [y[lag - i:n - i] for i in range(1, na + 1)] + [u[lag - i:n - i] for i in range(1, nb + 1)]
    if bias:
        columns.append(np.ones(n - lag))
    return np.column_stack(columns), y[lag:]


@pytest.mark.parametrize("entry", range(1, 9))
def test_recovers_noise_free_coefficients(entry):
    rng = np.random.default_rng(entry)
    u = rng.standard_normal(500)
    a, b = true_coefficients(entry)
    y = simulate(a, b, u, bias=0.3)
    fit = fit_arx(one_run(y, u), entry=entry)
    if entry == 2:
        np.testing.assert_array_equal(fit.a, [[1.0]])  # a_1 fixed
        np.testing.assert_allclose(fit.b[0], [PARAMS["K"]], atol=1e-8)  # b_1 = K (z-numerator b_1 T)
    else:
        np.testing.assert_allclose(fit.a[0], a, atol=1e-8)
        np.testing.assert_allclose(fit.b[0], b, atol=1e-8)
    np.testing.assert_allclose(fit.bias, [0.3], atol=1e-8)
    assert fit.r2[0] > 1 - 1e-14


def noisy_run(seed=0, n=600, a=(1.5, -0.6), b=(0.2, 0.1), bias=0.2):
    rng = np.random.default_rng(seed)
    u = rng.standard_normal(n)
    y = simulate(a, b, u, bias=bias, noise=0.1 * rng.standard_normal(n))
    return y, u


def test_solution_equals_numpy_lstsq_and_r2_by_hand():
    y, u = noisy_run()
    fit = fit_arx(one_run(y, u), entry=5)
    phi, target = regressors(y, u, 2, 2)
    theta, *_ = np.linalg.lstsq(phi, target, rcond=None)
    np.testing.assert_allclose(np.r_[fit.a[0], fit.b[0], fit.bias[0]], theta, rtol=1e-10, atol=1e-12)
    # Eq. (14) with the squares, by hand.
    prediction = phi @ theta
    r2 = 1 - np.sum((target - prediction) ** 2) / np.sum(target**2)
    np.testing.assert_allclose(fit.r2[0], r2, rtol=1e-12)
    np.testing.assert_allclose(fit.condition_number[0], np.linalg.cond(phi), rtol=1e-9)
    assert fit.n_rows[0] == len(target)


def test_without_bias_and_entry8_lstsq():
    y, u = noisy_run(seed=1, a=(1.2, 0.1, -0.31), b=(0.1, 0.05, 0.02))
    fit = fit_arx(one_run(y, u), entry=8, bias=False)
    phi, target = regressors(y, u, 3, 3, bias=False)
    theta, *_ = np.linalg.lstsq(phi, target, rcond=None)
    np.testing.assert_allclose(np.r_[fit.a[0], fit.b[0]], theta, rtol=1e-10, atol=1e-12)
    assert fit.bias[0] == 0.0


def test_entry2_lstsq_on_differences():
    rng = np.random.default_rng(3)
    u = rng.standard_normal(400)
    y = simulate([1.0], [1.7 * DT], u, bias=0.05, noise=0.01 * rng.standard_normal(400))
    fit = fit_arx(one_run(y, u), entry=2)
    phi = np.column_stack([DT * u[:-1], np.ones(399)])
    theta, *_ = np.linalg.lstsq(phi, y[1:] - y[:-1], rcond=None)
    np.testing.assert_allclose([fit.b[0, 0], fit.bias[0]], theta, rtol=1e-10)
    prediction = y[:-1] + phi @ theta
    np.testing.assert_allclose(fit.r2[0], 1 - np.sum((y[1:] - prediction) ** 2) / np.sum(y[1:] ** 2), rtol=1e-12)
    # standard errors of K (1/s) and B: s² (XᵀX)⁻¹ of the same regression
    covariance = np.sum((y[1:] - prediction) ** 2) / (399 - 2) * np.linalg.inv(phi.T @ phi)
    np.testing.assert_allclose(fit.stderr[0], np.sqrt(np.diag(covariance)), rtol=1e-9)


def batch(lengths=(600, 600, 600)):
    signals = []
    for i, n in enumerate(lengths):
        y, u = noisy_run(seed=10 + i, n=n)
        signals.append(dict(input=u, output=y))
    names = tuple(f"run{i}" for i in range(len(lengths)))
    return stack_runs(signals, dt=DT, names=names, conditions=("3g",) * len(lengths))


FIELDS = ("a", "b", "bias", "r2", "condition_number", "residual_variance", "bic", "stderr")


def test_batched_equals_loop_over_runs():
    runs = batch()
    together = fit_arx(runs, entry=8)
    for i in range(runs.n_runs):
        alone = fit_arx(runs.select(i), entry=8)
        for name in FIELDS:
            np.testing.assert_allclose(getattr(together, name)[i], getattr(alone, name)[0], rtol=1e-12, atol=1e-14)


def test_masked_shorter_run_equals_that_run_alone():
    runs = batch(lengths=(600, 450))
    together = fit_arx(runs, entry=5)
    y, u = noisy_run(seed=11, n=450)
    alone = fit_arx(one_run(y, u), entry=5)
    for name in FIELDS:
        np.testing.assert_allclose(getattr(together, name)[1], getattr(alone, name)[0], rtol=1e-12, atol=1e-14)
    assert together.n_rows[1] == 450 - 2


def test_window_fits_equal_fits_of_the_slices():
    runs = batch(lengths=(600, 450))
    fit = fit_arx(runs, entry=5, window=(200, 100))
    np.testing.assert_array_equal(fit.window_start, [0, 100, 200, 300, 400])
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # windows starting past a run's end have no rows
        short = fit_arx(batch(lengths=(600, 250)), entry=5, window=(200, 100))
    assert short.n_rows[1, 3] == 0 and np.all(np.isnan(short.bic[1, 1:])) and np.all(np.isnan(short.fpe[1, 1:]))
    assert fit.a.shape == (2, 5, 2) and fit.r2.shape == (2, 5)
    for run in range(2):
        for k, start in enumerate(fit.window_start):
            if start + 200 > runs.lengths[run]:
                assert np.isnan(fit.r2[run, k]) and np.all(np.isnan(fit.a[run, k]))  # past the run's end
                continue
            piece = one_run(runs.output[run, start:start + 200], runs.input[run, start:start + 200])
            alone = fit_arx(piece, entry=5)
            for name in FIELDS:
                np.testing.assert_allclose(getattr(fit, name)[run, k], getattr(alone, name)[0], rtol=1e-11, atol=1e-13)
    # 450 samples hold windows starting at 0, 100, 200 only.
    np.testing.assert_array_equal(np.isfinite(fit.r2[1]), [True, True, True, False, False])
    # first_row counts from each window's start
    later = fit_arx(runs, entry=5, window=(200, 100), first_row=3)
    piece = one_run(runs.output[0, 100:300], runs.input[0, 100:300])
    alone = fit_arx(piece, entry=5, first_row=3)
    assert later.n_rows[0, 1] == alone.n_rows[0] == 197
    np.testing.assert_allclose(later.bic[0, 1], alone.bic[0], rtol=1e-10)


def test_new_data_of_the_same_shape_does_not_recompile():
    fit_arx(batch(), entry=8)
    compiled = arx_module._fit_batch._cache_size()
    runs = batch()
    fit_arx(Runs(input=runs.input * 2, output=runs.output + 1, dt=DT, names=runs.names, conditions=runs.conditions), entry=8)
    assert arx_module._fit_batch._cache_size() == compiled


def test_too_short_run_is_named():
    y, u = noisy_run(n=7)
    with pytest.raises(DataError, match="'short'.*entry 8"):
        fit_arx(one_run(y, u, name="short"), entry=8)
    # as many rows as coefficients: no residual degree of freedom, so no error variance (it
    # reported standard errors of 1e-14 and an infinite FPE)
    y, u = noisy_run(n=10)
    with pytest.raises(DataError, match="'short': 10 real samples give 7 regression rows .* needs more than 7"):
        fit_arx(one_run(y, u, name="short"), entry=8)
    with pytest.raises(ValueError, match="two whole numbers"):
        fit_arx(one_run(*noisy_run(n=200)), entry=8, window=(60.9, 25.7))  # was cut to (60, 25)
    whole = fit_arx(one_run(*noisy_run(n=200)), entry=8, window=(60.0, np.int64(25)))
    np.testing.assert_array_equal(whole.a, fit_arx(one_run(*noisy_run(n=200)), entry=8, window=(60, 25)).a)


def test_rank_is_over_the_rows_used_whatever_shares_the_batch():
    # Entry 1 on a nearly constant input: singular values 9.6e-14 apart, rank 2 by
    # numpy.linalg.matrix_rank over the run's 99 rows. The tolerance scaled with the batch's
    # padded length, so next to a 5000-sample run the same run came out rank 1.
    rng = np.random.default_rng(0)
    u = 1.0 + 2e-13 * rng.standard_normal(100)
    y = 0.5 * np.roll(u, 1) + 1e-3 * rng.standard_normal(100)
    X = np.stack([u[:-1], np.ones(99)], axis=1)
    expected = np.linalg.matrix_rank(X)
    long_u, long_y = rng.standard_normal(5000), rng.standard_normal(5000)
    pad = lambda x: np.concatenate([x, np.full(4900, x[-1])])
    mask = np.stack([np.arange(5000) < 100, np.ones(5000, bool)])
    batch = Runs(input=np.stack([pad(u), long_u]), output=np.stack([pad(y), long_y]), dt=DT, names=("short", "long"),
                 conditions=("", ""), mask=mask)
    assert fit_arx(one_run(y, u), entry=1).rank[0] == fit_arx(batch, entry=1).rank[0] == expected == 2


def test_model_frequency_response_oracles():
    a, b = [1.28, 0.00666, -0.288], [-0.0858, 0.119, 0.0317]
    model = arx_model(a, b, dt=DT)
    omega = np.geomspace(0.05, 30, 80)
    # z plane: scipy's freqz of the same G(z).
    _, oracle = scipy.signal.freqz(np.r_[0.0, b], np.r_[1.0, -np.asarray(a)], worN=omega * DT)
    np.testing.assert_allclose(model.frequency_response(omega, plane="z"), oracle, rtol=1e-12)
    # w' plane: equals G(e^{j Omega T}) at the Omega whose nu' is omega, and the w' polynomials at j omega.
    frequency_on_circle = (2 / DT) * np.arctan(omega * DT / 2)
    np.testing.assert_allclose(w_prime_frequency(frequency_on_circle, DT), omega, rtol=1e-13)
    _, on_circle = scipy.signal.freqz(np.r_[0.0, b], np.r_[1.0, -np.asarray(a)], worN=frequency_on_circle * DT)
    np.testing.assert_allclose(model.frequency_response(omega), on_circle, rtol=1e-10)
    num_w, den_w = model.w_prime()
    np.testing.assert_allclose(freqresp(num_w, den_w, omega), on_circle, rtol=1e-9)


def test_fit_frequency_response_and_crossover_equal_loop_over_models():
    runs = batch()
    fit = fit_arx(runs, entry=8)
    omega = np.geomspace(0.1, 10, 30)
    response = fit.frequency_response(omega)
    crossings = fit.crossover()
    assert response.shape == (3, 30) and crossings["wc"].shape == (3,)
    for i, model in enumerate(fit.models()):
        np.testing.assert_allclose(response[i], model.frequency_response(omega), rtol=1e-12)
        for key, value in model.crossover().items():
            np.testing.assert_allclose(crossings[key][i], value, rtol=1e-12)


def table3_crossover(entry, condition, plane="w'"):
    means = TABLE3[f"entry{entry}"][condition]
    return arx_model(means["a"], means["b"], dt=DT, bias=means["B"]).crossover(plane=plane)


def test_table3_entry8_mean_coefficients_give_the_seed_crossovers():
    """Issue check: about 1.8 rad/s (3g) and 1.3 rad/s (level), tolerance 0.1 rad/s.
    Measured in the w' reading: 1.770 and 1.297 rad/s (PM 48.0 and 52.6 deg)."""
    three_g, level = table3_crossover(8, "3g"), table3_crossover(8, "level")
    assert abs(three_g["wc"] - 1.8) < 0.1
    assert abs(level["wc"] - 1.3) < 0.1
    # The seed's per-run means (1.71 and 1.18 rad/s) are means of crossovers, not the
    # crossover of mean coefficients; they agree to 0.12 rad/s.
    assert abs(three_g["wc"] - 1.71) < 0.12 and abs(level["wc"] - 1.18) < 0.12


def test_table3_entry5_crossovers_show_the_level_regression():
    """Entry 5 means: 1.546 rad/s (3g), 0.999 rad/s (level); the seed reports 1-2 rad/s and
    a lower crossover in level flight."""
    three_g, level = table3_crossover(5, "3g"), table3_crossover(5, "level")
    assert level["wc"] < three_g["wc"]
    assert 0.95 < level["wc"] < 2.0 and 0.95 < three_g["wc"] < 2.0


def test_w_prime_and_z_crossovers_are_related_by_nu_prime():
    w_reading, z_reading = table3_crossover(8, "3g"), table3_crossover(8, "3g", plane="z")
    np.testing.assert_allclose(w_prime_frequency(z_reading["wc"], DT), w_reading["wc"], rtol=1e-9)
    np.testing.assert_allclose(z_reading["phase_margin_deg"], w_reading["phase_margin_deg"], rtol=1e-9)


def test_entry8_on_simulated_seed_loop_finds_the_true_crossover():
    """Known truth: e = Table 2 sum of sines, beta = Yp Yc e with Yp Yc = 2 e^{-0.15 s}/(s((s/10)^2 + 0.04 s + 1)),
    simulated on a T/50 grid (delay exact there) and sampled at T; no hold is assumed.
    Truth: wc = 2.083 rad/s, PM = 67.12 deg. Measured (entry 8, w'): 2.092 rad/s, 67.11 deg."""
    rows = np.array(TABLE2)
    frequencies = 2 * np.pi * rows[:, 1] / 85.485  # whole cycles in the run
    fine = 50
    step = DT / fine
    delay = round(0.15 / step)
    t = np.arange(round(85.485 / step) + delay) * step
    phases = np.random.default_rng(0).uniform(0, 2 * np.pi, len(rows))
    error = (rows[:, 2] * np.sin(np.outer(t, frequencies) + phases)).sum(axis=1)
    num, den = [2.0], [0.01, 0.04, 1.0, 0.0]
    _, undelayed, _ = scipy.signal.lsim((num, den), error, t)
    runs = one_run(undelayed[:-delay][::fine], error[delay:][::fine])  # beta(t) = undelayed(t - 0.15)
    # Crossover of the true Yp Yc: brentq on |L| = 1; the delay lowers the rational phase by wc tau.
    magnitude = lambda w: abs(np.polyval(num, 1j * w) / np.polyval(den, 1j * w))
    truth_wc = scipy.optimize.brentq(lambda w: magnitude(w) - 1, 0.5, 5.0, xtol=1e-12)
    rational_phase = np.angle(np.polyval(num, 1j * truth_wc) / np.polyval(den, 1j * truth_wc))
    truth_pm = 180 + np.degrees(rational_phase - truth_wc * 0.15)
    fit = fit_arx(runs, entry=8)
    result = fit.crossover()
    assert fit.r2[0] > 0.999  # the seed reports R^2 = 0.999 for its simulated fits
    np.testing.assert_allclose(result["wc"][0], truth_wc, rtol=0.01)
    np.testing.assert_allclose(result["phase_margin_deg"][0], truth_pm, atol=1.0)


@pytest.mark.skipif(not SEED_TABLES.is_file(), reason="seed tables not found")
def test_typed_in_seed_tables_equal_the_reference_file():
    reference = json.loads(SEED_TABLES.read_text())
    assert TABLE3 == {key: reference["table3_least_squares_means"][key] for key in TABLE3}
    np.testing.assert_array_equal(np.array(TABLE2), np.array(reference["table2_sum_of_sines"]["rows"]))


def test_information_criteria_equal_numpy_and_scipy_oracles():
    y, u = noisy_run(seed=4)
    fit = fit_arx(one_run(y, u), entry=5, first_row=3)
    phi, target = regressors(y, u, 2, 2)
    phi, target = phi[1:], target[1:]  # rows n = 3.. instead of entry 5's own lag 2
    theta, *_ = np.linalg.lstsq(phi, target, rcond=None)
    errors = target - phi @ theta
    n, d = len(target), phi.shape[1]
    variance = np.mean(errors**2)
    log_likelihood = scipy.stats.norm.logpdf(errors, scale=np.sqrt(variance)).sum()
    assert fit.n_rows[0] == n == 597 and fit.n_estimated == d == 5 and fit.first_row == 3
    np.testing.assert_allclose(np.r_[fit.a[0], fit.b[0], fit.bias[0]], theta, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(fit.residual_variance[0], variance, rtol=1e-10)
    np.testing.assert_allclose(fit.log_likelihood[0], log_likelihood, rtol=1e-10)
    np.testing.assert_allclose(fit.aic[0], -2 * log_likelihood + 2 * d, rtol=1e-10)
    np.testing.assert_allclose(fit.bic[0], -2 * log_likelihood + d * np.log(n), rtol=1e-10)
    np.testing.assert_allclose(fit.fpe[0], variance * (n + d) / (n - d), rtol=1e-10)
    covariance = np.sum(errors**2) / (n - d) * np.linalg.inv(phi.T @ phi)
    np.testing.assert_allclose(fit.stderr[0], np.sqrt(np.diag(covariance)), rtol=1e-9)
    # the default rows start at the entry's own lag
    assert fit_arx(one_run(y, u), entry=5).n_rows[0] == 598
    with pytest.raises(ValueError, match="bias must be True or False; got 'no'"):  # was int()'s error
        fit_arx(one_run(y, u), bias="no")
    with pytest.raises(ValueError, match="Unknown Table 1 entry: True"):  # True == 1 fitted entry 1
        fit_arx(one_run(y, u), entry=True)
    with pytest.raises(ValueError, match="first_row.*entry 8's lag 3"):
        fit_arx(one_run(y, u), entry=8, first_row=2)


@pytest.mark.parametrize("truth", [3, 6, 5, 8])
def test_bic_selects_the_simulated_structure(truth):
    """20 runs of a Table 1 structure with white equation error (sd 0.05, known): BIC over
    entries 1, 2, 3, 6, 5 and 8 fitted to the same rows picks the true structure on at least
    18 runs (measured: 19, 19, 19, 20; AIC: 13, 15, 15, 20), and the true structure's maximised
    log-likelihood exceeds the true errors' by half a chi-square on its coefficients and the
    variance (measured 0.3-10.3), below that distribution's 1e-4 upper tail."""
    a, b = true_coefficients(truth)
    signals, innovations = [], []
    for seed in range(20):
        rng = np.random.default_rng(100 + seed)
        u = rng.standard_normal(600)
        e = 0.05 * rng.standard_normal(600)
        signals.append(dict(input=u, output=simulate(a, b, u, bias=0.1, noise=e)))
        innovations.append(e[3:])
    runs = stack_runs(signals, dt=DT, names=tuple(f"run{i}" for i in range(20)), conditions=("",) * 20)
    entries = (1, 2, 3, 6, 5, 8)
    fits = {entry: fit_arx(runs, entry=entry, first_row=3) for entry in entries}
    picked = np.array(entries)[np.argmin(np.stack([fits[e].bic for e in entries]), axis=0)]
    assert np.sum(picked == truth) >= 18, picked
    true_log_likelihood = np.array([scipy.stats.norm.logpdf(e, scale=0.05).sum() for e in innovations])
    gain = fits[truth].log_likelihood - true_log_likelihood
    assert np.all(gain > 0), gain
    assert np.all(gain < 0.5 * scipy.stats.chi2.ppf(1 - 1e-4, fits[truth].n_estimated + 1)), gain


def test_rank_equals_numpy_matrix_rank_and_flags_an_input_that_does_not_excite():
    # u alternating +-1 makes u_{n-1} = u_{n-3} = -u_{n-2}: entry 8's b columns are collinear
    rng = np.random.default_rng(7)
    u = np.where(np.arange(400) % 2 == 0, 1.0, -1.0)
    y = simulate([0.5], [0.3], u, noise=0.01 * rng.standard_normal(400))
    for signal, full in ((u, False), (rng.standard_normal(400), True)):
        fit = fit_arx(one_run(y, signal), entry=8)
        phi, _ = regressors(y, signal, 3, 3)
        assert fit.rank[0] == np.linalg.matrix_rank(phi)
        assert bool(fit.rank[0] == fit.n_estimated == 7) is full
        # the coefficients in numpy's null space of the regressors have no standard error
        # (they were given the pseudo-inverse's small finite ones); the others keep theirs
        null = np.linalg.svd(phi)[2][np.linalg.matrix_rank(phi):]
        undetermined = (null**2).sum(axis=0) > 1e-6
        assert undetermined.sum() == (0 if full else 3)
        assert np.all(np.isinf(fit.stderr[0][undetermined])) and np.all(np.isfinite(fit.stderr[0][~undetermined]))
    from pvid_jax.cli import fit_arx_summary

    summary = fit_arx_summary(one_run(y, u), entry=8)
    assert not summary.converged[0] and "rank deficient (rank 5 of 7" in summary.messages[0]


def test_the_summary_tests_of_its_errors_have_their_law_on_a_true_arx_system():
    # 200 runs of a true entry-8 system (coloured input, white equation error): pvid fit's
    # whiteness and input-independence p-values of the one-step errors must be uniform. Least
    # squares makes the errors orthogonal to the n_b input lags, so the independence test
    # takes them off its degrees of freedom (on all 20 the p-values skewed high: KS 1e-19).
    from pvid_jax.cli import fit_arx_summary

    rng = np.random.default_rng(1)
    n_runs, n = 200, 1500
    u = scipy.signal.lfilter([1.0], [1.0, -0.5], rng.standard_normal((n_runs, n)), axis=1)
    a, b = np.array([1.2, -0.5, 0.1]), np.array([0.5, 0.3, 0.2])
    y = scipy.signal.lfilter(np.r_[0.0, b], np.r_[1.0, -a], u, axis=1)
    y += scipy.signal.lfilter([1.0], np.r_[1.0, -a], rng.standard_normal((n_runs, n)), axis=1)
    runs = Runs(input=u, output=y, dt=DT, names=tuple(f"r{i}" for i in range(n_runs)), conditions=("",) * n_runs)
    summary = fit_arx_summary(runs, entry=8)
    for p in (summary.independence_p, summary.whiteness_p):
        assert scipy.stats.kstest(p, "uniform").pvalue > 1e-3
        assert abs(np.mean(p < 0.05) - 0.05) < 4.4 * np.sqrt(0.05 * 0.95 / n_runs)
