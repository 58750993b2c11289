"""Simulated tracking runs against python-control, scipy and the simulations' own known truth.

References: control.margin / frequency responses of hand-built transfer functions (crossover,
phase margin, tau_e, Kp), scipy brentq root-finds and numpy unwrap (loop_crossover), scipy
lsim (the vehicle integrates the stick), least-squares sine fits at the known forcing
frequencies (steady-state frequency response against the true Yp Yc e^{-j omega tau}, both
continuous and Tustin-warped on the documented fine grid), the seed's published Table 2 and
Eq. (8), and invariants (seeding, run independence, loop equations).
"""

import control
import numpy as np
import pytest
import scipy.optimize
import scipy.signal

from pvid_jax import synthetic

S = control.tf("s")
# Published: Eq. (8), Table 2 (cycles per 85.485 s run, relative amplitudes), flight frequencies.
SEED_YP = 2.0 / ((S / 10.0) ** 2 + 0.04 * S + 1.0)
SEED_TAU = 0.15
TABLE2_CYCLES = [2, 6, 13, 19, 27, 38, 54, 77, 108, 149, 217]
TABLE2_AMPLITUDES = [1.17, 0.726, 0.293, 0.127, 0.0753, 0.0457, 0.0276, 0.0163, 0.00955, 0.00592, 0.00359]
FLIGHT_FREQUENCIES = [0.18, 0.79, 1.00, 1.49, 2.49, 3.23, 5.09, 7.00]
FINE_DT = 1.0 / 600.0  # s, the documented default fine grid (dt / 50)


def precision_tf(p, integrator=True):
    """Kp (TL s + 1)/(TI s + 1) wn^2/(s^2 + 2 zeta wn s + wn^2) [1/s], from the documented formula."""
    g = p["Kp"] * (p["TL"] * S + 1) / (p["TI"] * S + 1) * p["wn"] ** 2 / (S**2 + 2 * p["zeta"] * p["wn"] * S + p["wn"] ** 2)
    return g / S if integrator else g


def response(sys, omega):
    return np.asarray(sys(1j * np.asarray(omega)))


def tustin_warped(omega, h=FINE_DT):
    """The continuous frequency that a bilinear discretisation at step h maps omega to."""
    return 2.0 / h * np.tan(omega * h / 2.0)


def phasors(x, omega, dt):
    """Complex amplitudes X_i of x_k = sum Re(X_i e^{j w_i k dt}) by least squares, and the residual."""
    t = np.arange(x.size) * dt
    basis = np.column_stack([np.cos(np.outer(t, omega)), np.sin(np.outer(t, omega))])
    c = np.linalg.lstsq(basis, x, rcond=None)[0]
    n = len(omega)
    return c[:n] - 1j * c[n:], np.max(np.abs(x - basis @ c))


def margins(loop, tau):
    """(wc, PM deg, tau_e) of loop e^{-tau s} from control.margin plus the delay's phase by hand."""
    _, pm, _, wc = control.margin(loop)
    pm_delay = pm - np.degrees(wc * tau)
    return wc, pm_delay, np.radians(90.0 - pm_delay) / wc


# ---------------------------------------------------------------------------------------------
# crossover truth
# ---------------------------------------------------------------------------------------------


def test_seed_truth_matches_python_control():
    truth = synthetic.seed_loop().truth[0]
    wc, pm, tau_e = margins(SEED_YP / S, SEED_TAU)
    assert truth["wc"] == pytest.approx(wc, rel=1e-10)
    assert truth["phase_margin_deg"] == pytest.approx(pm, abs=1e-8)
    assert truth["tau_e"] == pytest.approx(tau_e, rel=1e-9)
    # tau_e: the crossover model wc/s e^{-tau_e s} has the loop's phase at wc
    assert -90.0 - np.degrees(wc * truth["tau_e"]) == pytest.approx(pm - 180.0, abs=1e-8)
    assert truth["params"] == {"K": 2.0, "wn": 10.0, "zeta": 0.2, "tau": 0.15}
    assert truth["tau"] == SEED_TAU and truth["model"] == "crossover-nm"
    omega = np.geomspace(0.1, 50, 30)
    yp, yc = truth["Yp"], truth["Yc"]
    np.testing.assert_allclose(synthetic._rational_response(*yp, omega), response(SEED_YP, omega), rtol=1e-13)
    np.testing.assert_allclose(synthetic._rational_response(*yc, omega), 1.0 / (1j * omega), rtol=1e-15)


