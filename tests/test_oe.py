"""The continuous-delay output-error estimator against simulation truth: accuracy, holds,
solvers, starts and flags (the solver's mechanics are in test_oe_solver.py)."""

import re

import numpy as np
import pytest
import scipy.signal
from analytic import DT, crossover_runs

from pvid_jax import synthetic
from pvid_jax.runs import DataError, Runs
from pvid_jax.models import get_model
from pvid_jax.oe import _pade_phase_error_deg, _physical_batch, fit_oe


def test_transform_jacobian_of_the_standard_errors_against_finite_differences():
    # d(physical)/dz, through which the covariance of z becomes that of the parameters, is not
    # diagonal for a sampled model (wn and zeta share z); central differences of to_physical
    import jax

    model = get_model("precision-k/s").sampled_at(DT)
    z = np.array([[0.7, -1.2, 0.1, -2.6, 0.7, 1.2], [0.3, 0.4, -0.5, 3.3, -4.0, -2.0]])
    with jax.enable_x64(True):
        jacobian = np.asarray(_physical_batch(z, model=model, noise=("none", 0, 0))[1])

    def physical(v):
        with jax.enable_x64(True):
            values = model.to_physical(v)
            return np.array([float(values[n]) for n in model.param_names])

    h = 1e-6
    for i in range(len(z)):
        fd = np.stack([(physical(z[i] + h * e) - physical(z[i] - h * e)) / (2 * h) for e in np.eye(6)], axis=1)
        np.testing.assert_allclose(jacobian[i], fd, rtol=1e-6, atol=1e-7)
    assert abs(jacobian[0][3, 4]) > 1e-3  # wn depends on z_zeta


def test_seed_loop_noise_free_crossover_nm():
    # Issue 3 target 1 (measured: tau +0.17 ms, K -1e-4 %, wn -0.01 %, zeta -0.4 %, wc +0.005 %).
    runs = synthetic.seed_loop()
    fit = fit_oe(runs, model="crossover-nm", starts=2)
    truth = runs.truth[0]
    assert fit.converged[0]
    assert abs(fit.tau[0] - 0.15) < 2e-3
    assert fit.params["K"][0] == pytest.approx(2.0, rel=5e-3)
    assert fit.params["wn"][0] == pytest.approx(10.0, rel=2e-2)
    assert fit.params["zeta"][0] == pytest.approx(0.2, rel=2e-2)
    assert fit.crossover()["wc"][0] == pytest.approx(truth["wc"], rel=3e-3)
    # the simulated output reproduces the fine-grid simulation's samples (measured: 5e-5 of the peak)
    fitted = slice(fit.settings["burn_in_samples"], -2)  # the cubic hold's look-ahead ends 2 samples early
    assert fit.simulated.shape == (1, 1, runs.n_samples)
    error = fit.simulated[0, 0, fitted] - runs.output[0, fitted]
    assert np.max(np.abs(error)) < 5e-4 * np.max(np.abs(runs.output[0]))


@pytest.mark.parametrize("delay, expected_tau", [("zoh", 0.15 - synthetic.DT / 2), ("foh", 0.15), ("pade:6", 0.15)])
def test_seed_loop_noise_free_other_holds(delay, expected_tau):
    # The zoh hold delays the input by half a sample on average, so its fitted delay is the
    # truth less T/2 (the seed's hold bias); foh and a Pade-6 delay (cubic input) recover it.
    # Measured: zoh 0.10942 s (0.15 - T/2 = 0.10833), foh 0.15216, pade:6 0.15019; crossover
    # +0.05, +0.19, +0.004 %.
    runs = synthetic.seed_loop()
    fit = fit_oe(runs, model="crossover-nm", starts=2, delay=delay)
    assert fit.converged[0]
    assert abs(fit.tau[0] - expected_tau) < 3e-3
    assert fit.crossover()["wc"][0] == pytest.approx(runs.truth[0]["wc"], rel=3e-3)


@pytest.mark.parametrize("solver", ["gauss-newton", "dogleg", "lbfgs"])
def test_seed_loop_noise_free_optimistix_solvers(solver):
    # optimistix's Gauss-Newton and dogleg from the same starts. The ARMA(1,1) noise model
    # starts white (c = d = 0), where its two columns of the Jacobian are collinear, so these
    # solvers need a least-squares (SVD) linear solve; with QR both stopped "singular" at step 2.
    # Measured: tau 0.15017 s (Gauss-Newton), 0.15019 s (dogleg), crossover within 0.004 %.
    # L-BFGS minimises the sum of squares instead (its gradient through the custom JVP's
    # transpose): tau 0.15027 s, crossover +0.005 %, 64 steps. Dogleg and L-BFGS fit plain
    # output error here (tau 0.15017 s both; their programs compile in 2/3 of the time).
    runs = synthetic.seed_loop()
    noise = {} if solver == "gauss-newton" else {"noise_model": None}
    fit = fit_oe(runs, model="crossover-nm", starts=2, solver=solver, **noise)
    assert fit.converged[0]
    assert abs(fit.tau[0] - 0.15) < 2e-3
    assert fit.crossover()["wc"][0] == pytest.approx(runs.truth[0]["wc"], rel=3e-3)


