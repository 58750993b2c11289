"""Noise models (_noise) and parameter covariances (_uncertainty) against independent oracles.

References: numpy.roots (stability), a hand-written Levinson step-up, scipy.signal.lfilter
(whitening), numpy least squares and scipy.stats.linregress (Cramér-Rao of a linear
regression), Monte-Carlo scatter of seeded simulations, a direct O(M^2) evaluation of
Morelli's double sum, and the long-run variance of an AR(1) process.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.signal
import scipy.stats

from pvid_jax import _noise, _uncertainty


def levinson_step_up(k):
    """a^(m)_i = a^(m-1)_i + k_m a^(m-1)_{m-i}, a^(m)_m = k_m (textbook recursion)."""
    a = [1.0]
    for m, km in enumerate(k, start=1):
        a = [1.0] + [a[i] + km * a[m - i] for i in range(1, m)] + [km]
    return np.array(a)


# ---------------------------------------------------------------------------------------------
# step-up / step-down
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("order", [1, 2, 3, 5, 8])
def test_step_up_is_stable_for_any_z(order):
    rng = np.random.default_rng(order)
    with jax.enable_x64(True):
        # z ~ N(0, 1) already puts roots within 1e-5 of the circle; larger z puts several |k| so
        # close to 1 that the roots are within float64 resolution of it
        for scale in (0.3, 1.0):
            for z in scale * rng.standard_normal((20, order)):
                poly = np.asarray(_noise.step_up(jnp.asarray(z)))
                assert poly.shape == (order + 1,) and poly[0] == 1.0
                np.testing.assert_allclose(poly, levinson_step_up(np.tanh(z)), rtol=1e-12, atol=1e-14)
                assert np.max(np.abs(np.roots(poly))) < 1.0


def test_step_up_small_cases():
    with jax.enable_x64(True):
        np.testing.assert_array_equal(np.asarray(_noise.step_up(jnp.zeros(3))), [1.0, 0.0, 0.0, 0.0])
        k1, k2 = 0.5, -0.3
        poly = np.asarray(_noise.step_up(jnp.arctanh(jnp.array([k1, k2]))))
    np.testing.assert_allclose(poly, [1.0, k1 + k1 * k2, k2], rtol=1e-14)


@pytest.mark.parametrize("order", [1, 2, 4, 7])
def test_step_down_inverts_step_up(order):
    rng = np.random.default_rng(10 + order)
    # a stable polynomial from random roots inside the unit circle (conjugate pairs)
    n_pairs, n_real = order // 2, order % 2
    radius = rng.uniform(0.1, 0.97, n_pairs + n_real)
    angle = rng.uniform(0.0, np.pi, n_pairs)
    roots = list(radius[:n_pairs] * np.exp(1j * angle)) + list(radius[:n_pairs] * np.exp(-1j * angle))
    roots += list(radius[n_pairs:] * rng.choice([-1.0, 1.0], n_real))
    poly = np.real(np.poly(roots))
    z = _noise.step_down(poly)
    assert z.shape == (order,) and np.all(np.isfinite(z))
    with jax.enable_x64(True):
        np.testing.assert_allclose(np.asarray(_noise.step_up(jnp.asarray(z))), poly, atol=1e-12)
    z0 = rng.standard_normal(order)
    with jax.enable_x64(True):
        np.testing.assert_allclose(_noise.step_down(np.asarray(_noise.step_up(jnp.asarray(z0)))), z0, rtol=1e-9)


def test_step_down_of_ar1_and_unstable():
    np.testing.assert_allclose(_noise.step_down([1.0, -0.9]), [np.arctanh(-0.9)], rtol=1e-15)
    with pytest.raises(ValueError, match="unit circle"):
        _noise.step_down([1.0, -1.5])  # root at 1.5
    with pytest.raises(ValueError, match="unit circle"):
        _noise.step_down(np.poly([0.5, 1.0]))  # a root on the circle


# ---------------------------------------------------------------------------------------------
# whitening filter
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("spec", ["ar:1", "ar:3", "arma:2,1", "arma:1,2", "arma:3,3", "arma:0,2"])
def test_whiten_equals_lfilter(spec):
    noise = _noise.parse_noise_model(spec)
    _, p, q = noise
    rng = np.random.default_rng(p * 10 + q)
    z = 0.8 * rng.standard_normal(p + q)
    x = rng.standard_normal((300, 3))
    D = levinson_step_up(np.tanh(z[:p]))  # z_noise = [z_D..., z_C...]
    C = levinson_step_up(np.tanh(z[p:]))
    with jax.enable_x64(True):
        C_code, D_code = (np.asarray(a) for a in _noise.polynomials(noise, jnp.asarray(z)))
        out = np.asarray(_noise.whiten(noise, jnp.asarray(z), jnp.asarray(x)))
    np.testing.assert_allclose(D_code, D, rtol=1e-12)
    np.testing.assert_allclose(C_code, C, rtol=1e-12)
    np.testing.assert_allclose(out, scipy.signal.lfilter(D, C, x, axis=0), rtol=1e-10, atol=1e-12)
    assert _noise.n_noise_params(noise) == p + q


def test_whiten_recovers_the_innovations_of_an_arma_process():
    noise = ("arma", 2, 2)
    z = np.array([0.9, -0.4, 0.5, 0.2])
    D = levinson_step_up(np.tanh(z[:2]))
    C = levinson_step_up(np.tanh(z[2:]))
    innovations = np.random.default_rng(5).standard_normal((400, 1))
    coloured = scipy.signal.lfilter(C, D, innovations, axis=0)  # v = C/D e from rest
    with jax.enable_x64(True):
        out = np.asarray(_noise.whiten(noise, jnp.asarray(z), jnp.asarray(coloured)))
    np.testing.assert_allclose(out, innovations, atol=1e-11)


def test_whiten_none_is_identity():
    x = np.random.default_rng(1).standard_normal((50, 2))
    np.testing.assert_array_equal(np.asarray(_noise.whiten(("none", 0, 0), jnp.zeros(0), x)), x)


def test_whiten_float32():
    noise = ("arma", 1, 1)
    z = np.array([0.7, -0.3])
    x = np.random.default_rng(2).standard_normal((200, 2)).astype(np.float32)
    out = np.asarray(_noise.whiten(noise, jnp.asarray(z, jnp.float32), jnp.asarray(x)))
    expected = scipy.signal.lfilter(levinson_step_up(np.tanh(z[:1])), levinson_step_up(np.tanh(z[1:])), x, axis=0)
    np.testing.assert_allclose(out, expected, atol=2e-5)


# ---------------------------------------------------------------------------------------------
# parsing
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("spec, expected", [(None, ("none", 0, 0)), ("none", ("none", 0, 0)),
                                            ("ar:2", ("ar", 2, 0)), ("arma:2,1", ("arma", 2, 1)),
                                            ("arma:0,3", ("arma", 0, 3))])
def test_parse_noise_model(spec, expected):
    assert _noise.parse_noise_model(spec) == expected


@pytest.mark.parametrize("spec", ["ar", "ma:1", "ar:x", "arma:1", "arma:1,2,3", "ar:1.5", "AR:1", ""])
def test_parse_noise_model_rejects_unknown(spec):
    with pytest.raises(ValueError, match="Unknown noise_model"):
        _noise.parse_noise_model(spec)


@pytest.mark.parametrize("spec", ["ar:0", "arma:0,0", "ar:-1", "arma:-1,2"])
def test_parse_noise_model_rejects_bad_orders(spec):
    with pytest.raises(ValueError, match="orders"):
        _noise.parse_noise_model(spec)


# ---------------------------------------------------------------------------------------------
# Cramér-Rao and Morelli
# ---------------------------------------------------------------------------------------------


def regression(rng, m, *, phi_x=0.0):
    """Design [m, 3]: stationary Gaussian regressors, AR(1) with coefficient phi_x (0: white)."""
    return scipy.signal.lfilter([1.0], [1.0, -phi_x], rng.standard_normal((m + 200, 3)), axis=0)[200:]


def ols(X, y):
    theta = np.linalg.lstsq(X, y, rcond=None)[0]
    return theta, y - X @ theta


def test_cramer_rao_of_a_linear_regression():
    rng = np.random.default_rng(0)
    m = 120
    X = regression(rng, m)
    y = X @ np.array([1.0, -2.0, 0.5]) + 0.3 * rng.standard_normal(m)
    _, r = ols(X, y)
    cov, variance = _uncertainty.cramer_rao(-X, r)  # J = dr/dtheta = -X
    s2 = r @ r / (m - 3)
    assert variance == pytest.approx(s2, rel=1e-14)
    np.testing.assert_allclose(cov, s2 * np.linalg.inv(X.T @ X), rtol=1e-10, atol=1e-16)
    # extra linear parameters projected out reduce the dof
    _, variance_lin = _uncertainty.cramer_rao(-X, r, n_linear=2)
    assert variance_lin == pytest.approx(r @ r / (m - 5), rel=1e-14)
    # rows of zero weight (a run's padding in a batch) are not residuals: the same bounds
    padded_X, padded_r = np.concatenate([X, np.zeros((40, 3))]), np.concatenate([r, np.zeros(40)])
    cov_padded, variance_padded = _uncertainty.cramer_rao(-padded_X, padded_r, n_residuals=m)
    assert variance_padded == pytest.approx(s2, rel=1e-14)
    np.testing.assert_allclose(cov_padded, cov, rtol=1e-12)
    np.testing.assert_allclose(_uncertainty.morelli(-padded_X, padded_r, lags=10, n_residuals=m),
                               _uncertainty.morelli(-X, r, lags=10), rtol=1e-10)


def test_cramer_rao_equals_linregress_stderr():
    rng = np.random.default_rng(1)
    x = rng.uniform(0, 10, 60)
    y = 3.0 + 0.7 * x + rng.standard_normal(60)
    fit = scipy.stats.linregress(x, y)
    X = np.column_stack([np.ones_like(x), x])
    r = y - X @ np.array([fit.intercept, fit.slope])
    cov, _ = _uncertainty.cramer_rao(X, r)  # the sign of J does not matter
    np.testing.assert_allclose(np.sqrt(np.diag(cov)), [fit.intercept_stderr, fit.stderr], rtol=1e-10)


def monte_carlo(noise, m=400, n_rep=400, seed=0, phi_x=0.0):
    """OLS estimates over seeded replications, and the two std estimates of each."""
    rng = np.random.default_rng(seed)
    X = regression(rng, m, phi_x=phi_x)
    estimates, cr, mo = [], [], []
    for _ in range(n_rep):
        theta, r = ols(X, X @ np.array([1.0, -2.0, 0.5]) + noise(rng, m))
        estimates.append(theta)
        cr.append(np.sqrt(np.diag(_uncertainty.cramer_rao(-X, r)[0])))
        mo.append(np.sqrt(np.diag(_uncertainty.morelli(-X, r))))
    return np.std(estimates, axis=0, ddof=1), np.mean(cr, axis=0), np.mean(mo, axis=0), X


def ar1(phi, sigma):
    def draw(rng, m):
        e = sigma * rng.standard_normal(m + 200)
        return scipy.signal.lfilter([1.0], [1.0, -phi], e)[200:]  # stationary after the burn-in
    return draw


def test_white_residuals_cramer_rao_matches_monte_carlo():
    scatter, cr, mo, X = monte_carlo(lambda rng, m: 0.5 * rng.standard_normal(m))
    # std of a std from 400 replications is ~3.5 %: 12 % is over 3 sigma
    np.testing.assert_allclose(cr / scatter, 1.0, atol=0.12)
    np.testing.assert_allclose(cr, 0.5 * np.sqrt(np.diag(np.linalg.inv(X.T @ X))), rtol=0.03)
    # with white residuals Morelli's correction reduces to the Cramér-Rao bound (measured within 0.3 %)
    np.testing.assert_allclose(mo / cr, 1.0, atol=0.05)


def test_morelli_corrects_coloured_residuals():
    phi = 0.8
    scatter, cr, mo, _ = monte_carlo(ar1(phi, 0.3), seed=1, phi_x=phi)
    # AR(1) regressors and noise: Var_true / Var_CR = sum_k phi^(2|k|) = (1 + phi^2)/(1 - phi^2),
    # so CR is low by a factor ~0.47 (measured 0.41-0.55 over seeds 0-4)
    theory = np.sqrt((1 - phi**2) / (1 + phi**2))
    assert np.all(np.abs(cr / scatter - theory) < 0.12)
    # the Bartlett window (40 lags) and the OLS residuals bias Morelli a little low (measured 0.89-0.99)
    assert np.all((mo / scatter > 0.82) & (mo / scatter < 1.12))
    assert np.all(mo > 1.6 * cr)


def direct_middle(J, r, channels, lags, dof_scale):
    """Σ_i Σ_j J_iᵀ R(i - j) J_j, R(k) the channels' Bartlett-tapered biased covariance matrix
    at lag k (Morelli & Klein's multi-output form), J_i ``[channels, P]`` the rows of time i."""
    p = J.shape[1]
    length = r.size // channels
    rs, Js = r.reshape(channels, length), J.reshape(channels, length, p)
    middle = np.zeros((p, p))
    for c in range(channels):
        for d in range(channels):
            for i in range(length):
                for j in range(length):
                    k = i - j  # R_cd(k) = Σ_t r_c,t+k r_d,t / N
                    t = np.arange(max(0, -k), min(length, length - k))
                    R = rs[c, t + k] @ rs[d, t] / length * max(0.0, 1.0 - abs(k) / lags) * dof_scale
                    middle += R * np.outer(Js[c, i], Js[d, j])
    return middle


@pytest.mark.parametrize("channels, lags", [(1, 12), (2, 8), (1, 200)])
def test_morelli_equals_the_direct_double_sum(channels, lags):
    rng = np.random.default_rng(3)
    m, p = 70, 3
    J = rng.standard_normal((m, p))
    r = scipy.signal.lfilter([1.0], [1.0, -0.6], rng.standard_normal(m))
    if channels == 2:  # one noise in both channels (a closed loop's output and error): cross-correlated
        r[35:] = 0.5 * r[:35] + 0.3 * np.roll(r[:35], 2)
    inverse = np.linalg.inv(J.T @ J)
    expected = inverse @ direct_middle(J, r, channels, lags, m / (m - p)) @ inverse
    got = _uncertainty.morelli(J, r, channels=channels, lags=lags)
    np.testing.assert_allclose(got, expected, rtol=1e-10, atol=1e-14)
    if channels == 2:  # the cross terms matter here: without them (each channel alone) it differs
        alone = sum(inverse @ direct_middle(np.where(np.arange(m)[:, None] // 35 == c, J, 0.0),
                                            np.where(np.arange(m) // 35 == c, r, 0.0), 2, lags, m / (m - p))
                    @ inverse for c in range(2))
        assert np.max(np.abs(got - alone)) > 0.05 * np.max(np.abs(got))


def test_default_lags_and_correlation():
    assert _uncertainty.default_lags(10000) == 200  # 2 sqrt(N)
    assert _uncertainty.default_lags(4) == 10  # floor of 10
    corr = _uncertainty.correlation([[4.0, 2.0], [2.0, 9.0]])
    np.testing.assert_allclose(corr, [[1.0, 1.0 / 3.0], [1.0 / 3.0, 1.0]], rtol=1e-15)
    with np.errstate(invalid="ignore"):
        bad = _uncertainty.correlation([[0.0, 0.0], [0.0, 1.0]])
    assert np.isnan(bad[0, 0]) and bad[1, 1] == 1.0
    # a variance of 0 with a covariance beside it gave ±inf; an infinite variance, 0
    for covariance in ([[0.0, 1e-30], [1e-30, 1.0]], [[np.inf, np.nan], [np.nan, 1.0]]):
        undefined = _uncertainty.correlation(covariance)
        assert np.isnan(undefined[0]).all() and np.isnan(undefined[:, 0]).all() and undefined[1, 1] == 1.0


def test_ljung_box_has_its_chi2_law_on_white_noise_and_rejects_ar1():
    # The invariant: under whiteness Q ~ chi2(lags - fitted), so p-values are uniform. 4000
    # Gaussian series of 1000 samples: the share below 0.05 within 4.4 binomial s.d. of 0.05,
    # and a Kolmogorov-Smirnov test of uniformity not rejected; an AR(1) series (pole 0.3),
    # whose lag-1 correlation is 0.3, rejected beyond doubt. The fitted dof: residuals of an
    # AR(1) fitted by least squares against chi2(lags - 1).
    rng = np.random.default_rng(5)
    white = rng.standard_normal((4000, 1000))
    p = np.array([_uncertainty.ljung_box(x, lags=20) for x in white])
    assert abs(np.mean(p < 0.05) - 0.05) < 4.4 * np.sqrt(0.05 * 0.95 / p.size)
    assert scipy.stats.kstest(p, "uniform").pvalue > 1e-3
    coloured = scipy.signal.lfilter([1.0], [1.0, -0.3], white[:20], axis=1)
    assert all(_uncertainty.ljung_box(x, lags=20) < 1e-6 for x in coloured)
    fitted = []
    for x in scipy.signal.lfilter([1.0], [1.0, -0.5], white[:2000], axis=1):
        a = np.dot(x[1:], x[:-1]) / np.dot(x[:-1], x[:-1])
        fitted.append(_uncertainty.ljung_box(x[1:] - a * x[:-1], lags=20, fitted=1))
    assert abs(np.mean(np.array(fitted) < 0.05) - 0.05) < 4.4 * np.sqrt(0.05 * 0.95 / len(fitted))
    assert np.isnan(_uncertainty.ljung_box(np.ones(100), lags=20))  # no variance: no test
    assert np.isnan(_uncertainty.ljung_box(white[0, :20], lags=20))  # too short
    # a noise model of 20 parameters left the 20-lag test no degrees of freedom (NaN): the lags double
    assert [_uncertainty.whiteness_lags(k) for k in (0, 2, 10, 20)] == [20, 20, 20, 40]
    x = white[0] - white[0].mean()
    rho = np.array([x[:-k] @ x[k:] for k in range(1, 41)]) / (x @ x)
    q = x.size * (x.size + 2) * np.sum(rho**2 / (x.size - np.arange(1, 41)))
    assert _uncertainty.ljung_box(white[0], lags=40, fitted=20) == pytest.approx(scipy.stats.chi2.sf(q, 20), rel=1e-9)


def test_input_independence_has_its_chi2_law_and_rejects_an_input_left_in_the_errors():
    # Under the null (white errors independent of a coloured input) Q ~ chi2(lags): 2000 pairs
    # of 1000 samples, the share below 0.05 within 4.4 binomial s.d. and KS not rejected. The
    # statistic against its textbook form N r'R^-1 r / s^2 (Söderström & Stoica §11.4) built by
    # hand; errors holding u_{t-3} at half their sd (a fifth of their variance) rejected beyond doubt.
    rng = np.random.default_rng(7)
    n, lags = 1000, 20
    used = np.arange(n) >= 5
    inputs = scipy.signal.lfilter([1.0], [1.0, -0.8], rng.standard_normal((2000, n)), axis=1)
    errors = rng.standard_normal((2000, n))
    p = np.array([_uncertainty.input_independence(e, u, used, lags=lags) for e, u in zip(errors, inputs)])
    assert abs(np.mean(p < 0.05) - 0.05) < 4.4 * np.sqrt(0.05 * 0.95 / p.size)
    assert scipy.stats.kstest(p, "uniform").pvalue > 1e-3
    e, u = errors[0], inputs[0]
    rows = np.arange(lags, n)
    phi = np.stack([u[rows - k] - u[rows - k].mean() for k in range(1, lags + 1)], axis=1)
    x = e[rows] - e[rows].mean()
    r, R, s2 = phi.T @ x / rows.size, phi.T @ phi / rows.size, x @ x / rows.size
    q = rows.size * r @ np.linalg.solve(R, r) / s2
    assert _uncertainty.input_independence(e, u, used, lags=lags) == pytest.approx(scipy.stats.chi2.sf(q, lags),
                                                                                      rel=1e-9)
    leaky = errors[:20] + 0.5 * np.roll(inputs[:20], 3, axis=1) / inputs[:20].std()
    assert all(_uncertainty.input_independence(e, u, used, lags=lags) < 1e-6 for e, u in zip(leaky, inputs[:20]))
    assert np.isnan(_uncertainty.input_independence(e[:30], u[:30], used[:30], lags=lags))  # too short
    # an input of 5 sines spans 10 of the 20 lags: chi2 on that rank (on 20 dof p was skewed high)
    t = np.arange(n)
    sines = [np.sin(np.outer(t, [0.05, 0.2, 0.45, 0.9, 1.7]) + rng.uniform(0, 6.3, 5)).sum(axis=1) for _ in range(1000)]
    p = np.array([_uncertainty.input_independence(e, u, used, lags=lags) for e, u in zip(errors, sines)])
    assert scipy.stats.kstest(p, "uniform").pvalue > 1e-3


# ---------------------------------------------------------------------------------------------
# information criteria of fit_oe (known truth of a simulation)
# ---------------------------------------------------------------------------------------------


def test_log_likelihood_and_bic_against_the_simulated_noise():
    # y = wc/s e^{-tau s} u + v, four runs with white v and four with AR(1) v (pole 0.8), its
    # innovations e ~ N(0, 0.05²) known. At the fit with the true noise structure the
    # maximised log-likelihood is at least the truth's, log N(e; 0, 0.05²) over the fitted
    # samples, and above it by half a chi-square on the n_estimated parameters (< 10: its
    # 99.9 % quantile for 5 is 10.3). BIC picks the true noise structure on every run.
    # Measured: log-likelihood above the truth's by 0.4-2.0 (white, no noise model) and
    # 0.4-3.8 (AR(1), "ar:1"); BIC margins 6.0-6.4 (white) and 439-573 (AR(1)).
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from analytic import DT, crossover_runs

    from pvid_jax import fit_oe
    from pvid_jax.runs import stack_runs

    seeds, sigma = [1, 2, 3, 4], 0.05
    clean = crossover_runs(2.0, 0.2, seeds=seeds)
    signals, innovations = [], []
    for pole in (0.0, 0.8):
        for i, seed in enumerate(seeds):
            e = sigma * np.random.default_rng(100 + seed).standard_normal(clean.n_samples)
            signals.append({"input": clean.input[i], "output": clean.output[i] + scipy.signal.lfilter([1.0], [1.0, -pole], e)})
            innovations.append(e)
    runs = stack_runs(signals, dt=DT, names=[f"r{k}" for k in range(8)], conditions=["a"] * 8)
    plain = fit_oe(runs, model="crossover", starts=2, noise_model=None)
    ar1 = fit_oe(runs, model="crossover", starts=2, noise_model="ar:1")
    assert (plain.n_estimated, ar1.n_estimated) == (4, 5)  # wc, tau, x0, bias (+ the AR pole)
    white, coloured = slice(0, 4), slice(4, 8)
    used = slice(plain.settings["burn_in_samples"], runs.n_samples - 2)  # the cubic hold reads 2 ahead
    truth = scipy.stats.norm.logpdf(np.array(innovations)[:, used], scale=sigma).sum(axis=1)
    above = np.r_[plain.log_likelihood[white], ar1.log_likelihood[coloured]] - truth
    assert np.all((above >= 0) & (above < 10)), above
    assert np.all(plain.bic[white] < ar1.bic[white]), (plain.bic, ar1.bic)
    assert np.all(ar1.bic[coloured] < plain.bic[coloured] - 100), (plain.bic, ar1.bic)
    np.testing.assert_allclose(plain.aic - plain.bic, 4 * (2 - np.log(used.stop - used.start)))
