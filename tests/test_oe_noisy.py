"""fit_oe on noisy closed-loop data: bias, accuracy against ARX entry 8, calibrated errors.

References: the simulation truth of seeded realisations, from pvid_jax.synthetic and from a
simulator written apart from it (tests/independent.py), and ARX entry 8 fitted to the same
runs (issue 3, targets 2-4). Each fixture is one batched fit, shared by its tests.
"""

import numpy as np
import pytest
import scipy.stats

import independent
from pvid_jax import fit_arx, synthetic
from pvid_jax.oe import fit_oe

N_WHITE = 24
INDEPENDENT_CROSSOVERS = [3.2] * 4 + [2.4] * 4  # rad/s: two conditions of four runs


def _crossover_error(wc, runs):
    truth = np.array([t["wc"] for t in runs.truth])
    return 100.0 * (np.asarray(wc) / truth - 1.0)


@pytest.fixture(scope="module")
def white():
    """24 realisations of the seed loop, white noise at the pilot output (rms = forcing rms)."""
    runs = synthetic.seed_loop(noise="white", n_runs=N_WHITE, seed=11)
    return runs, fit_oe(runs, model="crossover-nm"), fit_arx(runs, entry=8)


def test_white_noise_default_is_unbiased_and_no_worse_than_arx8(white):
    # Measured: median |error| 4.54 % (ARX entry 8: 4.82 %), mean -0.28 % +- 1.60 % (s.e.).
    runs, fit, arx = white
    assert np.all(fit.converged)
    error = _crossover_error(fit.crossover()["wc"], runs)
    arx_error = _crossover_error(arx.crossover()["wc"], runs)
    assert abs(error.mean()) < 2.5 * error.std(ddof=1) / np.sqrt(N_WHITE)
    assert np.median(np.abs(error)) <= np.median(np.abs(arx_error))
    truth_tau = np.array([t["tau"] for t in runs.truth])
    assert abs(np.mean(fit.tau - truth_tau)) < 2.5 * np.std(fit.tau, ddof=1) / np.sqrt(N_WHITE)


def test_residual_analysis_tells_a_whitening_noise_model_from_none(white):
    # The seed loop's noise is white at the pilot output, so the vehicle output's error is
    # integrated white noise: ARMA(1,1) whitens it exactly and the Ljung-Box p-values are
    # uniform (measured: 0.10-0.96 over the 24 runs); plain output error leaves it integrated
    # (measured: p = 0 on every run).
    runs, fit, _ = white
    assert np.sum(fit.whiteness_p < 0.01) <= 2
    assert scipy.stats.kstest(fit.whiteness_p, "uniform").pvalue > 1e-3
    plain = fit_oe(runs.select(list(range(8))), model="crossover-nm", noise_model=None)
    assert np.all(plain.whiteness_p < 1e-10)
    # and that the right model leaves no input in the errors (measured: independence p 0.08-0.98)
    assert np.sum(fit.independence_p < 0.01) <= 1


def test_residual_analysis_finds_the_input_a_model_leaves_in_its_errors(white):
    # Without the neuromuscular mode (ωc/s e^{-τs} fitted to the seed loop, whose truth has one
    # at 10 rad/s) the errors hold input-driven dynamics: measured independence p below 0.02 on
    # 7 of 8 runs (1e-3 and less on 6), against 0.08-0.98 for the right model above.
    runs = white[0].select(list(range(8)))
    wrong = fit_oe(runs, model="crossover")
    assert np.sum(wrong.independence_p < 0.02) >= 6


def test_white_noise_closed_loop_is_unbiased(white):
    # Issue 3 target 2: the closed-loop fit (the loop simulated from the forcing) has no
    # significant crossover bias. Measured: mean +1.94 % +- 3.11 % (s.e.), median |error|
    # 6.58 % (above ARX entry 8's 4.82 %: the forcing alone carries less information; README).
    runs = white[0]
    fit = fit_oe(runs, model="crossover-nm", closed_loop=True)
    assert np.all(fit.converged)
    error = _crossover_error(fit.crossover()["wc"], runs)
    assert abs(error.mean()) < 2.5 * error.std(ddof=1) / np.sqrt(N_WHITE)