def test_gauss_newton_stationarity_tells_a_minimum_from_a_slope():
    # What counts an optimistix solve cut off at max_steps as converged. Reference: NumPy's
    # least squares; at its solution the residual is orthogonal to J (no step lowers the cost),
    # off it by d the best step lowers the cost by |J d|².
    import jax
    import jax.numpy as jnp

    from pvid_jax import oe

    rng = np.random.default_rng(0)
    J = rng.standard_normal((200, 4))
    J[:, 3] = J[:, 2]  # rank-deficient, as the white noise model's start makes it
    y = rng.standard_normal(200)
    x = np.linalg.lstsq(J, y, rcond=None)[0]
    d = np.r_[1e-2, 0.0, 0.0, 0.0]
    with jax.enable_x64(True):
        at_minimum = oe._gauss_newton_stationary(jnp.asarray(y - J @ x), jnp.asarray(J), 1e-6)
        ratio = np.sum((J @ d) ** 2) / np.sum((y - J @ (x + d)) ** 2)
        on_slope = [bool(oe._gauss_newton_stationary(jnp.asarray(y - J @ (x + d)), jnp.asarray(J), f))
                    for f in (0.5 * ratio, 2.0 * ratio)]
    assert bool(at_minimum) and on_slope == [False, True]


@pytest.mark.parametrize("closed_loop", [False, True])
def test_seed_loop_pilot_output_with_a_known_plant(closed_loop):
    # The seed's pilot alone, Yp = K e^{-tau s}/(s²/wn² + 2 zeta s/wn + 1), fitted from the
    # error to the stick with Yc = 1/s given; closed_loop=True simulates the loop from the
    # forcing and fits both the stick and the error (two channels). Truth: K 2, tau 0.15 s,
    # wn 10 rad/s, zeta 0.2. Measured: tau 0.1503 s, wn 10.001 (10.004), zeta 0.1990 (0.1992).
    from pvid_jax.models import rational_model

    runs = synthetic.seed_loop(output="pilot")
    fit = fit_oe(runs, model=rational_model(0, 2), plant=((1.0,), (1.0, 0.0)), closed_loop=closed_loop, starts=2)
    assert fit.converged[0]
    assert abs(fit.tau[0] - 0.15) < 2e-3
    assert fit.params["K"][0] == pytest.approx(2.0, rel=5e-3)
    assert fit.params["wn1"][0] == pytest.approx(10.0, rel=2e-2)
    assert fit.params["zeta1"][0] == pytest.approx(0.2, rel=2e-2)
    assert fit.crossover()["wc"][0] == pytest.approx(runs.truth[0]["wc"], rel=3e-3)  # of Yp·Yc
    # the simulated channels against the noise-free samples: the stick, and in closed loop the
    # error (measured rms: 5.4e-4, and 3.6e-4 and 1.2e-4 in closed loop, of the measurements' rms)
    measured = (runs.output[0], runs.input[0])[: 2 if closed_loop else 1]
    fitted = slice(fit.settings["burn_in_samples"], -2)  # the cubic hold's look-ahead ends 2 samples early
    assert fit.simulated.shape == (1, len(measured), runs.n_samples)
    for simulated, channel in zip(fit.simulated[0], measured):
        error = simulated[fitted] - channel[fitted]
        assert np.sqrt(np.mean(error**2)) < 2e-3 * np.sqrt(np.mean(channel[fitted] ** 2))
    # fit.bode against scipy: the values of Yp·Yc, and the covariance propagated through
    # central differences of scipy's log response
    omega = np.geomspace(0.1, 30.0, 12)
    bode = fit.bode(omega)

    def log_loop(theta):
        p = dict(zip(fit.model.param_names, theta))
        _, h = scipy.signal.freqs([p["K"] * p["wn1"] ** 2], np.polymul([1, 2 * p["zeta1"] * p["wn1"], p["wn1"] ** 2], [1, 0]),
                                  omega)
        return np.log(h * np.exp(-1j * omega * p["tau"]))

    theta = np.array([fit.params[n][0] for n in fit.model.param_names])
    reference = log_loop(theta)
    np.testing.assert_allclose(bode["magnitude_db"][0], 20 * np.log10(np.e) * reference.real, rtol=0, atol=1e-9)
    np.testing.assert_allclose(bode["phase_deg"][0], np.degrees(np.unwrap(reference.imag)), rtol=0, atol=1e-9)
    assert -92 < bode["phase_deg"][0, 0] < -90  # continuous from the integrator's -90 deg (-91.1 at 0.1 rad/s)
    steps = 1e-6 * np.abs(theta)
    jacobian = np.stack([(log_loop(theta + h) - log_loop(theta - h)) / (2 * h[j])
                         for j, h in enumerate(np.diag(steps))], axis=-1)
    cov = fit.covariance[0]
    for key, part, scale in (("magnitude_db", np.real, 20 * np.log10(np.e)), ("phase_deg", np.imag, 180 / np.pi)):
        expected = scale * np.sqrt(np.einsum("fa,ab,fb->f", part(jacobian), cov, part(jacobian)))
        np.testing.assert_allclose(bode[f"{key}_stderr"][0], expected, rtol=1e-5)


