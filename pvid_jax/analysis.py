"""Crossover frequency, phase margin, effective delay, crossover-model fit, rho^2 and Wilcoxon.

The crossover model (Eq. 1 of the seed) is L(j omega) ~ omega_c/(j omega) e^{-j omega tau_e}.
For any open-loop response L: omega_c (rad/s) is where |L| = 1; the phase margin (deg)
is 180 + phase(L(j omega_c)); tau_e (s) is the delay that gives the crossover model the
same phase at omega_c, tau_e = (90 - PM) (pi/180) / omega_c.

Phase branch: phases are unwrapped along frequency, starting on the branch where the
phase at the lowest frequency lies in (-270, 90] deg (so type-0, type-1 and type-2 loops
start near 0, -90 and -180 deg).

All functions here are NumPy/SciPy; batches are leading axes (or Python loops).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np
import scipy.optimize
import scipy.signal
import scipy.stats

__all__ = [
    "compare_conditions",
    "crossover",
    "crossover_of",
    "fit_crossover_model",
    "linear_correlation",
    "linear_correlation_coherence",
]


def _unwrapped_phase(response: np.ndarray, omega: np.ndarray | None = None) -> np.ndarray:
    """Unwrapped phase in rad along the last axis, on the branch described in the module doc.

    Each row is unwrapped over its finite entries only (NaN marks an absent frequency and
    stays NaN), in ascending order of ``omega`` (``[..., freqs]`` rad/s; None: the order
    given), and its lowest-frequency entry is put in (-3pi/2, pi/2].
    """
    response = np.asarray(response, dtype=complex)
    flat = response.reshape(-1, response.shape[-1]) if response.ndim else response.reshape(1, 1)
    order = None if omega is None else np.broadcast_to(np.asarray(omega, float), response.shape).reshape(flat.shape)
    phase = np.full(flat.shape, np.nan)
    for r, row in enumerate(flat):
        index = np.flatnonzero(np.isfinite(row))
        if index.size == 0:
            continue
        if order is not None:
            index = index[np.argsort(order[r, index], kind="stable")]
        unwrapped = np.unwrap(np.angle(row[index]))
        turns = np.floor((-1.5 * np.pi - unwrapped[0]) / (2 * np.pi)) + 1  # puts the first in (-3pi/2, pi/2]
        phase[r, index] = unwrapped + 2 * np.pi * turns
    return phase.reshape(response.shape)


def rational_phase(num, den, omega) -> np.ndarray:
    """Continuous phase (rad) of num(jω)/den(jω) (real coefficients, highest power first) along
    omega > 0, on the branch that starts from its low-frequency sign: the sum of the root factors'
    angles, each 0 at ω = 0 (a right-half-plane root's factor taken as r - s, its sign moved into
    the gain), -π for a negative gain, ±π/2 per root on the imaginary axis. So (-s + 2)/(s² + 3s + 2)
    starts at 0 deg, not 360 (adding the leading coefficient's angle and the factors' s - r
    counted π twice)."""
    omega = np.asarray(omega, float)
    num, den = (np.trim_zeros(np.asarray(p, float), "f") for p in (num, den))
    sign = np.sign(num[0] / den[0])
    phase = np.zeros_like(omega)
    for roots, direction in ((np.roots(num), 1.0), (np.roots(den), -1.0)):
        for r in roots:
            if abs(r.real) < 1e-7 * max(1.0, abs(r)):  # on the axis (np.roots splits a repeated root ~1e-8)
                phase = phase + direction * np.where(omega > r.imag, np.pi / 2, -np.pi / 2)
            elif r.real < 0:
                phase = phase + direction * np.arctan2(omega - r.imag, -r.real)
            else:  # s - r = -(r - s)
                phase = phase + direction * np.arctan2(-(omega - r.imag), r.real)
                sign = -sign
    return phase + (0.0 if sign > 0 else -np.pi)


def _check_grid(omega, response):
    """omega ``[freqs]`` (>= 2), positive, strictly ascending, matching response ``[..., freqs]``."""
    omega = np.asarray(omega, dtype=np.float64)
    response = np.asarray(response, dtype=complex)
    if omega.ndim != 1 or response.shape[-1:] != omega.shape or omega.size < 2:
        raise ValueError(f"omega must be [freqs] (>= 2) matching response [..., freqs]; got {omega.shape} and "
                         f"{response.shape}")
    if not (np.all(omega > 0) and np.all(np.diff(omega) > 0)):
        raise ValueError("omega must be positive and strictly ascending (rad/s)")
    return omega, response


def first_crossing(log_magnitude: np.ndarray):
    """The first grid bracket where log|L| changes sign, per row of ``[rows, freqs]``.

    Returns (found ``[rows]`` bool, k ``[rows]`` bracket start index, fraction ``[rows]`` of
    the way from k to k + 1 where the straight line through the two values crosses 0).
    """
    above = log_magnitude > 0
    finite = np.isfinite(log_magnitude)
    crossing = (above[:, :-1] != above[:, 1:]) & finite[:, :-1] & finite[:, 1:]
    k = np.argmax(crossing, axis=1)
    rows = np.arange(log_magnitude.shape[0])
    m0, m1 = log_magnitude[rows, k], log_magnitude[rows, k + 1]
    with np.errstate(invalid="ignore", divide="ignore"):
        fraction = m0 / (m0 - m1)
    return crossing.any(axis=1), k, fraction


def _margins(wc, phase_rad):
    phase_margin_deg = 180.0 + np.degrees(phase_rad)
    with np.errstate(divide="ignore", invalid="ignore"):  # rows without a crossing become NaN later
        tau_e = np.radians(90.0 - phase_margin_deg) / wc
    return phase_margin_deg, tau_e


def crossover(omega, response) -> dict:
    """Crossover of sampled responses on an ascending frequency grid.

    The lowest frequency where |L| crosses 1 (either way), located by linear interpolation
    of log|L| against log omega; the unwrapped phase is interpolated linearly in omega
    (exact for omega_c/s e^{-tau s}).

    Args:
        omega: ``[freqs]`` ascending, rad/s, > 0.
        response: complex L(j omega), ``[..., freqs]`` (e.g. ``[runs, freqs]``). A NaN entry
            is an absent frequency (as in :class:`~pvid_jax.fourier.FourierResult`): each row
            is read over its finite entries.

    Returns:
        dict of ``[...]`` arrays: wc (rad/s), phase_margin_deg (deg), tau_e (s); NaN where
        |L| never crosses 1 on the grid.
    """
    omega, response = _check_grid(omega, response)
    batch = response.shape[:-1]
    flat = response.reshape(-1, omega.size)
    out = {key: np.full(flat.shape[0], np.nan) for key in ("wc", "phase_margin_deg", "tau_e")}
    for r, row in enumerate(flat):
        ok = np.isfinite(row)  # NaN: an absent frequency; the crossing may lie across it
        if ok.sum() < 2:
            continue
        w, values = omega[ok], row[ok]
        with np.errstate(divide="ignore"):
            log_magnitude = np.log(np.abs(values))
        found, k, fraction = (v[0] for v in first_crossing(log_magnitude[None]))
        if not found:
            continue
        phase = _unwrapped_phase(values)
        log_w = np.log(w)
        wc = np.exp(log_w[k] + fraction * (log_w[k + 1] - log_w[k]))
        phase_at = phase[k] + (wc - w[k]) / (w[k + 1] - w[k]) * (phase[k + 1] - phase[k])
        out["phase_margin_deg"][r], out["tau_e"][r] = _margins(wc, phase_at)
        out["wc"][r] = wc
    return {key: value.reshape(batch) for key, value in out.items()}


def crossover_of(
    response: Callable[[np.ndarray], np.ndarray],
    *,
    omega_min: float = 1e-3,
    omega_max: float = 1e3,
    points: int = 4000,
) -> dict:
    """Crossover of a parametric response: a dense log grid, then a root refine of log|L| = 0.

    Args:
        response: callable omega ``[freqs]`` (rad/s) -> complex L(j omega) ``[freqs]``.
        omega_min, omega_max: search range in rad/s; points: grid size.

    Returns:
        dict(wc rad/s, phase_margin_deg deg, tau_e s) of floats; NaN when |L| does not cross
        1 in the range. The phase is unwrapped along the grid up to wc.
    """
    grid = np.geomspace(omega_min, omega_max, points)
    values = np.asarray(response(grid), dtype=complex)
    with np.errstate(divide="ignore"):
        log_magnitude = np.log(np.abs(values))
    found, first, _ = first_crossing(log_magnitude[None])
    if not found[0]:
        return dict(wc=np.nan, phase_margin_deg=np.nan, tau_e=np.nan)
    k = int(first[0])

    def log_gain(log_w):
        return np.log(np.abs(np.asarray(response(np.array([np.exp(log_w)])), dtype=complex)[0]))

    wc = float(np.exp(scipy.optimize.brentq(log_gain, np.log(grid[k]), np.log(grid[k + 1]), xtol=1e-14, rtol=1e-15)))
    path = np.concatenate([values[: k + 1], np.asarray(response(np.array([wc])), dtype=complex)])
    phase_margin_deg, tau_e = _margins(wc, _unwrapped_phase(path)[-1])
    return dict(wc=wc, phase_margin_deg=float(phase_margin_deg), tau_e=float(tau_e))


def fit_crossover_model(omega, response, *, band: tuple[float, float] | None = None) -> dict:
    """Least-squares fit of the crossover model omega_c/(j omega) e^{-j omega tau_e} over a band.

    Residuals at each frequency: ln|L| - ln(omega_c/omega) (nepers) and
    phase(L) + pi/2 + omega tau_e (rad), with unit weights. The two separate into linear
    least squares with closed forms: ln omega_c = mean(ln|L| + ln omega),
    tau_e = -sum omega (phase + pi/2) / sum omega^2.

    Args:
        omega: ``[freqs]`` rad/s, positive and ascending (the phase is unwrapped along it).
        response: complex ``[..., freqs]``; NaN entries are absent frequencies, left out.
        band: (low, high) rad/s; only frequencies inside it are fitted. None: all.

    Returns:
        dict of ``[...]`` arrays: wc (rad/s), tau_e (s), phase_margin_deg (deg) of the fitted
        model (90 - omega_c tau_e in deg), rms_log_magnitude (nepers), rms_phase_deg (deg),
        n_frequencies (int ``[...]``: the finite frequencies fitted).
    """
    omega, response = _check_grid(omega, response)
    inside = np.ones(omega.size, bool) if band is None else (omega >= band[0]) & (omega <= band[1])
    fitted = inside & np.isfinite(response)  # [..., freqs]: NaN entries are absent frequencies
    count = fitted.sum(axis=-1)
    if np.any(count < 2):
        raise ValueError(f"band {band!r} rad/s holds {count.min()} finite frequencies of {omega} in some row; "
                         "need at least 2")
    phase = np.where(fitted, _unwrapped_phase(response), 0.0)  # along the whole grid, then the band
    with np.errstate(divide="ignore", invalid="ignore"):
        log_magnitude = np.where(fitted, np.log(np.abs(response)), 0.0)
    w = np.where(fitted, omega, 0.0)
    log_wc = np.sum(np.where(fitted, log_magnitude + np.log(omega), 0.0), axis=-1) / count
    tau_e = -np.sum(w * (phase + np.pi / 2), axis=-1) / np.sum(w**2, axis=-1)
    wc = np.exp(log_wc)
    magnitude_residual = np.where(fitted, log_magnitude - (log_wc[..., None] - np.log(omega)), 0.0)
    phase_residual = np.where(fitted, phase + np.pi / 2 + omega * tau_e[..., None], 0.0)
    return dict(
        wc=wc,
        tau_e=tau_e,
        phase_margin_deg=90.0 - np.degrees(wc * tau_e),
        rms_log_magnitude=np.sqrt(np.sum(magnitude_residual**2, axis=-1) / count),
        rms_phase_deg=np.degrees(np.sqrt(np.sum(phase_residual**2, axis=-1) / count)),
        n_frequencies=count,
    )


def linear_correlation(output_coefficients, *, reference_coefficients=None) -> np.ndarray:
    """rho^2 (Eq. 9) at each forcing frequency from repeated runs with the same forcing.

    rho^2 is the share of output power that is linearly correlated with the forcing. Over
    R repeated runs the linear part of each output Fourier coefficient c_r (Eqs. 3-4) is
    the same while remnant and gusts vary, so with P_lin = |mean c|^2 and
    P_total = mean |c|^2,

        rho^2 = (R P_lin - P_total) / ((R - 1) P_total),

    the ratio with the noise share of |mean c|^2 (its expectation N/R) removed. Numerator and
    denominator are each unbiased, so the ratio is consistent for S/(S + N) with a bias of
    order 1/R (measured by Monte Carlo: 0.641 against 0.667 at R = 3); it is clipped to [0, 1].

    Args:
        output_coefficients: complex ``[runs, freqs]`` (R >= 2 runs).
        reference_coefficients: complex ``[runs, freqs]`` forcing coefficients. When given,
            each run's output coefficient is rotated by the forcing's phase, so that runs
            whose forcing started at another phase line up (the forcing amplitude is
            assumed equal across runs).

    Returns:
        rho^2 ``[freqs]``, dimensionless.
    """
    c = np.asarray(output_coefficients, dtype=complex)
    if c.ndim != 2 or c.shape[0] < 2:
        raise ValueError(f"output_coefficients must be [runs, freqs] with at least 2 runs; got shape {c.shape}")
    if reference_coefficients is not None:
        reference = np.asarray(reference_coefficients, dtype=complex)
        if reference.shape != c.shape:
            raise ValueError(f"reference_coefficients has shape {reference.shape}, expected {c.shape}")
        c = c * np.conj(reference) / np.abs(reference)
    runs = c.shape[0]
    linear_power = np.abs(c.mean(axis=0)) ** 2
    total_power = np.mean(np.abs(c) ** 2, axis=0)
    return np.clip((runs * linear_power - total_power) / ((runs - 1) * total_power), 0.0, 1.0)


def linear_correlation_coherence(reference, output, *, dt: float, nperseg: int = 256):
    """rho^2(omega) of one long run as the magnitude-squared coherence of forcing and output.

    |Phi_do|^2 / (Phi_dd Phi_oo), Welch-averaged (scipy.signal.coherence, Hann windows,
    50 % overlap). Meaningful where the forcing has power; with K averaged segments the
    estimate is biased upward by about 1/K where rho^2 is small.

    Args:
        reference: forcing ``[samples]``; output: ``[samples]``; dt: sample time in s;
        nperseg: samples per Welch segment.

    Returns:
        (omega ``[freqs]`` rad/s, rho^2 ``[freqs]``).
    """
    frequency_hz, coherence = scipy.signal.coherence(
        np.asarray(reference, float), np.asarray(output, float), fs=1.0 / dt, nperseg=nperseg
    )
    return 2 * np.pi * frequency_hz, coherence


EXACT_RANK_SUM_MAX = 8
"""Largest group for which :func:`compare_conditions` computes the exact p (no ties): scipy's
own rule (mannwhitneyu, method="auto")."""

PERMUTATIONS_MAX = 100_000
"""With ties, :func:`compare_conditions` enumerates every split of the pooled values when there
are at most this many (C(N, na)), instead of the normal approximation."""


def compare_conditions(values, conditions: Sequence[str], *, pair: tuple[str, str] | None = None) -> dict:
    """Wilcoxon rank-sum (Mann-Whitney) test between two conditions, two-sided.

    The p-value is exact (scipy.stats.mannwhitneyu, ``method="exact"``) when a condition has at
    most :data:`EXACT_RANK_SUM_MAX` values and no value is tied; with ties, exact by enumerating
    every split of the pooled values where there are at most :data:`PERMUTATIONS_MAX`
    (``"permutation"``); else the normal approximation with the tie correction and no continuity
    correction (for untied values, scipy.stats.ranksums' p). The normal approximation alone overstates small groups'
    significance: 3 against 3 fully separated gives p = 0.05, where no arrangement of 6 ranks
    can go below the exact 2/C(6,3) = 0.1.

    Args:
        values: ``[runs]`` per-run values (e.g. crossover frequencies in rad/s). Non-finite
            values (e.g. runs without a crossover) are left out and counted in ``dropped``.
        conditions: ``[runs]`` condition labels.
        pair: the two labels to compare; None when the labels hold exactly two conditions
            (then in order of first appearance).

    Returns:
        dict(test="wilcoxon-rank-sum", conditions=(a, b), statistic (the normal z of the
        rank sum of a, tie-corrected), p, method ("exact", "permutation" or "asymptotic"), rank_sum (of a),
        n=(na, nb), mean=(..), median=(..), dropped). Labels are compared as text
        (``str``), ``pair`` too.
    """
    values = np.asarray(values, dtype=np.float64).ravel()
    labels = np.asarray([str(c) for c in conditions])
    if labels.size != values.size:
        raise ValueError(f"{values.size} values but {labels.size} condition labels")
    present = list(dict.fromkeys(labels.tolist()))
    if pair is None:
        if len(present) != 2:
            raise ValueError(f"conditions hold {len(present)} labels {present}; pass pair=(a, b) to choose two")
        pair = (present[0], present[1])
    pair = tuple(str(label) for label in pair)
    if pair[0] == pair[1]:
        raise ValueError(f"pair={tuple(pair)!r} compares condition {pair[0]!r} with itself; name two conditions")
    for label in pair:
        if label not in present:
            raise ValueError(f"condition {label!r} not found; the labels are {present}")
    finite = np.isfinite(values)
    groups = [values[(labels == label) & finite] for label in pair]
    if min(g.size for g in groups) == 0:
        raise ValueError(f"a condition has no finite values: n = {tuple(g.size for g in groups)} for {pair}")
    pooled = np.concatenate(groups)
    na, nb = groups[0].size, groups[1].size
    total = na + nb
    tied = np.unique(pooled, return_counts=True)[1]
    if min(na, nb) <= EXACT_RANK_SUM_MAX and np.all(tied == 1):
        method, how = "exact", "exact"
    elif math.comb(total, na) <= PERMUTATIONS_MAX:  # ties: every split of the pooled values
        method, how = "permutation", scipy.stats.PermutationMethod(n_resamples=np.inf)
    else:
        method, how = "asymptotic", "asymptotic"
    rank_sum = scipy.stats.rankdata(pooled)[:na].sum()
    spread = na * nb / 12.0 * (total + 1 - np.sum(tied**3 - tied) / max(total * (total - 1), 1))
    if spread <= 0:  # every value tied: every arrangement has this rank sum
        statistic, p = 0.0, 1.0
    else:
        statistic = (rank_sum - na * (total + 1) / 2.0) / np.sqrt(spread)
        p = scipy.stats.mannwhitneyu(groups[0], groups[1], alternative="two-sided", use_continuity=False,
                                     method=how).pvalue
    return dict(
        test="wilcoxon-rank-sum",
        conditions=tuple(pair),
        statistic=float(statistic),
        p=float(p),
        method=method,
        rank_sum=float(rank_sum),
        n=(na, nb),
        mean=(float(groups[0].mean()), float(groups[1].mean())),
        median=(float(np.median(groups[0])), float(np.median(groups[1]))),
        dropped=int(sum(((labels == label) & ~finite).sum() for label in pair)),
    )
