"""Simulated compensatory tracking runs with known truth: the embedded default data.

Two generators, both returning :class:`pvid_jax.runs.Runs` with ``input`` = the error e,
``output`` = the vehicle output beta (or the stick delta), ``forcing`` = the command beta_d
and one ``truth`` dict per run:

* :func:`seed_loop`: the seed's simulated system (Eqs. 7-8, Figs. 5-6),
  Yc = 1/s, Yp = 2 e^{-0.15 s} / ((s/10)^2 + 0.04 s + 1), driven by the Table 2 sum of sines.
* :func:`campaign`: a flight-like campaign, 33 '3g' and 10 'level' runs (lower crossover in
  level flight, the seed's wake-induced regression), a precision-model pilot with per-run
  parameters, drifting sines, remnant and gusts.

The loop (Fig. 6)::

    e = beta_d - beta                      error the pilot sees and the identifier's input
    delta = Yp(s) e^{-tau s} [e + n_e]     pilot: remnant n_e referred to the perceived error
    stick = delta + n_u                    Fig. 5: white noise injected at the pilot output
    beta = Yc(s) [stick] + beta_g          vehicle plus the turbulence / wake disturbance

Every run is simulated on a fine grid h = dt / fine (1/600 s by default) on which the delay is
a whole number of samples. The rational parts are discretised by the bilinear (Tustin) rule
there; at h = 1/600 s its frequency warping is (omega h)^2 / 12 relative, about 1e-6 at
crossover, negligible next to any identification target. The recorded data are every
``fine``-th fine-grid sample: plain decimation, no hold assumption of any identifier. A
warm-up precedes the record (one whole forcing period for the periodic Table 2 drive), so each
run starts mid-task in steady state. Noise is band-limited to the sampled Nyquist frequency
pi/dt (it is generated in the frequency domain), so the recorded samples are alias-free
samples of continuous signals. Everything is seeded: same arguments, same data.
"""

from __future__ import annotations

import numpy as np
from scipy import fft, interpolate, optimize, signal

from pvid_jax._numerics import check_dt, whole_number
from pvid_jax.analysis import rational_phase
from pvid_jax.runs import Runs, stack_runs

DT = 1.0 / 12.0
"""The seed's sample interval in s (every other frame of a 24 frame/s gun camera)."""

RUN_LENGTH = 85.485
"""The seed's run length in s; every Table 2 sine completes a whole number of cycles in it."""

TABLE2_CYCLES = np.array([2, 6, 13, 19, 27, 38, 54, 77, 108, 149, 217])
"""Seed Table 2: cycles of each sine in one run of :data:`RUN_LENGTH` s."""

TABLE2_AMPLITUDES = np.array(
    [1.17, 0.726, 0.293, 0.127, 0.0753, 0.0457, 0.0276, 0.0163, 0.00955, 0.00592, 0.00359]
)
"""Seed Table 2: relative amplitude of each sine."""

FLIGHT_FREQUENCIES = np.array([0.18, 0.79, 1.00, 1.49, 2.49, 3.23, 5.09, 7.00])
"""rad/s: the average frequencies the seed found in the flight records (the drive drifted)."""

SEED_PILOT = {"K": 2.0, "wn": 10.0, "zeta": 0.2, "tau": 0.15}
"""Eq. (8): Yp = K e^{-tau s} / ((s/wn)^2 + 2 zeta s/wn + 1), tau in s, wn in rad/s."""

INTEGRATOR = (np.array([1.0]), np.array([1.0, 0.0]))
"""Eq. (7): Yc = 1/s as (num, den)."""