def test_clean_campaign_precision_k_s():
    # The campaign without remnant and gusts (truth from the fine-grid simulation). Runs 33,
    # 35, 38 and 42 once ended at the step limit: the frequency-domain start fit had run the
    # large-delay starts to wn ~ 1e100 and the ARX starts into poor minima. Measured on all 43
    # runs: crossover error median 0.001 %, every run converged; tau 0.8-1.8 ms low on these six.
    runs = synthetic.campaign(remnant=False, gusts=False).select([0, 1, 33, 35, 38, 42])
    fit = fit_oe(runs, model="precision-k/s", noise_model=None)
    truth = runs.truth
    assert fit.converged.all()
    np.testing.assert_allclose(fit.crossover()["wc"], [t["wc"] for t in truth], rtol=1e-4)
    np.testing.assert_allclose(fit.tau, [t["tau"] for t in truth], atol=2e-3)  # issue 3 target 1's bound


def test_fractional_delay_recovered_and_batch_equals_single():
    runs = crossover_runs(2.0, 0.2083, seeds=[1, 2, 3])
    batch = fit_oe(runs, model="crossover", starts=2)
    np.testing.assert_allclose(batch.params["wc"], 2.0, rtol=1e-4)
    np.testing.assert_allclose(batch.tau, 0.2083, atol=1e-4)  # 2.5 samples: not a whole number
    assert np.all(batch.converged)
    alone = fit_oe(runs.select([1]), model="crossover", starts=2)
    np.testing.assert_allclose(alone.tau[0], batch.tau[1], rtol=1e-9)
    np.testing.assert_allclose(alone.params["wc"][0], batch.params["wc"][1], rtol=1e-9)


def test_the_simulated_output_fits_its_initial_state_and_bias_to_the_output():
    # A random walk on y: the ARMA(1,1) noise model nearly integrates (d -> -1), where a constant
    # offset costs the whitened errors almost nothing and the estimator's bias is barely fixed.
    # fit.simulated takes the initial state and bias that fit y in simulation (least squares),
    # so its errors over the fitted samples have mean 0 (the bias column) and R² >= VAF.
    # Before, from the estimator's: mean errors +0.06 and -2.9, R² 0.30 against VAF 0.97.
    runs = crossover_runs(2.0, 0.2, seeds=[1, 2])
    walk = np.cumsum(np.random.default_rng(5).normal(scale=0.05, size=runs.output.shape), axis=1)
    runs = Runs(input=runs.input, output=runs.output + walk, dt=runs.dt, names=runs.names, conditions=runs.conditions)
    fit = fit_oe(runs, model="crossover", starts=2)
    assert np.all(fit.noise_D[:, 1] < -0.95)  # the noise model nearly integrates
    fitted = slice(fit.settings["burn_in_samples"], -2)  # burn-in and the cubic hold's look-ahead
    errors = runs.output[:, fitted] - fit.simulated[:, 0, fitted]
    np.testing.assert_allclose(errors.mean(axis=1), 0.0, atol=1e-6 * runs.output.std())
    assert np.all(fit.r2 >= fit.vaf - 1e-9) and np.all(fit.vaf > 0.95)
    assert np.all(np.isnan(fit.simulated[:, :, : fit.settings["burn_in_samples"]]))  # not fitted
    assert np.all(np.isnan(fit.simulated[:, :, -2:]))  # nor the samples the hold reads ahead of
    # VAF and R² recomputed from y and every sample simulated holds (they read 2 samples fewer)
    for i in range(runs.n_runs):
        held = ~np.isnan(fit.simulated[i, 0])
        error = runs.output[i, held] - fit.simulated[i, 0, held]
        assert fit.vaf[i] == pytest.approx(1 - np.var(error) / np.var(runs.output[i, held]), rel=1e-12)
        assert fit.r2[i] == pytest.approx(1 - np.sum(error**2) / np.sum(runs.output[i, held] ** 2), rel=1e-12)