def log_gain_root(loop, lo=1e-2, hi=1e2):
    """Lowest omega with |L(j omega)| = 1: sign change on a grid, then brentq."""
    f = lambda w: np.log(np.abs(response(loop, w)))
    grid = np.geomspace(lo, hi, 5001)
    values = f(grid)
    i = np.flatnonzero(np.sign(values[:-1]) != np.sign(values[1:]))[0]
    return scipy.optimize.brentq(f, grid[i], grid[i + 1], xtol=1e-14, rtol=1e-14)


def unwrapped_phase_at(loop, w, tau):
    """Continuous phase (rad) of L(j w) e^{-j w tau}, unwrapped from 1e-4 rad/s."""
    grid = np.append(np.geomspace(1e-4, w, 20000, endpoint=False), w)
    return np.unwrap(np.angle(response(loop, grid)))[-1] - w * tau


PILOTS = {
    # name: (pilot (num, den), plant (num, den), tau, the same loop as a control tf)
    "seed": (synthetic.seed_pilot(), synthetic.INTEGRATOR, 0.15, SEED_YP / S),
    "precision": (synthetic.precision_pilot(1.5, 0.1, 0.3, 12.0, 0.15), synthetic.INTEGRATOR, 0.18,
                  precision_tf(dict(Kp=1.5, TL=0.1, TI=0.3, wn=12.0, zeta=0.15))),
    # zeta = 0.02: the resonance lifts |L| above 1 again near 10 rad/s; the lowest crossing counts
    "resonant": (([2.0], [0.01, 0.004, 1.0]), synthetic.INTEGRATOR, 0.1, 2.0 / (S * (0.01 * S**2 + 0.004 * S + 1))),
    # phase below -180 deg at crossover (a negative margin): needs the unwrapped phase
    "unstable": (([4.0], [1.0, 2.0, 1.0]), synthetic.INTEGRATOR, 0.05, 4.0 / (S * (S + 1) ** 2)),
}


@pytest.mark.parametrize("name", PILOTS)
def test_loop_crossover_against_root_find(name):
    pilot, plant, tau, loop = PILOTS[name]
    got = synthetic.loop_crossover(pilot, plant, tau)
    wc = log_gain_root(loop)
    assert got["wc"] == pytest.approx(wc, rel=1e-11)
    pm = 180.0 + np.degrees(unwrapped_phase_at(loop, wc, tau))
    assert got["phase_margin_deg"] == pytest.approx(pm, abs=1e-7)
    assert got["tau_e"] == pytest.approx(np.radians(90.0 - pm) / wc, rel=1e-9)
    if name == "resonant":
        crossings = control.stability_margins(loop, returnall=True)[4]
        assert len(crossings) == 3 and got["wc"] == pytest.approx(min(crossings), rel=1e-9)
    if name == "unstable":
        assert got["phase_margin_deg"] < 0


def test_loop_crossover_without_a_crossing():
    with pytest.raises(ValueError, match="never crosses"):
        synthetic.loop_crossover(([0.5], [1.0]), ([1.0], [1.0, 1.0]), 0.1)  # |L| <= 0.5


def test_precision_pilot_is_the_documented_formula():
    p = dict(Kp=1.3, TL=0.12, TI=0.4, wn=11.0, zeta=0.3)
    omega = np.geomspace(0.05, 80, 25)
    got = synthetic._rational_response(*synthetic.precision_pilot(**p), omega)
    np.testing.assert_allclose(got, response(precision_tf(p, integrator=False), omega), rtol=1e-13)