# Campaign condition means: the same pilot dynamics in both conditions; only the gain and the
# output disturbance differ (the seed's story: in level flight the T-38's wake disturbed the
# F-14 and the pilot "effectively reduced his gain"). The crossover (rad/s) is the seed's
# entry-8 mean per condition and each run's gain Kp is solved from its drawn crossover. The
# lag-lead (TI > TL, s) and the neuromuscular mode (wn rad/s, zeta) with tau = 0.18 s give
# phase margins near 52 deg (3g) and 63 deg (level). Remnant and gust rms are in units of
# beta relative to the forcing's rms of 1.
CONDITIONS = {
    "3g": {"wc": 1.71, "TL": 0.10, "TI": 0.30, "wn": 12.0, "zeta": 0.15, "tau": 0.18,
           "remnant_rms": 0.30, "gust_rms": 0.25},
    "level": {"wc": 1.18, "TL": 0.10, "TI": 0.30, "wn": 12.0, "zeta": 0.15, "tau": 0.18,
              "remnant_rms": 0.30, "gust_rms": 0.45},
}
# Per-run lognormal spread (sigma of the log, truncated at 2.5 sigma) around the condition means.
PARAMETER_SPREAD = {"wc": 0.08, "TL": 0.20, "TI": 0.20, "wn": 0.12, "zeta": 0.25, "tau": 0.12}
REMNANT_BANDWIDTH = 5.0  # rad/s, first-order shaping of the error-referred remnant n_e
GUST_BANDWIDTH = 0.8  # rad/s, second-order (critically damped) shaping of beta_g
DRIFT_FREQUENCY_RMS = 0.03  # relative rms wander of each sine's instantaneous frequency
DRIFT_AMPLITUDE_RMS = 0.15  # relative rms wander of each sine's amplitude
DRIFT_PERIODS = (30.0, 150.0)  # s, range of the periods of the slow wander
CAMPAIGN_WARM_UP = 30.0  # s simulated before each record (the loop settles within ~5 s)
SEED_REMNANT = {"remnant_rms": 0.30, "gust_rms": 0.25}  # seed_loop(noise="remnant") levels
LIGHT_NOISE = 0.1  # campaign(noise_scale=LIGHT_NOISE): remnant and gusts a tenth of the default


# ---------------------------------------------------------------------------------------------
# transfer functions and crossover truth
# ---------------------------------------------------------------------------------------------


def precision_pilot(Kp, TL, TI, wn, zeta):
    """Rational part of the precision pilot model as (num, den), descending powers of s.

    Yp(s) = Kp (TL s + 1) / (TI s + 1) * wn^2 / (s^2 + 2 zeta wn s + wn^2); TL, TI in s,
    wn in rad/s. The delay e^{-tau s} is kept apart.
    """
    num = Kp * wn**2 * np.array([TL, 1.0])
    den = np.polymul([TI, 1.0], [1.0, 2.0 * zeta * wn, wn**2])
    return num, den


def seed_pilot():
    """Eq. (8) rational part as (num, den): 2 / ((s/10)^2 + 0.04 s + 1)."""
    p = SEED_PILOT
    return np.array([p["K"]]), np.array([1.0 / p["wn"] ** 2, 2.0 * p["zeta"] / p["wn"], 1.0])


def _rational_response(num, den, omega):
    """H(j omega) of a rational (num, den); omega in rad/s."""
    s = 1j * np.asarray(omega, dtype=float)
    return np.polyval(num, s) / np.polyval(den, s)


def loop_crossover(pilot, plant, tau):
    """Crossover of L = Yp Yc e^{-tau s}: dict(wc rad/s, phase_margin_deg deg, tau_e s).

    wc is the first frequency where |L(j omega)| falls through 1 (scipy.optimize.brentq on
    log|L|, bracketed on a log grid from 1e-3 to 1e3 rad/s; a rise through 1 below it is not a
    crossover); PM = 180 deg + phase of L at wc (:func:`~pvid_jax.analysis.rational_phase`); tau_e = (90 deg - PM)
    (pi/180) / wc, the delay of the crossover model wc/s e^{-tau_e s} with the same phase.
    """
    num = np.polymul(pilot[0], plant[0])
    den = np.polymul(pilot[1], plant[1])
    log_gain = lambda w: np.log(np.abs(_rational_response(num, den, w)))
    grid = np.logspace(-3, 3, 2000)
    values = log_gain(grid)
    crossing = np.flatnonzero((values[:-1] > 0) & (values[1:] <= 0))
    if crossing.size == 0:
        raise ValueError("|Yp Yc| never crosses 1 between 1e-3 and 1e3 rad/s")
    i = crossing[0]
    wc = optimize.brentq(log_gain, grid[i], grid[i + 1], xtol=1e-14, rtol=1e-14)
    phase = rational_phase(num, den, wc) - wc * tau
    pm = 180.0 + np.degrees(phase)
    return {"wc": float(wc), "phase_margin_deg": float(pm), "tau_e": float(np.radians(90.0 - pm) / wc)}