def test_delay_identifiability_flag():
    # A 2.5-sample delay is identified; a zero delay (the truth here) is driven to the bound and flagged.
    runs = crossover_runs(2.0, 0.2083, seeds=[4, 5])
    assert np.all(fit_oe(runs, model="crossover", starts=2).delay_identifiable)
    zero = crossover_runs(2.0, 0.0, seeds=[4, 5])
    fit = fit_oe(zero, model="crossover", starts=2)
    np.testing.assert_allclose(fit.tau, 0.0, atol=DT / 10)
    assert not np.any(fit.delay_identifiable)


def test_a_delay_pinned_at_zero_keeps_its_standard_error():
    # tau -> 0 (the truth here) underflows the softplus transform: dtau/dz ~ 1e-20, so the z
    # column of the Jacobian vanished and the pseudo-inverse gave tau a standard error of exactly
    # 0. The reference: Gauss-Newton in (wc, tau, constant) on the analytic output wc/s e^{-tau s} u
    # at the fitted values, its derivatives written by hand
    from pvid_jax.runs import stack_runs

    seeds = [4, 5, 6, 7]
    clean = crossover_runs(2.0, 0.0, seeds=seeds)
    rng = np.random.default_rng(0)
    n = clean.n_samples
    runs = stack_runs([{"input": clean.input[i], "output": clean.output[i] + 0.3 * rng.standard_normal(n)}
                       for i in range(len(seeds))], dt=DT, names=[str(s) for s in seeds], conditions=["a"] * 4)
    fit = fit_oe(runs, model="crossover", starts=2, noise_model=None)
    assert fit.tau[0] < 1e-15 and np.all(fit.tau < DT / 10)  # run 0 pinned, the others near 0
    t = np.arange(n) * DT
    used = (np.arange(n) >= fit.settings["burn_in_samples"]) & (np.arange(n) < n - 2)  # the cubic hold's look-ahead
    omega = np.array([0.3, 0.8, 1.7, 3.1, 5.3])
    for i, seed in enumerate(seeds):
        draw = np.random.default_rng(seed)
        amplitude, phase = draw.uniform(0.5, 1.0, omega.size), draw.uniform(0, 2 * np.pi, omega.size)
        wc, tau = fit.params["wc"][i], fit.tau[i]
        angle = omega[:, None] * (t - tau) + phase[:, None]
        shape = np.sum((-amplitude / omega)[:, None] * np.cos(angle), axis=0)
        J = np.column_stack([shape, -wc * np.sum(amplitude[:, None] * np.sin(angle), axis=0), np.ones(n)])[used]
        y = runs.output[i, used] - wc * shape[used]
        residual = y - np.mean(y)
        s2 = residual @ residual / (used.sum() - 4)
        reference = np.sqrt(np.diag(s2 * np.linalg.inv(J.T @ J)))[:2]
        np.testing.assert_allclose([fit.stderr_cramer_rao["wc"][i], fit.stderr_cramer_rao["tau"][i]], reference,
                                   rtol=1e-3)
    assert np.all(np.isfinite(fit.correlation)) and not np.any(fit.delay_identifiable)  # tau < dt/10


def test_a_parameter_at_its_transforms_limit_is_bounded_over_itself():
    # theta_1 pinned (dtheta/dz 1e-30: its z column vanished, and the pseudo-inverse gave it
    # variance 0): its column is taken over theta, so the covariance is that of the Jacobian
    # over theta; theta_2's transform underflowed (dtheta/dz 0): nothing to recover, so it is
    # undetermined and the covariance is conditional on it (the inverse over the others)
    from pvid_jax.oe import _physical_covariances

    def covariances(*args, **kwargs):  # from the factors F, F·Fᵀ
        cr, mo, undetermined = _physical_covariances(*args, **kwargs)
        return cr @ cr.T, mo @ mo.T, undetermined

    rng = np.random.default_rng(2)
    J_theta = rng.standard_normal((200, 3))
    residual = rng.standard_normal(200)
    s2 = residual @ residual / (200 - 3)
    T = np.diag([2.0, 1e-30, 0.0])
    cr, mo, undetermined = covariances(J_theta @ T, residual, T, channels=1, n_linear=0, n_residuals=200)
    kept = J_theta[:, :2]
    np.testing.assert_allclose(cr[:2, :2], s2 * np.linalg.inv(kept.T @ kept), rtol=1e-10)
    assert np.all(cr[2] == 0) and np.all(mo[2] == 0) and undetermined.tolist() == [False, False, True]
    # a column just large enough that a valley-sized test would leave it, yet undetermined by
    # the eigenvalue cutoff (correlated columns): a review found it reported inf, variance 1e-34
    J_theta[:, 1] += 0.9 * J_theta[:, 0]
    exact = s2 * np.linalg.inv(J_theta.T @ J_theta)
    for pinned in (6.3e-8, 1e-12):
        T = np.diag([2.0, pinned, 0.5])
        cr, _, undetermined = covariances(J_theta @ T, residual, T, channels=1, n_linear=0,
                                                    n_residuals=200)
        np.testing.assert_allclose(cr, exact, rtol=1e-9)
        assert not undetermined.any()
    # a (wn, zeta)-like pair with a regular block: T Cov_z T^T, the covariance over theta
    T = np.array([[2.0, 0.0, 0.0], [0.0, 0.5, 0.3], [0.0, -0.2, 0.7]])
    cr, _, undetermined = covariances(J_theta @ T, residual, T, pairs=[(1, 2)], channels=1, n_linear=0,
                                                n_residuals=200)
    np.testing.assert_allclose(cr, s2 * np.linalg.inv(J_theta.T @ J_theta), rtol=1e-10)
    assert not undetermined.any()