# ---------------------------------------------------------------------------------------------
# seed_loop
# ---------------------------------------------------------------------------------------------


def test_seed_forcing_is_table2_and_recorded_at_the_sample_instants():
    runs = synthetic.seed_loop(seed=4)
    assert runs.dt == 1.0 / 12.0 and runs.n_samples == 1026 == round(85.485 * 12)
    forcing = runs.truth[0]["forcing"]
    np.testing.assert_allclose(forcing["frequencies"], 2 * np.pi * np.array(TABLE2_CYCLES) / 85.485, rtol=1e-15)
    ratio = forcing["amplitudes"] / np.array(TABLE2_AMPLITUDES)
    np.testing.assert_allclose(ratio, ratio[0], rtol=1e-14)
    assert np.sqrt(np.sum(forcing["amplitudes"] ** 2) / 2) == pytest.approx(1.0, rel=1e-14)  # rms 1
    # sample k is the fine-grid value at t = k dt: no offset, no hold
    t = np.arange(runs.n_samples) * runs.dt
    expected = np.sum(forcing["amplitudes"][:, None]
                      * np.sin(np.outer(forcing["frequencies"], t) + forcing["phases"][:, None]), axis=0)
    np.testing.assert_allclose(runs.forcing[0], expected, atol=1e-12)


def test_seed_forcing_rms_over_one_period():
    # at dt = 1/600 s the record is exactly one 85.485 s period (51291 samples)
    runs = synthetic.seed_loop(dt=FINE_DT, fine=1)
    assert runs.n_samples == 51291
    assert np.sqrt(np.mean(runs.forcing[0] ** 2)) == pytest.approx(1.0, rel=1e-12)


def test_noise_free_seed_loop_frequency_response():
    vehicle = synthetic.seed_loop()
    pilot = synthetic.seed_loop(output="pilot")
    w = vehicle.truth[0]["forcing"]["frequencies"]
    dt = vehicle.dt
    E, res_e = phasors(vehicle.input[0], w, dt)
    B, res_b = phasors(vehicle.output[0], w, dt)
    U, res_u = phasors(pilot.output[0], w, dt)
    F, _ = phasors(vehicle.forcing[0], w, dt)
    # pure sines at the forcing frequencies: the record is in periodic steady state
    assert max(res_e, res_b, res_u) < 1e-10
    delay = np.exp(-1j * w * SEED_TAU)
    # against the continuous truth: Tustin warps frequency by (w h)^2/12 <= 6e-5 at 16 rad/s,
    # times |d ln H / d ln w| <= ~1/zeta = 5 near the 10 rad/s mode -> <= 3e-4 (measured 2.4e-4)
    np.testing.assert_allclose(B / E, response(SEED_YP / S, w) * delay, rtol=5e-4)
    np.testing.assert_allclose(U / E, response(SEED_YP, w) * delay, rtol=5e-4)
    np.testing.assert_allclose(E / F, 1.0 / (1.0 + response(SEED_YP / S, w) * delay), rtol=5e-4)
    # against the exact truth of the documented discretisation: bilinear rule, whole-step delay
    np.testing.assert_allclose(B / E, response(SEED_YP / S, tustin_warped(w)) * delay, rtol=1e-9)
    np.testing.assert_allclose(U / E, response(SEED_YP, tustin_warped(w)) * delay, rtol=1e-9)


@pytest.mark.parametrize("noise", ["none", "white", "remnant"])
def test_seed_error_is_forcing_minus_output(noise):
    runs = synthetic.seed_loop(noise=noise, n_runs=2, seed=1)
    np.testing.assert_allclose(runs.input, runs.forcing - runs.output, atol=1e-12)
    assert runs.input.shape == (2, 1026) and runs.conditions == ("seed", "seed")
    assert runs.names == (f"seed_{noise}_00", f"seed_{noise}_01")
    assert all(t["noise"]["kind"] == noise for t in runs.truth)