def test_closed_loop_delay_does_not_run_off_past_its_pade_range():
    # Campaign run 32 (tau 0.19 s): every start of the closed-loop fit reaches about the same
    # cost, the best with tau = 7226 s, where the loop's Pade-6 delay is an all-pass of
    # -1080 deg, i.e. no delay; it was reported converged, phase margin -766 740 deg. The fit now
    # keeps the best start whose Pade delay matches e^{-jwt} at its crossover (tau 0.076 s,
    # phase margin 38.7 deg against 45.0). Fitted among seven other runs: a batch of eight
    # shares its program with the independent simulator's closed-loop test below.
    runs = synthetic.campaign().select([32, 0, 1, 2, 33, 34, 35, 36])
    fit = fit_oe(runs, model="precision-k/s", closed_loop=True)
    truth = runs.truth[0]
    assert fit.converged[0]
    assert abs(fit.tau[0] - truth["tau"]) < 0.5
    assert abs(fit.crossover()["phase_margin_deg"][0] - truth["phase_margin_deg"]) < 20.0


@pytest.mark.parametrize("corrected", [True, False])
def test_reported_standard_errors_match_the_scatter(white, corrected):
    # Issue 3 target 4: mean reported standard error within a factor 1.5 of the observed scatter
    # over 24 realisations, for tau and the crossover. Measured: tau 20.7 ms reported (Morelli;
    # Cramer-Rao 20.3 ms) vs 21.8 ms observed; crossover 0.134 vs 0.163 rad/s.
    runs, fit, _ = white
    stderr = fit.stderr if corrected else fit.stderr_cramer_rao
    crossover = fit.crossover(corrected=corrected)
    for reported, observed in ((np.mean(stderr["tau"]), np.std(fit.tau, ddof=1)),
                               (np.mean(crossover["wc_stderr"]), np.std(crossover["wc"], ddof=1))):
        assert 1 / 1.5 <= reported / observed <= 1.5
    # the Bode errors too (MATLAB's sdmag, sdphase). Measured: reported / observed 0.81-0.85 for
    # the magnitude (0.80-0.84 uncorrected), 1.02 and 0.90 for the phase (1.00 and 0.88)
    omega = np.array([0.5, 2.0, 8.0])
    bode = fit.bode(omega, corrected=corrected)
    for key in ("magnitude_db", "phase_deg"):
        ratio = np.mean(bode[f"{key}_stderr"], axis=0) / np.std(bode[key], axis=0, ddof=1)
        assert np.all((1 / 1.5 <= ratio) & (ratio <= 1.5)), (key, ratio)


@pytest.fixture(scope="module")
def heavy():
    """12 runs of the default campaign (remnant and gusts, 8 '3g' + 4 'level'), the default
    fit, and what fit_oe handed to its result's assembly (the fit's z, data and settings)."""
    from pvid_jax import oe

    captured = {}
    assemble = oe._assemble

    def capture(runs, cfg, data, z, *args, **kwargs):
        captured.update(cfg=cfg, data=data, z=np.array(z))
        return assemble(runs, cfg, data, z, *args, **kwargs)

    runs = synthetic.campaign().select(list(range(8)) + list(range(33, 37)))
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(oe, "_assemble", capture)
        fit = fit_oe(runs, model="precision-k/s")
    return runs, fit, captured


def test_campaign_default_beats_arx8(heavy):
    # Issue 3 target 3 on the 12 runs: the default fit's median and 90th-percentile crossover
    # errors are no worse than ARX entry 8's on the same runs, and every run converges. Full
    # campaign (README): 9.97 % / 17.1 % vs 11.0 % / 30.5 %, 43/43 converged.
    runs, fit, _ = heavy
    assert np.all(fit.converged)
    damped = fit.params["wn"] * np.sqrt(np.clip(1 - fit.params["zeta"] ** 2, 0, None))
    assert np.all(damped < np.pi / runs.dt)  # no mode beyond the Nyquist frequency (aliased)
    error = np.abs(_crossover_error(fit.crossover()["wc"], runs))
    arx_error = np.abs(_crossover_error(fit_arx(runs, entry=8).crossover()["wc"], runs))
    assert np.median(error) <= np.median(arx_error)
    assert np.percentile(error, 90) <= np.percentile(arx_error, 90)
    # invariants of the standard errors: none is exactly 0 (a parameter pinned at its
    # transform's limit once got 0), and a parameter whose transform underflowed is not fixed
    values = np.stack([fit.params[n] for n in fit.model.param_names])
    stderr = np.stack([fit.stderr[n] for n in fit.model.param_names])
    assert np.all(stderr > 0) and np.all(np.isinf(stderr[values == 0]))