@pytest.mark.parametrize("order", [2, 6])
def test_pade_phase_error_is_the_continuous_phase_of_python_controls_pade(order):
    # The check that a closed-loop delay is still a delay: the unwrapped phase of python-control's
    # Pade approximant of e^{-s} on a fine grid of s = jx, against -x. For large x the phase
    # saturates at -order·180 deg.
    control = pytest.importorskip("control")
    num, den = control.pade(1.0, order)
    x = np.linspace(0.0, 60.0, 600_001)
    phase = np.unwrap(np.angle(np.polyval(num, 1j * x) / np.polyval(den, 1j * x)))
    reference = np.degrees(np.abs(phase + x))
    at = np.array([0.5, 2.0, 7.7, 20.0, 60.0])
    np.testing.assert_allclose(_pade_phase_error_deg(order, at), np.interp(at, x, reference), rtol=1e-6, atol=1e-9)
    far = 1e4  # the phase there is within 1 deg of -order·180
    assert _pade_phase_error_deg(order, far) == pytest.approx(np.degrees(far) - order * 180.0, abs=1.0)


def test_dict_start_without_tau_takes_the_start_delays():
    # A physical start for every parameter but tau (the start delays then supply it); before,
    # leaving tau out raised KeyError. Truth: K 2, wn 10, zeta 0.2, tau 0.15 s.
    runs = synthetic.seed_loop()
    fit = fit_oe(runs, model="crossover-nm", starts=2, init={"K": 1.9, "wn": 9.0, "zeta": 0.3})
    assert fit.converged[0]
    assert abs(fit.tau[0] - 0.15) < 2e-3
    assert fit.params["wn"][0] == pytest.approx(10.0, rel=2e-2)
    # tau as [runs] of one run, as the docstring allows (a bare TypeError from float() before)
    fit = fit_oe(runs, model="crossover-nm", starts=2, init={"K": [1.9], "wn": 9.0, "zeta": 0.3, "tau": [0.14]})
    assert np.all(fit.start_delays == 0.14) and fit.converged[0] and abs(fit.tau[0] - 0.15) < 2e-3


@pytest.mark.parametrize("init, message", [
    ({"K": 1.0, "wn": 6.0}, r"missing \['zeta'\]"),
    ({"K": 1.0, "wn": 6.0, "zeta": 0.5, "Kp": 3.0}, r"not parameters of the model \['Kp'\]"),
    ({"K": [1.0, 2.0, 3.0], "wn": 6.0, "zeta": 0.5}, r"init\['K'\] has 3 values.*one per run \(2\)"),
    ({"K": -1.0, "wn": 6.0, "zeta": 0.5}, r"K must be > 0"),
])
def test_dict_start_errors_name_the_parameter(init, message):
    runs = synthetic.seed_loop(n_runs=2)
    with pytest.raises(ValueError, match=message):
        fit_oe(runs, model="crossover-nm", init=init)


def test_a_dict_start_for_a_model_without_a_delay_is_not_told_of_start_delays():
    from pvid_jax.models import rational_model

    with pytest.raises(ValueError, match=r"\(it has no delay\); .*not parameters of the model \['tau'\]"):
        fit_oe(synthetic.seed_loop(), model=rational_model(0, 0, integrator=True, delay=False),
               init={"K": 2.0, "tau": 0.1})