# ---------------------------------------------------------------------------------------------
# fine-grid loop simulation
# ---------------------------------------------------------------------------------------------


def _tustin_sos(num, den, h):
    """Bilinear (Tustin) discretisation of (num, den) at step h (s) as second-order sections."""
    z, p, k = signal.tf2zpk(num, den)
    zd, pd, kd = signal.bilinear_zpk(z, p, k, fs=1.0 / h)
    return signal.zpk2sos(zd, pd, kd)


def _tustin_state_space(num, den, h):
    """Bilinear (Tustin) discretisation of (num, den) at step h (s) as (A, B, C, D) arrays."""
    a, b, c, d, _ = signal.cont2discrete(signal.tf2ss(num, den), h, method="bilinear")
    return a, b[:, 0], c[0], float(d[0, 0])


def _block_matrices(a, b, c, d, length):
    """Maps of one block of ``length`` steps of x+ = A x + B u, y = C x + D u.

    Returns (free, forced, state_map, input_map): y = free @ x0 + forced @ u and
    x_end = state_map @ x0 + input_map @ u for a block input u ``[length]``.
    """
    n = a.shape[0]
    powers = [np.eye(n)]
    for _ in range(length):
        powers.append(a @ powers[-1])
    free = np.array([c @ p for p in powers[:length]])  # [length, n]
    markov = np.array([d] + [c @ p @ b for p in powers[: length - 1]])  # impulse response
    rows, cols = np.indices((length, length))
    lag = rows - cols
    forced = np.where(lag >= 0, markov[np.clip(lag, 0, None)], 0.0)
    input_map = np.stack([powers[length - 1 - j] @ b for j in range(length)], axis=1)  # [n, length]
    return free, forced, powers[length], input_map


def _simulate_loop(reference, *, pilot, plant, h, delay_samples, error_noise, stick_noise, gust):
    """Close the compensatory loop on the fine grid; all arrays ``[fine_samples]``.

    ``reference`` is beta_d; ``pilot`` and ``plant`` are (num, den) of Yp's rational part and
    Yc, discretised by the bilinear rule at step h (s). Returns (e, stick, beta). The loop's
    only feedback path passes the delay of ``delay_samples`` >= 1 fine steps, so it is solved
    in blocks of that length: each block's pilot input is already known from the previous
    blocks, and precomputed block maps of the discrete Yp Yc advance it in a few matrix
    products. Open-loop noise paths are filtered once over the whole span (superposition).
    """
    n = reference.size
    d = int(delay_samples)
    if d < 1:
        raise ValueError(f"the pilot delay must be at least one fine step, got {delay_samples}")
    pilot_sos, plant_sos = _tustin_sos(*pilot, h), _tustin_sos(*plant, h)
    loop_sos = np.vstack([pilot_sos, plant_sos])
    delayed = lambda x: np.concatenate([np.zeros(d), x[: n - d]])
    # Everything that reaches beta without passing through the loop's own error.
    disturbance = gust + signal.sosfilt(plant_sos, stick_noise)
    if np.any(error_noise):
        disturbance = disturbance + signal.sosfilt(loop_sos, delayed(error_noise))
    drive = reference - disturbance
    loop_num = np.polymul(pilot[0], plant[0])
    loop_den = np.polymul(pilot[1], plant[1])
    free, forced, state_map, input_map = _block_matrices(*_tustin_state_space(loop_num, loop_den, h), d)
    # error_history[k] = e[k - d]; the loop starts at rest (the warm-up removes the transient).
    error_history = np.zeros(n + d)
    state = np.zeros(free.shape[1])
    for start in range(0, n, d):
        stop = min(start + d, n)
        length = stop - start
        u = error_history[start:stop]
        response = free[:length] @ state + forced[:length, :length] @ u
        error_history[start + d : stop + d] = drive[start:stop] - response
        if length == d:
            state = state_map @ state + input_map @ u
    error = error_history[d:]
    stick = signal.sosfilt(pilot_sos, delayed(error + error_noise)) + stick_noise
    beta = reference - error
    return error, stick, beta