def test_vehicle_integrates_the_recorded_stick():
    pilot = synthetic.seed_loop(output="pilot", seed=2)
    beta = pilot.forcing[0] - pilot.input[0]
    dt = pilot.dt
    t = np.arange(pilot.n_samples) * dt
    _, integral, _ = scipy.signal.lsim(([1.0], [1.0, 0.0]), pilot.output[0], t, X0=[beta[0]])
    # lsim integrates the linear interpolant of the samples: for a sine of amplitude a at w the
    # running-integral error stays below a w dt^2 / 6; summed over the stick's sines
    # (amplitudes from a sine fit) that bounds the error (bound 3.4e-3, measured 1.5e-3)
    U, _ = phasors(pilot.output[0], pilot.truth[0]["forcing"]["frequencies"], dt)
    bound = np.sum(np.abs(U) * pilot.truth[0]["forcing"]["frequencies"]) * dt**2 / 6
    assert np.max(np.abs(integral - beta)) < bound < 5e-3


def test_white_noise_is_injected_at_the_pilot_output_with_rms_one():
    # At dt = h = 1/600 s every fine sample is recorded, so the injected noise can be recovered:
    # with the same seed the forcing is the same, and by superposition the differences d of a
    # white and a noise-free run satisfy n_u = d_stick - Yp e^{-0.15 s}[d_e] (Yp by scipy's bilinear rule).
    dt = FINE_DT
    white = synthetic.seed_loop(noise="white", output="pilot", dt=dt, fine=1, seed=3)
    clean = synthetic.seed_loop(noise="none", output="pilot", dt=dt, fine=1, seed=3)
    np.testing.assert_array_equal(white.forcing, clean.forcing)
    d_e = white.input[0] - clean.input[0]
    d_stick = white.output[0] - clean.output[0]
    num, den, _ = scipy.signal.cont2discrete(([2.0], [0.01, 0.04, 1.0]), dt, method="bilinear")
    delay = round(SEED_TAU / dt)
    pilot_part = scipy.signal.lfilter(np.ravel(num), den, np.r_[np.zeros(delay), d_e[:-delay]])
    # skip 10 s: the unknown start state of Yp decays as e^{-zeta wn t} = e^{-20}
    n_u = (d_stick - pilot_part)[6000:]
    # ~45000 white samples: the rms is 1 to ~0.3 % (1 exactly over the whole record)
    assert np.sqrt(np.mean(n_u**2)) == pytest.approx(1.0, abs=0.02)
    # white also where the loop shapes the stick (3-20 rad/s, ~200 bins: 7 % scatter); noise
    # injected elsewhere, or the pilot path left out, gives ~1.5 there
    omega = 2 * np.pi * np.fft.rfftfreq(n_u.size, dt)
    power = np.abs(np.fft.rfft(n_u)) ** 2 / np.sum(n_u**2)  # mean 1 for white noise
    assert power[(omega > 3) & (omega < 20)].mean() == pytest.approx(1.0, abs=0.2)
    assert white.truth[0]["noise"]["rms"] == pytest.approx(1.0, rel=1e-14)


def test_band_limited_noise_has_exact_rms_and_no_power_above_cutoff():
    rng = np.random.default_rng(0)
    n, h, cutoff = 6000, 0.01, 40.0  # a fast FFT size, so nothing is cut off
    x = synthetic._band_limited_noise(rng, n, h, cutoff, rms=0.7, exact_rms_over=slice(1000, 5000))
    assert np.sqrt(np.mean(x[1000:5000] ** 2)) == pytest.approx(0.7, rel=1e-12)
    spectrum = np.fft.rfft(x)
    omega = 2 * np.pi * np.fft.rfftfreq(n, d=h)
    assert np.max(np.abs(spectrum[omega > cutoff])) < 1e-10 * np.max(np.abs(spectrum))
    assert abs(spectrum[0]) < 1e-10 * np.max(np.abs(spectrum))  # zero mean