@pytest.mark.parametrize("burn_in, flagged", [(0.5, True), (1.5, False)])
def test_a_delay_longer_than_the_burn_in_is_flagged(burn_in, flagged):
    # A true delay of 1.0 s: with a 0.5 s burn-in the first fitted samples respond to input from
    # before the record, which the simulation can only take as the first sample held.
    runs = crossover_runs(2.0, 1.0, seeds=[1])
    fit = fit_oe(runs, model="crossover", starts=2, delay_range=(0.3, 1.2), burn_in=burn_in)
    assert bool(fit.converged[0]) is (not flagged)
    assert (fit.result[0] == "delay_beyond_burn_in") is flagged
    if not flagged:
        assert fit.tau[0] == pytest.approx(1.0, abs=1e-3)


def test_crossover_of_a_start_that_ran_off_is_nan_without_a_warning():
    # Row 1 is a lane of a closed-loop fit that ran off (independent campaign, noise 1.0): its
    # Newton refinement overflows. The Pade range check evaluates such lanes: NaN, and no
    # floating-point warning. Row 0 against scipy's brentq on |L(jw)| = 1.
    import warnings

    from scipy.optimize import brentq

    from pvid_jax.oe import _crossover_values

    sane = {"Kp": 6.0, "TL": 0.5, "TI": 1.2, "wn": 12.0, "zeta": 0.3, "tau": 0.17}
    ran_off = {"Kp": 5.05e-14, "TL": 4.91e10, "TI": 7.67e-5, "wn": 37.699, "zeta": 1.06e-123, "tau": 8.18}
    params = {name: np.array([sane[name], ran_off[name]]) for name in sane}
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        values = _crossover_values(get_model("precision-k/s"), params, None)
    p = sane
    loop = lambda w: (p["Kp"] * (p["TL"] * 1j * w + 1) / (p["TI"] * 1j * w + 1) * p["wn"] ** 2
                      / ((1j * w) ** 2 + 2 * p["zeta"] * p["wn"] * 1j * w + p["wn"] ** 2) / (1j * w))
    wc = brentq(lambda w: abs(loop(w)) - 1.0, 0.5, 20.0, xtol=1e-14)
    assert values["wc"][0] == pytest.approx(wc, rel=1e-9)
    assert values["phase_margin_deg"][0] == pytest.approx(180.0 + np.degrees(np.angle(loop(wc)) - wc * p["tau"]),
                                                          rel=1e-9)
    assert np.isnan(values["wc"][1]) and np.isnan(values["phase_margin_deg"][1])


def test_a_static_gain_with_a_delay_fits():
    # Table 1 entry 1 with a delay, K e^{-tau s}, has no dynamics: its placeholder state's
    # free-response column is zero, and the column scaling made it 0/0, so every start cost
    # inf and the fit stopped after 0 steps. Truth: y = 1.7 u(t - 0.13), written analytically.
    t = np.arange(400) * DT
    omega, phase = np.array([0.4, 1.1, 2.3, 4.7]), np.array([0.3, 2.0, 4.1, 1.0])
    u = np.sin(np.outer(t, omega) + phase).sum(axis=1)
    y = 1.7 * np.sin(np.outer(t - 0.13, omega) + phase).sum(axis=1)
    runs = Runs(input=u[None], output=y[None], dt=DT, names=("gain",), conditions=("",))
    fit = fit_oe(runs, model="table1:1", starts=2, noise_model=None)
    assert fit.converged[0]
    assert fit.params["K"][0] == pytest.approx(1.7, rel=1e-3)
    assert abs(fit.tau[0] - 0.13) < 1e-3


def test_a_pade_delay_on_a_model_without_one_is_the_model_itself():
    # delay="pade:N" on a delay-free model built a Padé block of tau = 0 (0/0): NaN matrices.
    # Without a delay there is nothing to approximate, so the system is the model's own.
    from pvid_jax.models import rational_model
    from pvid_jax.oe import _Config, _continuous

    model = rational_model(0, 1, delay=False)
    z = np.log(np.array([1.5, 3.0]))
    config = lambda pade: _Config(model=model, hold="cubic", pade_order=pade, noise=("none", 0, 0), closed_loop=False,
                                  forcing_enters="error", plant=None, loop_pade_order=6, dt=DT, ridge=1e-9)
    for plain, approximated in zip(_continuous(z, config(0)), _continuous(z, config(3))):
        np.testing.assert_array_equal(np.asarray(approximated), np.asarray(plain))