def test_parameter_errors_are_the_whole_problems_bound_where_the_initial_state_is_ill_conditioned(heavy):
    # Campaign runs 1, 5 and 7: a slow lag beside the integrator (run 1, TI 5e6 s), or a
    # neuromuscular mode split into a slow and a fast real pole (5, 7), leave the initial
    # state's columns nearly collinear. The solver's Kaufman Jacobian projects them off with a
    # 1e-9 ridge; its bounds were low (run 1's Kp 6.8e9 against 9.3e10, run 5's wn 5.5 times
    # low). The reference: the Cramér-Rao bound of the whole least-squares problem, every
    # parameter estimated, from the QR of its Jacobian [dt/dz, Phi] with nothing projected,
    # carried to θ through dθ/dz.
    import jax.numpy as jnp

    from pvid_jax import oe
    from pvid_jax._numerics import float64

    _, fit, captured = heavy
    cfg, data, z = captured["cfg"], captured["data"], captured["z"]
    for i in (1, 5, 7):
        with float64():
            run = {k: jnp.asarray(np.asarray(v)[i]) for k, v in data.items()}
            t, Phi, _, beta, _, d_error = map(np.asarray, oe._linear_parts(jnp.asarray(z[i]), run, cfg))
            T = np.asarray(oe._physical_batch(jnp.asarray(z[[i, i]]), model=cfg.model, noise=cfg.noise)[1])[0]
        M = np.c_[d_error, Phi]
        residual = t - Phi @ beta
        s2 = residual @ residual / (np.asarray(data["weight"])[i].sum() - M.shape[1])
        norms = np.linalg.norm(M, axis=0)
        inverse_R = np.linalg.inv(np.linalg.qr(M / norms)[1]) / norms[:, None]  # inv(MᵀM) = R⁻¹R⁻ᵀ
        P = T.shape[0]
        reference = np.sqrt(s2 * np.sum((T @ inverse_R[:P]) ** 2, axis=1))
        reported = [fit.stderr_cramer_rao[name][i] for name in fit.model.param_names]
        np.testing.assert_allclose(reported, reference, rtol=1e-3)  # rounding at cond ~1e6: 2e-4


def test_light_campaign_meets_the_aim():
    # Issue 3 target 3's aim, on the same 12 runs of the campaign with a tenth of the remnant and
    # gusts (ARX entry 8 there: about 2 % / 4 % on the whole campaign, near the issue's "such
    # data"): median <= 1 %, p90 <= 3 %, phase-margin median error <= 3 deg, every run
    # converged. Measured on the whole campaign (README):
    # 0.73 % / 2.47 %, 0.48 deg, 43/43.
    runs = synthetic.campaign(noise_scale=synthetic.LIGHT_NOISE).select(list(range(8)) + list(range(33, 37)))
    fit = fit_oe(runs, model="precision-k/s")
    assert np.all(fit.converged)
    crossover = fit.crossover()
    error = np.abs(_crossover_error(crossover["wc"], runs))
    arx_error = np.abs(_crossover_error(fit_arx(runs, entry=8).crossover()["wc"], runs))
    assert np.median(error) <= 1.0 and np.percentile(error, 90) <= 3.0
    assert np.median(error) <= np.median(arx_error) and np.percentile(error, 90) <= np.percentile(arx_error, 90)
    truth_pm = np.array([t["phase_margin_deg"] for t in runs.truth])
    assert np.median(np.abs(crossover["phase_margin_deg"] - truth_pm)) <= 3.0