def test_remnant_and_gust_rms_in_expectation():
    # long records: ~1e5 correlation times for the remnant, ~1.6e4 for the gusts
    rng = np.random.default_rng(1)
    h = 0.01
    remnant, gust = synthetic._remnant_and_gust(rng, 2_000_000, h, np.pi / (1 / 12), remnant_rms=0.3, gust_rms=0.25)
    assert np.sqrt(np.mean(remnant**2)) == pytest.approx(0.3, rel=0.05)
    assert np.sqrt(np.mean(gust**2)) == pytest.approx(0.25, rel=0.05)
    # shapes: |1/(j w/5 + 1)|^2 and |1/(j w/0.8 + 1)^2|^2, band-averaged power ratios
    omega = 2 * np.pi * np.fft.rfftfreq(remnant.size, d=h)
    for x, shape in ((remnant, lambda w: 1 / (1 + (w / 5.0) ** 2)), (gust, lambda w: 1 / (1 + (w / 0.8) ** 2) ** 2)):
        power = np.abs(np.fft.rfft(x)) ** 2
        low, corner = (omega > 0.02) & (omega < 0.4), (omega > 4.5) & (omega < 5.5)  # ~1200, ~3200 bins
        expected = shape(omega[corner]).mean() / shape(omega[low]).mean()
        assert power[corner].mean() / power[low].mean() == pytest.approx(expected, rel=0.1)