def test_a_propagated_error_keeps_its_digits_along_a_flat_valley():
    # A review's fit with Kp = 1.7e-55, TL = 6.3e54 (their product what the data fix): g'Cg
    # summed to -1.45 over terms of 1e10 and, clipped, read 0. Propagated through the
    # covariance's factor, |F'g|, it is exact. Here J's singular values are 1 and 1e-7 (the
    # information's condition 1e14, inside the pseudo-inverse's cutoff) and g is the
    # well-determined direction, whose variance is s² exactly; g'Cg is 0.3 % off.
    from pvid_jax import _uncertainty
    from pvid_jax.oe import _delta_stderr, _parameter_stderr

    rng = np.random.default_rng(0)
    basis, _ = np.linalg.qr(rng.standard_normal((400, 2)))
    rotation = np.array([[np.cos(0.7), -np.sin(0.7)], [np.sin(0.7), np.cos(0.7)]])
    J = basis @ np.diag([1.0, 1e-7]) @ rotation.T
    r = rng.standard_normal(400)
    factor, variance = _uncertainty.cramer_rao_factor(J, r)
    np.testing.assert_allclose(variance, r @ r / 398, rtol=1e-14)
    g = np.stack([rotation[:, 0], np.zeros(2)])
    np.testing.assert_allclose(_delta_stderr(g, np.stack([factor, factor])), [np.sqrt(variance), 0.0], rtol=1e-12)
    # a parameter's error is its row's norm: the valley's 1e7 times the other's, inf where undetermined
    sd = _parameter_stderr(np.stack([factor, np.full((2, 2), np.nan)]), np.array([[False, True], [False, False]]))
    expected = np.sqrt(variance * (np.cos(0.7) ** 2 + np.sin(0.7) ** 2 * 1e14))
    np.testing.assert_allclose(sd[0, 0], expected, rtol=1e-8)  # s = 1e-7 known to eps·1e7
    assert np.isinf(sd[0, 1]) and np.all(np.isnan(sd[1]))


def test_a_run_too_short_for_its_parameters_is_refused_with_the_count_it_needs():
    # a review read "for 8 parameters" for a 6-parameter model: the noise model's two were counted unsaid
    runs = crossover_runs(2.0, 0.2, seeds=[1, 2])
    short = runs.between(0, 20 * runs.dt)  # 20 samples
    burn_in = int(np.ceil((0.6 + 3 * runs.dt) / runs.dt))  # the documented default: delay_range[1] + 3 samples
    expected = (f"run '{runs.names[0]}': 20 samples leave too few after a burn-in of {burn_in} for 4 parameters "
                f"(2 of the model, 2 of the noise model); it needs at least {burn_in + 4 * 4 + 10}")
    with pytest.raises(DataError, match=re.escape(expected)):
        fit_oe(short, model="crossover", starts=2)  # wc and tau, ARMA(1,1)
    with pytest.raises(ValueError, match=re.escape("got num=(1.0, 1.0), den=(1.0,)")):
        fit_oe(runs, model="crossover", plant=((1, 1), (1,)))


def test_a_run_whose_input_or_output_is_constant_is_refused_by_name():
    # an input held at zero excites nothing: it came back converged, wc at its start and a
    # standard error of 1e-15; a constant output has nothing to fit
    runs = crossover_runs(2.0, 0.2, seeds=[1, 2])
    held = Runs(input=np.stack([runs.input[0], np.zeros(runs.n_samples)]), output=runs.output, dt=runs.dt,
                names=("moving", "held"), conditions=runs.conditions)
    with pytest.raises(DataError, match="run 'held': the input is constant over the run: it excites nothing"):
        fit_oe(held, model="crossover", starts=2)
    flat = Runs(input=runs.input, output=np.stack([runs.output[0], np.full(runs.n_samples, 3.0)]), dt=runs.dt,
                names=("moving", "flat"), conditions=runs.conditions)
    with pytest.raises(DataError, match="run 'flat': the output is constant over the fitted samples"):
        fit_oe(flat, model="crossover", starts=2)


def test_the_input_offsets_standard_error_matches_its_scatter():
    # 24 realisations of the analytic run, white noise on the output, the default noise model:
    # measured scatter 5.57e-4, mean reported 4.83e-4 (Cramér-Rao 5.21e-4)
    from pvid_jax.runs import stack_runs

    clean = crossover_runs(3.0, 0.2, seeds=range(24), input_offset=0.25)
    rng = np.random.default_rng(7)
    runs = stack_runs([{"input": u, "output": y + 0.3 * rng.standard_normal(y.size)}
                       for u, y in zip(clean.input, clean.output)], dt=clean.dt, names=clean.names,
                      conditions=clean.conditions)
    fit = fit_oe(runs, model="crossover", starts=2, input_offset=True)
    assert fit.converged.all()
    scatter = fit.input_offset.std(ddof=1)
    assert abs(fit.input_offset.mean() - 0.25) < 3 * scatter / np.sqrt(24)
    for reported in (fit.input_offset_stderr, fit.input_offset_stderr_cramer_rao):
        assert 1 / 1.5 < reported.mean() / scatter < 1.5