@pytest.mark.parametrize("closed_loop", [False, True])
def test_real_first_order_trials(cphs_dir, closed_loop):
    # Issue 3 target 5 on two trials per person of the cphs2017 fo task (Yc = 1/s, 60 Hz):
    # every trial converges, delays are plausible, the fitted Yp agrees with the Fourier ratio
    # U/E at the excited sines over the two steady periods (the data set's non-parametric
    # reference), and one person's crossovers agree. Measured before commit 4bb2d18: tau 0.243, 0.086 (flagged
    # delay_identifiable False), 0.163, 0.152 s; median differences 0.8-2.3 dB and 3-24 deg.
    # Closed loop from the disturbance at the plant input (README), the first trial per person:
    # tau 0.109, 0.233 s.
    import pvid_jax as pv

    per_person = 1 if closed_loop else 2  # the closed-loop fit is the slower: one trial each
    files = [f for person in ("dp", "ef") for f in sorted(cphs_dir.glob(f"{person}/*_fo_*.csv"))[:per_person]]
    runs = pv.load_runs(files, input="ref - q", output="inp", columns="time,realtime,ref,inp,dis,q", forcing="dis")
    loop = dict(closed_loop=True, forcing_enters="plant-input") if closed_loop else {}
    fit = fit_oe(runs, model="precision", plant=((1.0,), (1.0, 0.0)), **loop)
    assert np.all(fit.converged)
    assert np.all((fit.tau > 0.07) & (fit.tau < 0.45))  # "roughly 0.1-0.45 s"
    assert not np.any(fit.delay_identifiable[fit.tau < 0.1])  # the low one is flagged
    primes = np.array([2, 3, 5, 7, 11, 13, 17, 19, 23, 29, 31])
    first, count = int(round(5.0 / runs.dt)), int(round(40.0 / runs.dt))  # t = 5..45 s: 2 whole periods
    bins = primes * 2  # 0.05 Hz x prime over 40 s
    ratio = (np.fft.rfft(runs.output[:, first:first + count], axis=1)[:, bins]
             / np.fft.rfft(runs.input[:, first:first + count], axis=1)[:, bins])
    response = fit.frequency_response(2 * np.pi * 0.05 * primes, open_loop=False)
    assert np.all(np.median(np.abs(20 * np.log10(np.abs(response / ratio))), axis=1) < 3.0)
    assert np.all(np.median(np.abs(np.degrees(np.angle(response / ratio))), axis=1) < 25.0)
    if not closed_loop:  # one person's trials agree (the closed-loop variant fits one trial each)
        wc = fit.crossover()["wc"]
        for person in (slice(0, 2), slice(2, 4)):
            assert abs(wc[person][0] - wc[person][1]) < 0.25 * wc[person].mean()


def test_a_crossover_above_the_nyquist_frequency_is_flagged():
    # The stick of the seed loop with white noise there (run 0 of the README's 24), Yp fitted
    # with Yc = 1/s known. With noise_model="ar:8" the fit converges to an undamped mode at the
    # Nyquist frequency, the loop crossing over at 47.2 rad/s (measured) above pi/dt = 37.7:
    # not a result of the samples. (The default noise model's crossover is 2.11 rad/s, in band;
    # tests/test_cli.py checks in-band crossovers.)
    runs = synthetic.seed_loop(noise="white", n_runs=N_WHITE, seed=11, output="pilot").select([0])
    truth = runs.truth[0]["wc"]  # 2.08 rad/s
    nyquist = np.pi / runs.dt
    wild = fit_oe(runs, model="precision", plant=((1.0,), (1.0, 0.0)), noise_model="ar:8")
    crossover = wild.crossover()
    assert wild.converged[0] and crossover["wc"][0] > nyquist > 10 * truth
    assert not crossover["in_band"][0] and wild.model_for(0).crossover()["in_band"] is False


@pytest.fixture(scope="module")
def independent_runs():
    return independent.campaign(seed=0, crossovers=INDEPENDENT_CROSSOVERS, noise=0.3)


@pytest.mark.parametrize("closed_loop", [False, True])
def test_precision_loop_from_an_independent_simulator(independent_runs, closed_loop):
    # Issue 3 target 3 on data this library did not generate: eight runs of tests/independent.py.
    # Measured (seed 0): default crossover |error| median 1.09 %, max 2.60 %, mean -0.05 +- 0.54 %
    # (s.e.), phase margin median 0.57 deg; closed loop 1.68 %, 2.85 %, +0.86 +- 0.66 %, 0.95 deg;
    # ARX entry 8 7.53 % median, 90th percentile 14.5 %. On 43 such runs (33 + 10, seed 0): 0.96 %,
    # p90 3.01 %, 0.78 deg; closed loop 0.94 %, 2.99 %, 0.61 deg; ARX entry 8 7.60 %, 15.3 %.
    runs = independent_runs
    truth = lambda name: np.array([t[name] for t in runs.truth])
    fit = fit_oe(runs, model="precision-k/s", closed_loop=closed_loop)
    assert np.all(fit.converged)
    crossover = fit.crossover()
    error = 100.0 * (crossover["wc"] / truth("wc") - 1.0)
    arx_error = np.abs(100.0 * (fit_arx(runs, entry=8).crossover()["wc"] / truth("wc") - 1.0))
    assert np.median(np.abs(error)) <= 2.5 and np.max(np.abs(error)) <= 5.0
    assert abs(error.mean()) < 2.5 * error.std(ddof=1) / np.sqrt(error.size)
    assert np.median(np.abs(error)) <= np.median(arx_error)
    assert np.percentile(np.abs(error), 90) <= np.percentile(arx_error, 90)
    pm_error = crossover["phase_margin_deg"] - truth("phase_margin_deg")
    assert np.median(np.abs(pm_error)) <= 3.0
    assert np.median(np.abs(fit.tau - truth("tau"))) <= 0.05