def test_seed_loop_is_reproducible_and_runs_are_independent_of_n_runs():
    a = synthetic.seed_loop(noise="remnant", n_runs=3, seed=7)
    b = synthetic.seed_loop(noise="remnant", n_runs=3, seed=7)
    c = synthetic.seed_loop(noise="remnant", n_runs=2, seed=7)
    other = synthetic.seed_loop(noise="remnant", n_runs=1, seed=8)
    for field in ("input", "output", "forcing"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
        np.testing.assert_array_equal(getattr(a, field)[:2], getattr(c, field))
    # one forcing per call, a fresh noise realisation per run
    np.testing.assert_array_equal(a.forcing[0], a.forcing[2])
    assert np.std(a.output[0] - a.output[1]) > 0.05
    # another seed: other forcing phases and other data
    assert np.all(other.truth[0]["forcing"]["phases"] != a.truth[0]["forcing"]["phases"])
    assert np.std(other.forcing[0] - a.forcing[0]) > 0.1


def test_seed_loop_rejects_bad_arguments():
    with pytest.raises(ValueError, match="noise"):
        synthetic.seed_loop(noise="pink")
    with pytest.raises(ValueError, match="output"):
        synthetic.seed_loop(output="stick")
    with pytest.raises(ValueError, match="whole number"):
        synthetic.seed_loop(fine=7)  # 0.15 s is 12.6 steps of 1/84 s
    with pytest.raises(ValueError, match="dt"):
        synthetic.seed_loop(dt=-0.1)
    with pytest.raises(ValueError, match="fine"):
        synthetic.seed_loop(fine=2.5)
    # these were accepted (aliased data) or escaped as TypeErrors from the arithmetic
    with pytest.raises(ValueError, match=r"Nyquist frequency \(15.71 rad/s\) below the forcing's highest sine "
                                         r"\(15.95 rad/s\)"):  # 2 pi 217 / 85.485 s, Table 2's top sine
        synthetic.seed_loop(dt=0.2, fine=40)
    with pytest.raises(ValueError, match="dt must be a positive number of seconds, got None"):
        synthetic.seed_loop(dt=None)


# ---------------------------------------------------------------------------------------------
# campaign
# ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def full_campaign():
    return synthetic.campaign()


def test_campaign_layout(full_campaign):
    runs = full_campaign
    assert runs.n_runs == 43 and runs.n_samples == 1026 and runs.dt == 1.0 / 12.0
    assert runs.conditions == ("3g",) * 33 + ("level",) * 10
    assert runs.names == tuple(f"3g_{i:02d}" for i in range(1, 34)) + tuple(f"level_{i:02d}" for i in range(1, 11))
    assert runs.mask.all()
    assert all(t["model"] == "precision-k/s" and t["fine_dt"] == pytest.approx(FINE_DT, rel=1e-15) for t in runs.truth)


def test_campaign_crossovers_drawn_near_the_condition_means(full_campaign):
    runs = full_campaign
    spread = 0.08  # lognormal sigma, truncated at 2.5 sigma
    for condition, mean in (("3g", 1.71), ("level", 1.18)):  # the seed's entry-8 means, rad/s
        wc = np.array([t["wc"] for t, c in zip(runs.truth, runs.conditions) if c == condition])
        assert np.all(np.abs(np.log(wc / mean)) <= 2.5 * spread + 1e-12)
        assert abs(np.mean(np.log(wc / mean))) < 3 * spread / np.sqrt(wc.size)
    wc_3g = np.mean([t["wc"] for t in runs.truth[:33]])
    wc_level = np.mean([t["wc"] for t in runs.truth[33:]])
    assert wc_3g > wc_level + 0.3
    # documented phase margins near 52 deg (3g) and 63 deg (level); the spread per run is ~7 deg
    pm_3g = np.mean([t["phase_margin_deg"] for t in runs.truth[:33]])
    pm_level = np.mean([t["phase_margin_deg"] for t in runs.truth[33:]])
    assert pm_3g == pytest.approx(52.0, abs=5.0) and pm_level == pytest.approx(63.0, abs=6.0)


def test_campaign_truth_against_python_control(full_campaign):
    for truth, condition in zip(full_campaign.truth, full_campaign.conditions):
        p = truth["params"]
        loop = precision_tf(p)
        # Kp is solved so that |Yp Yc(j wc)| = 1 at the drawn crossover
        assert abs(response(loop, truth["wc"])) == pytest.approx(1.0, rel=1e-10)
        wc, pm, tau_e = margins(loop, p["tau"])
        assert truth["wc"] == pytest.approx(wc, rel=1e-8)
        assert truth["phase_margin_deg"] == pytest.approx(pm, abs=1e-6)
        assert truth["tau_e"] == pytest.approx(tau_e, rel=1e-7)
        # tau is whole fine steps, drawn within 2.5 sigma of the mean (plus half a step of rounding)
        steps = p["tau"] / FINE_DT
        assert steps == pytest.approx(round(steps), abs=1e-9) and truth["tau"] == p["tau"]
        mean = synthetic.CONDITIONS[condition]
        assert abs(np.log(p["tau"] / mean["tau"])) <= 2.5 * 0.12 + FINE_DT / p["tau"]
        for name in ("TL", "TI", "wn", "zeta"):
            assert abs(np.log(p[name] / mean[name])) <= 2.5 * synthetic.PARAMETER_SPREAD[name] + 1e-12
        omega = np.geomspace(0.1, 50, 12)
        num, den = truth["Yp"]
        np.testing.assert_allclose(np.polyval(num, 1j * omega) / np.polyval(den, 1j * omega),
                                   response(precision_tf(p, integrator=False), omega), rtol=1e-12)


def test_noise_free_campaign_frequency_response():
    kwargs = dict(n_3g=1, n_level=1, remnant=False, gusts=False, drift=False, seed=5)
    vehicle = synthetic.campaign(**kwargs)
    pilot = synthetic.campaign(output="pilot", **kwargs)
    w = np.array(FLIGHT_FREQUENCIES)
    for i in range(2):
        truth = vehicle.truth[i]
        p = truth["params"]
        assert truth["noise"]["remnant_rms"] == 0.0 and truth["noise"]["gust_rms"] == 0.0
        E, res_e = phasors(vehicle.input[i], w, vehicle.dt)
        B, res_b = phasors(vehicle.output[i], w, vehicle.dt)
        U, res_u = phasors(pilot.output[i], w, vehicle.dt)
        F, res_f = phasors(vehicle.forcing[i], w, vehicle.dt)
        assert max(res_e, res_b, res_u, res_f) < 1e-10  # settled within the 30 s warm-up
        np.testing.assert_allclose(np.abs(F), synthetic.flight_amplitudes(w), rtol=1e-12)
        delay = np.exp(-1j * w * p["tau"])
        loop = precision_tf(p)
        # Tustin warping at <= 7 rad/s: (w h)^2/12 <= 1.2e-5 (measured 1e-5 on the ratio)
        np.testing.assert_allclose(B / E, response(loop, w) * delay, rtol=5e-5)
        np.testing.assert_allclose(U / E, response(precision_tf(p, False), w) * delay, rtol=5e-5)
        np.testing.assert_allclose(B / E, response(loop, tustin_warped(w)) * delay, rtol=1e-10)
        # a hold in the recorded output would add a lag of w dt / 2 (0.29 rad at 7 rad/s)
        assert np.max(np.abs(np.angle(B / E / (response(loop, w) * delay)))) < 1e-4
        np.testing.assert_allclose(vehicle.input[i], vehicle.forcing[i] - vehicle.output[i], atol=1e-12)


def test_flight_amplitudes_follow_table2():
    table_w = 2 * np.pi * np.array(TABLE2_CYCLES) / 85.485
    a = synthetic.flight_amplitudes(table_w, rms=2.0)
    np.testing.assert_allclose(a / np.array(TABLE2_AMPLITUDES), a[0] / TABLE2_AMPLITUDES[0], rtol=1e-12)
    assert np.sqrt(np.sum(a**2) / 2) == pytest.approx(2.0, rel=1e-14)
    # halfway in log frequency the amplitude is the geometric mean (log-log interpolation)
    w_mid = np.sqrt(table_w[3] * table_w[4])
    both = synthetic.flight_amplitudes(np.array([table_w[3], w_mid, table_w[4]]))
    assert both[1] == pytest.approx(np.sqrt(both[0] * both[2]), rel=1e-12)
    np.testing.assert_allclose(synthetic.FLIGHT_FREQUENCIES, FLIGHT_FREQUENCIES, rtol=0)


def test_campaign_runs_depend_only_on_seed_and_condition_index():
    a = synthetic.campaign(n_3g=2, n_level=1, seed=3)
    b = synthetic.campaign(n_3g=1, n_level=2, seed=3)
    again = synthetic.campaign(n_3g=1, n_level=2, seed=3)
    other = synthetic.campaign(n_3g=1, n_level=2, seed=4)
    assert a.names == ("3g_01", "3g_02", "level_01") and b.names == ("3g_01", "level_01", "level_02")
    for field in ("input", "output", "forcing"):
        x, y = getattr(a, field), getattr(b, field)
        np.testing.assert_array_equal(x[0], y[0])  # 3g_01
        np.testing.assert_array_equal(x[2], y[1])  # level_01
        np.testing.assert_array_equal(getattr(again, field), y)
    assert a.truth[2]["params"] == b.truth[1]["params"]
    assert np.std(other.output[0] - b.output[0]) > 0.1
    assert other.truth[0]["params"] != b.truth[0]["params"]


def test_campaign_switches_keep_the_other_draws():
    full = synthetic.campaign(n_3g=1, n_level=1, seed=2)
    quiet = synthetic.campaign(n_3g=1, n_level=1, seed=2, remnant=False, gusts=False)
    steady = synthetic.campaign(n_3g=1, n_level=1, seed=2, drift=False, remnant=False, gusts=False)
    np.testing.assert_array_equal(full.forcing, quiet.forcing)
    for x, y in zip(full.truth, steady.truth):
        assert x["params"] == y["params"] and x["wc"] == y["wc"]
    assert np.std(full.output - quiet.output) > 0.05  # the noise is there when switched on
    # the drift moves the sines off their mean frequencies; without it they are exact
    w = np.array(FLIGHT_FREQUENCIES)
    _, res_drift = phasors(quiet.forcing[0], w, quiet.dt)
    _, res_steady = phasors(steady.forcing[0], w, steady.dt)
    assert res_steady < 1e-10 < 1e-2 < res_drift


def test_campaign_noise_scale_scales_the_disturbance_response():
    # The loop is linear: the part of each signal due to remnant and gusts scales with them.
    kw = dict(n_3g=1, n_level=1, seed=5)
    quiet = synthetic.campaign(remnant=False, gusts=False, **kw)
    full = synthetic.campaign(**kw)
    light = synthetic.campaign(noise_scale=synthetic.LIGHT_NOISE, **kw)
    for field in ("input", "output"):
        x0, x1, xs = (getattr(r, field) for r in (quiet, full, light))
        np.testing.assert_allclose(xs - x0, 0.1 * (x1 - x0), atol=1e-10 * np.max(np.abs(x1)))
    np.testing.assert_array_equal(synthetic.campaign(noise_scale=0.0, **kw).output, quiet.output)
    assert light.truth[1]["noise"]["gust_rms"] == pytest.approx(0.1 * full.truth[1]["noise"]["gust_rms"])


def test_campaign_grid_options():
    runs = synthetic.campaign(n_3g=1, n_level=0, duration=20.0, dt=0.05, fine=20)
    truth = runs.truth[0]
    assert runs.n_samples == 400 and runs.dt == 0.05 and truth["fine_dt"] == pytest.approx(0.0025, rel=1e-15)
    assert truth["tau"] / 0.0025 == pytest.approx(round(truth["tau"] / 0.0025), abs=1e-9)
    assert abs(response(precision_tf(truth["params"]), truth["wc"])) == pytest.approx(1.0, rel=1e-10)


def test_campaign_rejects_bad_arguments():
    with pytest.raises(ValueError, match="output"):
        synthetic.campaign(n_3g=1, n_level=0, output="stick")
    with pytest.raises(ValueError, match="noise_scale"):
        synthetic.campaign(n_3g=1, n_level=0, noise_scale=-1.0)
    with pytest.raises(ValueError, match="dt"):
        synthetic.campaign(n_3g=1, n_level=0, dt=0.0)
    cases = [(dict(dt=0.5, fine=5), r"Nyquist frequency \(6.283 rad/s\) below the forcing's highest sine"),
             (dict(fine=0), "fine must be a positive whole number"), (dict(dt="0.1"), "dt must be a positive number"),
             (dict(n_3g=-1), "n_3g must be a whole number of runs >= 0, got -1"),
             (dict(n_3g=0), "at least one run")]
    for change, message in cases:
        with pytest.raises(ValueError, match=message):
            synthetic.campaign(**{"n_3g": 1, "n_level": 0, **change})


def test_loop_crossover_with_a_right_half_plane_zero():
    # L = 2 (1 - 0.1 s)/s: wc = 2/sqrt(1 - 0.04) and PM = 90 - atan(0.1 wc) deg in closed form
    # (it was 438.46 deg: the zero's factor and the negative leading coefficient each counted pi)
    got = synthetic.loop_crossover(((-0.2, 2.0), (1.0,)), synthetic.INTEGRATOR, 0.0)
    wc = 2.0 / np.sqrt(0.96)
    assert got["wc"] == pytest.approx(wc, rel=1e-12)
    assert got["phase_margin_deg"] == pytest.approx(90.0 - np.degrees(np.arctan(0.1 * wc)), abs=1e-9)


def test_recorded_samples_do_not_keep_the_fine_grid_alive():
    # A strided view would hold each run's whole fine-grid signal (50x the record) until the
    # campaign is stacked: 7 GB for 4300 runs. The record must own its samples.
    fine_signal = np.arange(1000.0)
    recorded = synthetic._record(fine_signal, 10, 50, 5)
    np.testing.assert_array_equal(recorded, [10.0, 60.0, 110.0, 160.0, 210.0])
    assert recorded.base is None