def _band_limited_noise(rng, n, h, cutoff, *, shape=None, rms=1.0, exact_rms_over=None):
    """Gaussian noise ``[n]`` on the grid of step h (s), band-limited to ``cutoff`` (rad/s).

    Generated in the frequency domain: white spectrum, optionally times |shape(omega)|, zero
    above ``cutoff``. Scaled to ``rms`` in expectation, or exactly over the index range
    ``exact_rms_over`` (a slice) when given.
    """
    n_fft = fft.next_fast_len(n, real=True)  # generate a little longer at a fast FFT size
    spectrum = rng.standard_normal(n_fft // 2 + 1) + 1j * rng.standard_normal(n_fft // 2 + 1)
    omega = 2 * np.pi * fft.rfftfreq(n_fft, d=h)
    gain = (omega <= cutoff).astype(float)
    if shape is not None:
        gain = gain * np.abs(shape(omega))
    gain[0] = 0.0  # zero mean
    gain[-1] = 0.0 if n_fft % 2 == 0 else gain[-1]  # irfft would drop the Nyquist bin's imaginary part
    x = fft.irfft(spectrum * gain, n=n_fft)[:n]
    if exact_rms_over is not None:
        return x * (rms / np.sqrt(np.mean(x[exact_rms_over] ** 2)))
    # Parseval: each kept bin k > 0 appears twice in the full spectrum, and E|spectrum_k|^2 = 2.
    expected = 4.0 * np.sum(gain**2) / n_fft**2
    return x * (rms / np.sqrt(expected))


def _remnant_and_gust(rng, n, h, cutoff, *, remnant_rms, gust_rms):
    """Error-referred remnant n_e and output disturbance beta_g, each ``[n]``.

    n_e: white noise through 1/(s/REMNANT_BANDWIDTH + 1); beta_g: white noise through the
    critically damped 1/(s/GUST_BANDWIDTH + 1)^2. rms in expectation (units of beta).
    """
    remnant = _band_limited_noise(
        rng, n, h, cutoff, shape=lambda w: 1.0 / (1j * w / REMNANT_BANDWIDTH + 1.0), rms=remnant_rms
    )
    gust = _band_limited_noise(
        rng, n, h, cutoff, shape=lambda w: 1.0 / (1j * w / GUST_BANDWIDTH + 1.0) ** 2, rms=gust_rms
    )
    return remnant, gust


def _table2_forcing(rng, *, rms=1.0):
    """Table 2 sum of sines with random phases: (frequencies rad/s, amplitudes, phases rad).

    Amplitudes are Table 2's relative amplitudes scaled so the sum has the given rms.
    """
    frequencies = 2 * np.pi * TABLE2_CYCLES / RUN_LENGTH
    amplitudes = TABLE2_AMPLITUDES * rms / np.sqrt(np.sum(TABLE2_AMPLITUDES**2) / 2)
    phases = rng.uniform(0.0, 2 * np.pi, frequencies.size)
    return frequencies, amplitudes, phases


def _check_grid(dt, fine, delay, top):
    """Fine step h (s) and the delay in whole fine samples (None: no delay to place); the
    forcing's highest frequency ``top`` (rad/s) must lie below the Nyquist frequency pi/dt, or
    the samples alias it. Errors say what is allowed."""
    check_dt(dt)
    if not whole_number(fine, 1):
        raise ValueError(f"fine must be a positive whole number of fine steps per sample, got {fine!r}")
    if top >= np.pi / dt:
        raise ValueError(f"dt = {dt} s puts the Nyquist frequency ({np.pi / dt:.4g} rad/s) below the forcing's highest "
                         f"sine ({top:.4g} rad/s), which the samples would alias; choose dt < {np.pi / top:.4g} s")
    h = dt / fine
    if delay is None:
        return h, None
    samples = delay / h
    if abs(samples - round(samples)) > 1e-9 * max(1.0, samples) or round(samples) < 1:
        raise ValueError(
            f"the delay {delay} s must be a whole number (>= 1) of fine steps dt/fine = {h} s; "
            f"choose fine so that it is (it is {samples:.6g} steps)"
        )
    return h, int(round(samples))


def _record(fine_signal, start, fine, n_samples):
    """Plain decimation: every ``fine``-th fine sample from index ``start`` (a copy: a strided
    view would keep the whole fine-grid signal alive)."""
    return fine_signal[start : start + fine * (n_samples - 1) + 1 : fine].copy()


_NOISE_KINDS = ("none", "white", "remnant")
_OUTPUTS = ("vehicle", "pilot")


def seed_loop(*, noise="none", n_runs=1, seed=0, output="vehicle", dt=DT, fine=50) -> Runs:
    """The seed's simulated system (Figs. 5-6, Eqs. 7-8), sampled at dt.

    Yc = 1/s, Yp = 2 e^{-0.15 s} / ((s/10)^2 + 0.04 s + 1), beta_d = the Table 2 sum of
    sines (85.485 s period, rms 1, random phases from ``seed``, shared by all runs of a call).
    Each run is a fresh noise realisation; run i is the same whatever ``n_runs`` is.

    Args:
        noise: "none"; "white" (Fig. 5: Gaussian noise band-limited to pi/dt rad/s added at
            the pilot output, its rms over the record equal to the forcing's, 1); or "remnant"
            (Fig. 6: error-referred remnant n_e, white through a first-order 5 rad/s low-pass,
            rms 0.3, and turbulence beta_g at the output, white through a critically damped
            second-order 0.8 rad/s low-pass, rms 0.25; rms in expectation).
        n_runs: number of runs.
        seed: integer seed of every random choice.
        output: "vehicle" (output = beta) or "pilot" (output = the stick, pilot output plus
            any noise injected there).
        dt: sample time in s; fine: fine steps per sample (0.15 s must be whole fine steps).

    Returns:
        Runs with input = e, output = beta or stick, forcing = beta_d, each
        ``[n_runs, round(85.485/dt)]``; conditions "seed"; truth per run: model
        "crossover-nm", params {K, wn (rad/s), zeta, tau (s)}, Yp and Yc as (num, den), tau,
        wc (rad/s), phase_margin_deg, tau_e (s) of Yp Yc e^{-tau s}, noise settings, fine_dt.
    """
    if noise not in _NOISE_KINDS:
        raise ValueError(f"noise must be one of {_NOISE_KINDS}, got {noise!r}")
    if output not in _OUTPUTS:
        raise ValueError(f"output must be one of {_OUTPUTS}, got {output!r}")
    tau = SEED_PILOT["tau"]
    h, delay_samples = _check_grid(dt, fine, tau, 2 * np.pi * TABLE2_CYCLES.max() / RUN_LENGTH)
    n_samples = int(round(RUN_LENGTH / dt))
    period = int(round(RUN_LENGTH / h))  # the forcing's period in fine steps
    if abs(period * h - RUN_LENGTH) > 1e-9:
        raise ValueError(f"the warm-up of one forcing period ({RUN_LENGTH} s) must be whole fine steps of {h} s")
    warm = period  # one whole period: the record starts in periodic steady state
    n_fine = warm + fine * (n_samples - 1) + 1
    time = (np.arange(n_fine) - warm) * h
    recorded = slice(warm, n_fine)

    forcing_seed, *run_seeds = np.random.SeedSequence(seed).spawn(1 + n_runs)
    frequencies, amplitudes, phases = _table2_forcing(np.random.default_rng(forcing_seed))
    reference = np.sum(amplitudes[:, None] * np.sin(frequencies[:, None] * time + phases[:, None]), axis=0)
    forcing_rms = float(np.sqrt(np.sum(amplitudes**2) / 2))

    pilot = seed_pilot()
    truth_base = {
        "model": "crossover-nm",
        "params": dict(SEED_PILOT),
        "Yp": pilot,
        "Yc": INTEGRATOR,
        "tau": tau,
        **loop_crossover(pilot, INTEGRATOR, tau),
        "forcing": {"frequencies": frequencies, "amplitudes": amplitudes, "phases": phases},
        "fine_dt": h,
    }

    signals, truth = [], []
    zeros = np.zeros(n_fine)
    for run_seed in run_seeds:
        rng = np.random.default_rng(run_seed)
        error_noise, stick_noise, gust = zeros, zeros, zeros
        noise_info = {"kind": noise}
        if noise == "white":
            stick_noise = _band_limited_noise(
                rng, n_fine, h, np.pi / dt, rms=forcing_rms, exact_rms_over=recorded
            )
            noise_info.update(rms=forcing_rms, injected_at="pilot output", bandwidth=np.pi / dt)
        elif noise == "remnant":
            error_noise, gust = _remnant_and_gust(rng, n_fine, h, np.pi / dt, **SEED_REMNANT)
            noise_info.update(SEED_REMNANT, remnant_bandwidth=REMNANT_BANDWIDTH, gust_bandwidth=GUST_BANDWIDTH)
        error, stick, beta = _simulate_loop(
            reference, pilot=pilot, plant=INTEGRATOR, h=h, delay_samples=delay_samples,
            error_noise=error_noise, stick_noise=stick_noise, gust=gust,
        )
        take = lambda x: _record(x, warm, fine, n_samples)
        signals.append({"input": take(error), "output": take(beta if output == "vehicle" else stick),
                        "forcing": take(reference)})
        truth.append({**truth_base, "noise": noise_info})
    names = [f"seed_{noise}_{i:02d}" for i in range(n_runs)]
    return stack_runs(signals, dt=dt, names=names, conditions=["seed"] * n_runs, truth=truth)


# ---------------------------------------------------------------------------------------------
# the flight-like campaign
# ---------------------------------------------------------------------------------------------


def _slow_wander(rng, time, rms, *, components=3):
    """A slow zero-mean wander d(t) ``[time]`` and its time integral, rms ``rms`` (relative).

    A sum of a few cosines with periods in DRIFT_PERIODS s, so the integral (needed for the
    phase of a sine whose frequency wanders) is exact.
    """
    nu = 2 * np.pi / rng.uniform(*DRIFT_PERIODS, components)
    psi = rng.uniform(0.0, 2 * np.pi, components)
    c = rng.standard_normal(components)
    c = c * rms / np.sqrt(np.sum(c**2) / 2)
    arg = nu[:, None] * time + psi[:, None]
    wander = np.sum(c[:, None] * np.cos(arg), axis=0)
    integral = np.sum((c / nu)[:, None] * (np.sin(arg) - np.sin(psi)[:, None]), axis=0)
    return wander, integral


def flight_amplitudes(frequencies, *, rms=1.0):
    """Relative amplitudes of sines at ``frequencies`` (rad/s) on Table 2's turbulence shape.

    Log-log interpolation of Table 2's amplitude against its frequencies, scaled so the
    sum of sines has the given rms.
    """
    table_frequencies = 2 * np.pi * TABLE2_CYCLES / RUN_LENGTH
    log_amplitude = np.interp(np.log(frequencies), np.log(table_frequencies), np.log(TABLE2_AMPLITUDES))
    amplitudes = np.exp(log_amplitude)
    return amplitudes * rms / np.sqrt(np.sum(amplitudes**2) / 2)


def _drifting_sines(rng, time, *, drift, coarse=0.05):
    """The reticle drive beta_d ``[time]``: the flight frequencies, wandering slowly.

    Each sine's instantaneous frequency is w_i (1 + d_i(t)) and its amplitude a_i (1 + m_i(t)),
    d_i, m_i slow wanders of rms DRIFT_FREQUENCY_RMS and DRIFT_AMPLITUDE_RMS. Without
    ``drift`` the same random phases give fixed sines. The wanders (periods >= 30 s) are
    evaluated every ``coarse`` s and cubic-spline interpolated (relative error ~1e-9).
    """
    amplitudes = flight_amplitudes(FLIGHT_FREQUENCIES)
    phases = rng.uniform(0.0, 2 * np.pi, FLIGHT_FREQUENCIES.size)
    knots = np.arange(time[0], time[-1] + 2 * coarse, coarse)
    wanders = [(_slow_wander(rng, knots, DRIFT_FREQUENCY_RMS)[1], _slow_wander(rng, knots, DRIFT_AMPLITUDE_RMS)[0])
               for _ in FLIGHT_FREQUENCIES]
    time_wander = interpolate.CubicSpline(knots, np.array([w[0] for w in wanders]), axis=1)(time)
    amplitude_wander = interpolate.CubicSpline(knots, np.array([w[1] for w in wanders]), axis=1)(time)
    if not drift:
        time_wander, amplitude_wander = 0.0 * time_wander, 0.0 * amplitude_wander
    w = FLIGHT_FREQUENCIES[:, None]
    sines = (amplitudes[:, None] * (1.0 + amplitude_wander)) * np.sin(w * (time + time_wander) + phases[:, None])
    return sines.sum(axis=0)


def _draw_pilot(rng, means, h):
    """One run's precision-model parameters around ``means``; tau rounded to the fine grid h."""
    draw = {}
    for name, sigma in PARAMETER_SPREAD.items():
        z = float(np.clip(rng.standard_normal(), -2.5, 2.5))
        draw[name] = means[name] * np.exp(sigma * z)
    delay_samples = max(1, int(round(draw["tau"] / h)))
    draw["tau"] = delay_samples * h
    unit = precision_pilot(1.0, draw["TL"], draw["TI"], draw["wn"], draw["zeta"])
    unit_gain = np.abs(_rational_response(unit[0], np.polymul(unit[1], INTEGRATOR[1]), draw["wc"]))
    params = {"Kp": float(1.0 / unit_gain), **{k: float(draw[k]) for k in ("TL", "TI", "wn", "zeta", "tau")}}
    return params, delay_samples


def campaign(*, seed=0, n_3g=33, n_level=10, remnant=True, gusts=True, drift=True, noise_scale=1.0, dt=DT,
             duration=RUN_LENGTH, fine=50, output="vehicle") -> Runs:
    """A flight-like campaign: ``n_3g`` '3g' runs then ``n_level`` 'level' runs.

    Yc = 1/s; Yp = Kp (TL s+1)/(TI s+1) wn^2/(s^2+2 zeta wn s+wn^2) e^{-tau s} (precision
    model) with per-run parameters drawn around the condition means in :data:`CONDITIONS`
    (lognormal, spread :data:`PARAMETER_SPREAD`, truncated at 2.5 sigma). Each run's crossover
    is drawn (3g around 1.71 rad/s, level around 1.18 rad/s) and Kp solved from it; tau is
    whole fine steps. Forcing: the eight flight frequencies :data:`FLIGHT_FREQUENCIES` on
    Table 2's amplitude shape (rms 1), each drifting slowly in frequency (rms 3 %) and amplitude
    (rms 15 %). Remnant: error-referred n_e, white through a first-order 5 rad/s low-pass;
    gusts: beta_g at the output, white through a critically damped 0.8 rad/s low-pass
    (rms per condition in :data:`CONDITIONS`, in expectation). ``remnant``, ``gusts`` and
    ``drift`` = False switch each off; every random draw is made regardless, so the other
    parts of each run stay the same. Run i depends only on ``seed`` and its condition index.

    The default remnant is heavy (a third of the error's variance, median over the 43 runs:
    0.37 in 3g, 0.14 level; remnant and gusts together 0.44; ARX entry 8's crossover
    error has a median of 11 %). ``noise_scale`` multiplies both rms levels and nothing else:
    at 0.1 (:data:`LIGHT_NOISE`) ARX entry 8 is at about 2 % median, 4 % p90.

    Args:
        seed: integer seed. n_3g, n_level: runs per condition.
        noise_scale: factor (>= 0) on the remnant and gust rms of :data:`CONDITIONS`.
        dt: sample time (s); duration: run length (s), round(duration/dt) samples;
        fine: fine steps per sample.
        output: "vehicle" (beta) or "pilot" (the stick).

    Returns:
        Runs ``[n_3g + n_level, samples]``: input = e, output = beta or stick, forcing =
        beta_d; truth per run: model "precision-k/s", params {Kp, TL (s), TI (s), wn (rad/s),
        zeta, tau (s)}, Yp and Yc as (num, den), tau, wc (rad/s), phase_margin_deg, tau_e (s),
        noise levels, fine_dt.
    """
    if output not in _OUTPUTS:
        raise ValueError(f"output must be one of {_OUTPUTS}, got {output!r}")
    if not noise_scale >= 0:
        raise ValueError(f"noise_scale must be >= 0, got {noise_scale!r}")
    for name, count in (("n_3g", n_3g), ("n_level", n_level)):
        if not whole_number(count, 0):
            raise ValueError(f"{name} must be a whole number of runs >= 0, got {count!r}")
    if n_3g + n_level == 0:
        raise ValueError("n_3g + n_level must be at least one run")
    h, _ = _check_grid(dt, fine, None, FLIGHT_FREQUENCIES.max() * (1 + 3 * DRIFT_FREQUENCY_RMS))  # 3 sigma of drift
    n_samples = int(round(duration / dt))
    warm = int(round(CAMPAIGN_WARM_UP / h))
    n_fine = warm + fine * (n_samples - 1) + 1
    time = (np.arange(n_fine) - warm) * h
    conditions = ["3g"] * n_3g + ["level"] * n_level
    condition_seeds = {name: np.random.SeedSequence([seed, k]) for k, name in enumerate(CONDITIONS)}
    run_seeds = {name: ss.spawn(conditions.count(name)) for name, ss in condition_seeds.items()}
    signals, truth, names = [], [], []
    counters = {name: 0 for name in CONDITIONS}
    for condition in conditions:
        index = counters[condition]
        counters[condition] += 1
        rng = np.random.default_rng(run_seeds[condition][index])
        means = dict(CONDITIONS[condition])
        means.update({k: noise_scale * means[k] for k in ("remnant_rms", "gust_rms")})
        params, delay_samples = _draw_pilot(rng, means, h)
        reference = _drifting_sines(rng, time, drift=drift)
        error_noise, gust = _remnant_and_gust(
            rng, n_fine, h, np.pi / dt, remnant_rms=means["remnant_rms"], gust_rms=means["gust_rms"]
        )
        error_noise = error_noise if remnant else np.zeros(n_fine)
        gust = gust if gusts else np.zeros(n_fine)
        pilot = precision_pilot(params["Kp"], params["TL"], params["TI"], params["wn"], params["zeta"])
        error, stick, beta = _simulate_loop(
            reference, pilot=pilot, plant=INTEGRATOR, h=h, delay_samples=delay_samples,
            error_noise=error_noise, stick_noise=np.zeros(n_fine), gust=gust,
        )
        take = lambda x: _record(x, warm, fine, n_samples)
        signals.append({"input": take(error), "output": take(beta if output == "vehicle" else stick),
                        "forcing": take(reference)})
        names.append(f"{condition}_{index + 1:02d}")
        truth.append({
            "model": "precision-k/s",
            "params": params,
            "Yp": pilot,
            "Yc": INTEGRATOR,
            "tau": params["tau"],
            **loop_crossover(pilot, INTEGRATOR, params["tau"]),
            "noise": {"remnant_rms": means["remnant_rms"] if remnant else 0.0,
                      "gust_rms": means["gust_rms"] if gusts else 0.0,
                      "remnant_bandwidth": REMNANT_BANDWIDTH, "gust_bandwidth": GUST_BANDWIDTH,
                      "drift": bool(drift)},
            "fine_dt": h,
        })
    return stack_runs(signals, dt=dt, names=names, conditions=conditions, truth=truth)