def test_the_input_offsets_error_is_the_whole_problems_bound_where_its_columns_nearly_align():
    # A review found the first version low by up to 79 % on campaign runs (run 7: 0.532
    # against 2.551): its projection carried the solver's 1e-9 ridge, which leaves directions
    # below it unprojected. Here two columns differ by 1e-6 (equilibrated eigenvalue 5e-13):
    # the bound is s²·inv(MᵀM)[k, k] (from M's QR); a column in the span of the others has none (inf).
    from pvid_jax.oe import _offset_stderr

    rng = np.random.default_rng(3)
    M = rng.standard_normal((500, 4))
    M[:, 1] = M[:, 0] + 1e-6 * rng.standard_normal(500)
    M[:, 3] = 0.6 * M[:, 1] + 0.8 * rng.standard_normal(500)
    residual = rng.standard_normal(500)
    s2 = residual @ residual / (500 - 4)
    inverse_R = np.linalg.inv(np.linalg.qr(M)[1])  # inv(MᵀM) = R⁻¹R⁻ᵀ, without forming MᵀM
    for k in (1, 3):
        cr, _ = _offset_stderr(M, residual, k, channels=1, n_residuals=500)
        np.testing.assert_allclose(cr, np.sqrt(s2 * inverse_R[k] @ inverse_R[k]), rtol=1e-8)
    M[:, 3] = M[:, 0] - 2.0 * M[:, 2]
    assert _offset_stderr(M, residual, 3, channels=1, n_residuals=500) == (np.inf, np.inf)


def test_the_jacobian_is_projected_off_nearly_collinear_linear_columns_exactly():
    # The solver's projection carries a 1e-9 ridge on the equilibrated Gram matrix: a column
    # 1e-6 from another (s² 6e-13 of the largest) is left unprojected there (4 % of the
    # projected J here). The exact projection equals scipy's pivoted-QR least squares (gelsy), and an
    # exactly dependent column (a - b) adds nothing.
    import scipy.linalg

    from pvid_jax._numerics import float64
    from pvid_jax.oe import _gram_solver, _projected_exactly, _projected_jacobian

    rng = np.random.default_rng(5)
    a, b, c = 1e3 * rng.standard_normal(400), rng.standard_normal(400), rng.standard_normal(400)
    Phi = np.c_[a, b, a + 1e-3 * c, 1e-3 * a - b]
    J = rng.standard_normal((400, 3)) + Phi[:, :3] @ rng.standard_normal((3, 3))
    expected = J - Phi @ scipy.linalg.lstsq(Phi, J, cond=1e-12, lapack_driver="gelsy")[0]
    projected = _projected_exactly(Phi, J)
    np.testing.assert_allclose(projected, expected, atol=1e-9 * np.abs(J).max())
    assert np.abs(np.c_[a, b, c].T @ projected).max() < 1e-8 * np.abs(J).max() * np.linalg.norm(a)
    with float64():
        ridged = np.asarray(_projected_jacobian(Phi, _gram_solver(Phi, 1e-9), J))
    assert np.linalg.norm(ridged - expected) > 0.01 * np.linalg.norm(expected)


def test_a_pilot_trim_in_the_loop_reads_as_its_input_offset():
    # The independent loop simulator, noise-free, with a constant trim on the stick: fitted
    # from the error to the vehicle output, the offset is the trim over Yp(0) = Kp. Measured:
    # within 7e-5 and 1.8e-3 of it; without input_offset the VAF fell to -33 and -19.
    import independent

    trim = 0.5
    runs = independent.campaign(seed=3, crossovers=[1.5, 2.5], noise=0.0, trim=trim, duration=40.0)
    fit = fit_oe(runs, model="precision-k/s", starts=4, input_offset=True)
    assert fit.converged.all()
    np.testing.assert_allclose(fit.input_offset, [trim / t["Kp"] for t in runs.truth], rtol=0.01)
    np.testing.assert_allclose(fit.crossover()["wc"], [t["wc"] for t in runs.truth], rtol=0.03)
    assert np.all(fit.vaf > 0.99)


@pytest.mark.parametrize("options, says", [
    (dict(model="crossover", closed_loop=True), "in closed loop"),
    (dict(model="precision", plant=([1.0], [1.0, 0.0])), "no integrator"),
    (dict(model="precision"), "no integrator"),
    (dict(model="crossover", input_offset_value="yes"), "True or False"),
])
def test_an_input_offset_is_refused_where_the_output_bias_absorbs_it(options, says):
    runs = crossover_runs(3.0, 0.2, seeds=[0])
    flag = options.pop("input_offset_value", True)
    with pytest.raises(ValueError, match=says):
        fit_oe(runs, input_offset=flag, **options)
