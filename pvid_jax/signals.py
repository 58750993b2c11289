"""Sum-of-sines forcing functions (the seed's Table 2) and detection of the frequencies in a record.

A sum of sines x(t) = sum_i A_i sin(omega_i t + phi_i) identifies a loop at the omega_i
(Eqs. 2-4) when every sine completes a whole number of cycles in the run and no frequency is
an integral multiple of another (so that harmonics of one sine, from a nonlinearity, do not
land on another). :func:`sum_of_sines` designs such a signal; :func:`detect_frequencies`
recovers the frequencies actually present in a record whose sines drifted, as in the seed's
"salvage" of the F-14 reticle drive.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize

from pvid_jax._numerics import check_dt

__all__ = [
    "TABLE2",
    "TABLE2_RUN_LENGTH",
    "SumOfSines",
    "DetectedSines",
    "sum_of_sines",
    "detect_frequencies",
    "whole_cycle_segment",
]

#: Seed Table 2, ``[11, 3]``: frequency (rad/s, as printed), whole cycles in the run, relative
#: amplitude. The printed frequencies equal 2*pi*cycles/(1024/12 s) to their 3 decimals, i.e. the
#: design length was 1024 samples at 1/12 s (85.333 s), not the 85.485 s data-reduction length;
#: only the first row also agrees with 85.485 s. The cycle counts are the design; the seed's loop
#: uses them over its run length (``sum_of_sines(TABLE2_RUN_LENGTH, dt)``).
#: Note that Table 2 breaks its own rule: 6 = 3*2, 38 = 2*19, 54 = 2*27, 108 = 2*54 cycles.
TABLE2 = np.array(
    [
        [0.147, 2, 1.17],
        [0.442, 6, 0.726],
        [0.957, 13, 0.293],
        [1.399, 19, 0.127],
        [1.988, 27, 0.0753],
        [2.798, 38, 0.0457],
        [3.976, 54, 0.0276],
        [5.670, 77, 0.0163],
        [7.952, 108, 0.00955],
        [10.971, 149, 0.00592],
        [15.978, 217, 0.00359],
    ]
)

#: The seed's run length for data reduction, s.
TABLE2_RUN_LENGTH = 85.485

_TABLE2_CYCLES = TABLE2[:, 1].astype(int)
# Relative tolerance on "a whole number of cycles" for frequencies given in rad/s.
_WHOLE_CYCLE_RTOL = 1e-6


@dataclass(frozen=True, eq=False)
class SumOfSines:
    """x(t) = sum_i amplitudes_i * sin(frequencies_i * t + phases_i), sorted by frequency.

    Attributes:
        frequencies: rad/s, ``[sines]``, ascending.
        cycles: whole cycles of each sine in ``duration``, ``[sines]`` int.
        amplitudes: amplitude of each sine (signal units), ``[sines]``.
        phases: rad, ``[sines]``.
        duration: the run length in s; every sine is periodic in it.
    """

    frequencies: np.ndarray
    cycles: np.ndarray
    amplitudes: np.ndarray
    phases: np.ndarray
    duration: float

    def __call__(self, t) -> np.ndarray:
        """The signal at times ``t`` (s, any shape); returns an array of the same shape."""
        t = np.asarray(t, dtype=np.float64)
        return np.sin(t[..., None] * self.frequencies + self.phases) @ self.amplitudes

    def sample(self, dt: float) -> np.ndarray:
        """Samples at k*dt for k < round(duration/dt), ``[samples]``; dt in s."""
        n_samples = int(round(self.duration / dt))
        return self(np.arange(n_samples) * dt)

    @property
    def rms(self) -> float:
        """rms over whole periods, sqrt(sum A_i^2 / 2) (distinct frequencies are orthogonal)."""
        return float(np.sqrt(np.sum(self.amplitudes**2) / 2.0))

    def crest_factor(self, dt: float) -> float:
        """Peak |x| over rms of the samples at spacing dt (s)."""
        x = self.sample(dt)
        return float(np.max(np.abs(x)) / np.sqrt(np.mean(x**2)))


@dataclass(frozen=True, eq=False)
class DetectedSines:
    """Sines found in a record by :func:`detect_frequencies`, ascending in frequency.

    Attributes:
        frequencies: power-weighted average frequency of each spectral cluster, rad/s, ``[sines]``.
        power_fraction: the cluster's share of the record's (windowed, mean-removed) power.
        segment_samples: samples from the record's start holding the most whole cycles of
            each frequency, ``[sines]`` int (see :func:`whole_cycle_segment`).
        cycles: whole cycles in that segment, ``[sines]`` int.
    """

    frequencies: np.ndarray
    power_fraction: np.ndarray
    segment_samples: np.ndarray
    cycles: np.ndarray


def whole_cycle_segment(frequency, n_samples, dt):
    """The longest segment from a record's start holding a whole number of cycles.

    For omega (rad/s) and a record of ``n_samples`` samples at ``dt`` s (spanning n_samples*dt s):
    cycles = floor(omega*n_samples*dt / 2pi) and samples = round(cycles*2pi / (omega*dt)), so the
    segment's end is within half a sample of the exact whole-cycle time. Broadcasts over arrays.

    Returns:
        (cycles, samples): int arrays of the broadcast shape; 0 where not one cycle fits.
    """
    omega = np.asarray(frequency, dtype=np.float64)
    n = np.asarray(n_samples, dtype=np.float64)
    # The tiny relative slack keeps an exact whole number of cycles from flooring one short.
    cycles = np.floor(omega * n * dt / (2 * np.pi) * (1 + 1e-12))
    samples = np.minimum(np.round(cycles * 2 * np.pi / (omega * dt)), n)
    return cycles.astype(int), samples.astype(int)


def sum_of_sines(
    duration: float,
    dt: float,
    *,
    cycles=None,
    frequencies=None,
    amplitudes="table2",
    phases="random",
    seed: int = 0,
    rms: float | None = None,
    allow_multiples: bool = False,
) -> SumOfSines:
    """Design a sum of sines with a whole number of cycles of each sine in ``duration``.

    Args:
        duration: run length in s.
        dt: sample time in s (checks Nyquist; grid for the crest-factor search).
        cycles: whole cycles of each sine in ``duration``. Or give ``frequencies``.
            With neither, Table 2's cycles are used.
        frequencies: rad/s; each must complete a whole number of cycles in ``duration``
            (to 1e-6 relative).
        amplitudes: ``"table2"`` (Table 2's relative amplitudes, the largest on the lowest of the
            11 sines, in ascending frequency as Table 2 lists them), an array
            (one per sine, in the order given), ``("first-order", bandwidth)`` for
            F(s) = 1/(s/bandwidth + 1), or ``("second-order", bandwidth, zeta)`` for
            F(s) = bandwidth^2/(s^2 + 2 zeta bandwidth s + bandwidth^2), bandwidth in rad/s.
            A filter shape gives A_i ∝ |F(j omega_i)| sqrt(d omega_i), with d omega_i the
            frequency interval each sine stands for (central differences, one-sided at the
            ends), so the sum approximates white noise through F; scaled to a largest amplitude 1.
        phases: ``"random"`` (uniform on [0, 2pi), seeded), ``"schroeder"`` (Schroeder's
            low-peak phases for the given power spectrum), ``"min-crest"`` (Schroeder's phases
            refined by minimising the L_p norm, p up to 256, of the waveform for a fixed rms),
            or an array of phases in rad.
        seed: seed of the random phases.
        rms: if given, amplitudes are scaled so the signal's rms is this (signal units).
        allow_multiples: accept frequencies that are integral multiples of another. The seed's
            own Table 2 cycle set (which has such multiples) is always accepted, to reproduce it.

    Raises:
        ValueError: a non-whole number of cycles (names the frequency and the nearest
            whole-cycle frequency), a frequency that is an integral multiple of another
            (names both), a frequency at or above Nyquist, or a bad option.
    """
    duration, dt = float(duration), float(dt)
    if not (np.isfinite(duration) and duration > 0 and np.isfinite(dt) and 0 < dt < duration):
        raise ValueError(f"need 0 < dt < duration (s); got duration={duration!r}, dt={dt!r}")
    whole = _whole_cycles(duration, cycles, frequencies)
    order = np.argsort(whole, kind="stable")
    whole = whole[order]
    omega = 2 * np.pi * whole / duration
    repeated = np.flatnonzero(np.diff(whole) == 0)
    if repeated.size:
        k = int(repeated[0])
        raise ValueError(f"frequency {omega[k]:.6g} rad/s ({whole[k]} cycles) is given twice; each sine must have "
                         "its own frequency")
    if not (allow_multiples or np.array_equal(np.sort(whole), _TABLE2_CYCLES)):
        _check_no_multiples(whole, omega)
    nyquist = np.pi / dt
    if omega[-1] >= nyquist:
        raise ValueError(
            f"frequency {omega[-1]:.6g} rad/s is at or above the Nyquist frequency "
            f"{nyquist:.6g} rad/s of dt={dt} s"
        )
    amps = _amplitudes(amplitudes, omega, order)
    phis = _phases(phases, whole, amps, order, duration, dt, seed)
    if rms is not None:
        if not (np.isfinite(rms) and rms > 0):
            raise ValueError(f"rms must be a positive number, got {rms!r}")
        amps = amps * (rms / np.sqrt(np.sum(amps**2) / 2.0))
    return SumOfSines(frequencies=omega, cycles=whole, amplitudes=amps, phases=phis, duration=duration)


def _whole_cycles(duration, cycles, frequencies) -> np.ndarray:
    if cycles is not None and frequencies is not None:
        raise ValueError("give cycles or frequencies, not both")
    if cycles is None and frequencies is None:
        return _TABLE2_CYCLES.copy()
    if cycles is not None:
        counts = np.atleast_1d(np.asarray(cycles, dtype=np.float64))
        bad = np.flatnonzero(~np.isfinite(counts) | (counts < 1) | (counts != np.round(counts)))
        if counts.ndim != 1 or counts.size == 0:
            raise ValueError(f"cycles must be a 1-D list of whole numbers, got shape {counts.shape}")
        if bad.size:
            i = bad[0]
            raise ValueError(
                f"cycles must be whole numbers >= 1; got {counts[i]!r} at index {i} "
                f"(a sine must complete a whole number of cycles in the run)"
            )
        return counts.astype(int)
    omega = np.atleast_1d(np.asarray(frequencies, dtype=np.float64))
    if omega.ndim != 1 or omega.size == 0:
        raise ValueError(f"frequencies must be a 1-D list in rad/s, got shape {omega.shape}")
    for w in omega:
        if not (np.isfinite(w) and w > 0):
            raise ValueError(f"frequencies must be positive rad/s, got {w!r}")
        count = w * duration / (2 * np.pi)
        nearest = max(1, int(np.round(count)))
        if abs(count - nearest) > _WHOLE_CYCLE_RTOL * max(count, 1.0):
            raise ValueError(
                f"frequency {w:.9g} rad/s completes {count:.6f} cycles in {duration:g} s, not a whole "
                f"number; the nearest whole-cycle frequency is {2 * np.pi * nearest / duration:.9g} "
                f"rad/s ({nearest} cycles)"
            )
    return np.round(omega * duration / (2 * np.pi)).astype(int)


def _check_no_multiples(whole: np.ndarray, omega: np.ndarray) -> None:
    # whole is ascending without repeats, so only a later count can be a multiple of an earlier one.
    for i in range(len(whole)):
        for j in range(i + 1, len(whole)):
            if whole[j] % whole[i] == 0:
                raise ValueError(
                    f"frequency {omega[j]:.6g} rad/s ({whole[j]} cycles) is {whole[j] // whole[i]} times frequency "
                    f"{omega[i]:.6g} rad/s ({whole[i]} cycles); no frequency may be an integral "
                    f"multiple of another (pass allow_multiples=True to accept it)"
                )


def _amplitudes(amplitudes, omega, order) -> np.ndarray:
    n = len(omega)
    if isinstance(amplitudes, str):
        if amplitudes != "table2":
            raise ValueError(
                f"unknown amplitudes {amplitudes!r}; use 'table2', an array, ('first-order', bandwidth) "
                f"or ('second-order', bandwidth, zeta)"
            )
        if n != len(TABLE2):
            raise ValueError(f"amplitudes='table2' needs {len(TABLE2)} sines, got {n}")
        return TABLE2[:, 2].copy()  # by ascending frequency, as Table 2 lists them, whatever the given order
    if isinstance(amplitudes, tuple) and amplitudes and isinstance(amplitudes[0], str):
        return _filter_shape(amplitudes, omega)
    amps = np.atleast_1d(np.asarray(amplitudes, dtype=np.float64))
    if amps.shape != (n,) or not np.all(np.isfinite(amps)) or np.any(amps < 0) or not np.any(amps > 0):
        raise ValueError(f"amplitudes must be {n} finite non-negative numbers, not all zero, got {amplitudes!r}")
    return amps[order]


def _filter_shape(shape, omega) -> np.ndarray:
    kind = shape[0]
    s = 1j * omega
    if kind == "first-order" and len(shape) == 2:
        bandwidth = float(shape[1])
        gain = np.abs(1.0 / (s / bandwidth + 1.0))
    elif kind == "second-order" and len(shape) == 3:
        bandwidth, zeta = float(shape[1]), float(shape[2])
        gain = np.abs(bandwidth**2 / (s**2 + 2 * zeta * bandwidth * s + bandwidth**2))
    else:
        raise ValueError(
            f"unknown amplitude shape {shape!r}; use ('first-order', bandwidth) or "
            f"('second-order', bandwidth, zeta), bandwidth in rad/s"
        )
    if not (np.isfinite(bandwidth) and bandwidth > 0):
        raise ValueError(f"bandwidth must be positive rad/s, got {bandwidth!r}")
    # Each sine carries the filtered-noise power of the band it stands for: A^2/2 = Phi(w) dw.
    if len(omega) == 1:
        band = np.ones(1)
    else:
        band = np.empty_like(omega)
        band[1:-1] = (omega[2:] - omega[:-2]) / 2
        band[0], band[-1] = omega[1] - omega[0], omega[-1] - omega[-2]
    amps = gain * np.sqrt(band)
    return amps / amps.max()


def _phases(phases, whole, amps, order, duration, dt, seed) -> np.ndarray:
    n = len(whole)
    if isinstance(phases, str):
        if phases == "random":
            return np.random.default_rng(seed).uniform(0.0, 2 * np.pi, n)[order]
        if phases == "schroeder":
            return _schroeder_phases(whole, amps)
        if phases == "min-crest":
            return _min_crest_phases(whole, amps, duration, dt)
        raise ValueError(f"unknown phases {phases!r}; use 'random', 'schroeder', 'min-crest' or an array (rad)")
    phis = np.atleast_1d(np.asarray(phases, dtype=np.float64))
    if phis.shape != (n,) or not np.all(np.isfinite(phis)):
        raise ValueError(f"phases must be {n} finite numbers in rad, got {phases!r}")
    return phis[order]


def _schroeder_phases(whole, amps) -> np.ndarray:
    """Schroeder (1970): phi_k = -2pi sum_{l<k} (c_k - c_l) p_l, p_l the relative power.

    The sum sweeps like a chirp that dwells on each frequency in proportion to its power; for
    consecutive harmonics of equal amplitude it is phi_k = -pi k (k - 1) / N.
    """
    power = amps**2 / np.sum(amps**2)
    c = whole.astype(np.float64)
    return np.array([-2 * np.pi * np.sum((c[k] - c[:k]) * power[:k]) for k in range(len(c))])


def _grid_size(whole, duration, dt) -> int:
    # Two points per sample and 8 per shortest period, so the grid peak is close to the true peak.
    n = max(2 * int(np.ceil(duration / dt)), 8 * int(whole.max()), 256)
    return int(2 ** np.ceil(np.log2(n)))


def _waveform(whole, amps, phis, n_grid) -> np.ndarray:
    # sin(theta) = Re(e^{j(theta - pi/2)}); the whole cycles make the sines exact FFT bins.
    spectrum = np.zeros(n_grid // 2 + 1, complex)
    spectrum[whole] = amps / 2 * n_grid * np.exp(1j * (phis - np.pi / 2))
    return np.fft.irfft(spectrum, n_grid)


def _crest(x) -> float:
    return float(np.max(np.abs(x)) / np.sqrt(np.mean(x**2)))


def _min_crest_phases(whole, amps, duration, dt) -> np.ndarray:
    """Minimise the crest factor by minimising ||x||_p for rising p (Guillaume et al., 1991).

    The rms is fixed by the amplitudes, so a small L_p norm (p large) means a small peak;
    rising p keeps the objective smooth early on. Starts from Schroeder's phases and keeps
    the best waveform seen, so the result is never worse than Schroeder's.
    """
    n_grid = _grid_size(whole, duration, dt)
    amps_unit = amps / np.sqrt(np.sum(amps**2) / 2)  # rms 1 keeps x^p in range
    best = _schroeder_phases(whole, amps)
    best_crest = _crest(_waveform(whole, amps_unit, best, n_grid))
    phis = best
    for p in (4, 16, 64, 256):
        scale = np.max(np.abs(_waveform(whole, amps_unit, phis, n_grid)))

        def objective(ph, p=p, scale=scale):
            x = _waveform(whole, amps_unit, ph, n_grid) / scale
            moment = np.mean(x**p)
            # d/dphi_k sum x^p = p sum x^(p-1) A_k cos(w_k t + phi_k), read off one FFT bin.
            bins = np.fft.rfft(x ** (p - 1))[whole]
            grad = p * (amps_unit / scale) * np.real(np.exp(1j * ph) * np.conj(bins)) / n_grid
            return np.log(moment) / p, grad / (p * moment)

        phis = minimize(objective, phis, jac=True, method="BFGS", options={"maxiter": 100}).x
        crest = _crest(_waveform(whole, amps_unit, phis, n_grid))
        if crest < best_crest:
            best, best_crest = phis, crest
    return np.mod(best, 2 * np.pi)


def detect_frequencies(
    x,
    dt: float,
    *,
    max_sines: int = 12,
    min_power_fraction: float = 1e-3,
    min_band_fraction: float = 0.01,
    prominence: float = 30.0,
    merge_within: float = 0.1,
    cluster_level: float = 0.01,
) -> DetectedSines:
    """Find the sines in a record whose frequencies may drift slowly: the seed's salvage.

    The record (mean removed, Hann-windowed so that leakage skirts do not pose as sines) is
    Fourier transformed with 8x zero padding. Drifting sines show as clusters of power rather
    than sharp spikes; a cluster is the run of contiguous bins around a local peak whose power
    is at least ``cluster_level`` times the peak's, cut at a valley between two peaks. Two
    touching clusters whose frequencies are within ``merge_within`` (relative) are one drifting
    sine cut at a shallow dip; separate sines that close are resolved only by a gap between
    them. A cluster's frequency is its power-weighted average, which for a slowly drifting sine
    is its (window-weighted) average instantaneous frequency.

    A cluster is a sine when
    - it holds at least ``min_band_fraction`` of the clusters' power within an octave (and at
      least 8 frequency bins of 2π/T) either side of it: the window's sidelobes and a drift's
      sidebands beside a strong sine fail this;
    - its peak stands ``prominence`` times above the record's median power (the noise floor),
      and, unless it holds ``min_power_fraction`` of the record's power, above the median
      power within an octave (at least 16 bins) either side (coloured noise).

    So the weak high sines of a forcing whose amplitudes fall with frequency (Table 2's fall
    300 times) are found where they stand above the floor, not only those that hold a fixed
    share of the total. The strongest ``max_sines`` are kept; each gets the longest segment
    from the record's start holding a whole number of its cycles.

    Args:
        x: one record, ``[samples]``.
        dt: sample time in s.

    Returns:
        :class:`DetectedSines`, ascending in frequency (rad/s).
    """
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 1 or x.size < 8:
        raise ValueError(f"x must be one record [samples] with >= 8 samples, got shape {x.shape}")
    check_dt(dt)
    if not np.all(np.isfinite(x)):
        k = int(np.argmin(np.isfinite(x)))
        raise ValueError(f"x must be finite, but sample {k} (t = {k * dt:.6g} s) is {float(x[k])!r}")
    n_samples = x.size
    n_fft = 8 * n_samples
    power = np.abs(np.fft.rfft((x - x.mean()) * np.hanning(n_samples), n_fft)) ** 2
    power[0] = 0.0  # what is left of the mean is not a sine
    omega = 2 * np.pi * np.fft.rfftfreq(n_fft, dt)
    resolution = 2 * np.pi / (n_samples * dt)
    total = power.sum()
    if total == 0:
        raise ValueError("x is constant: it holds no sines")

    spans = _merged_clusters(power, omega, cluster_level, merge_within)
    cluster_power = np.array([power[lo : hi + 1].sum() for lo, hi in spans])
    frequencies = np.array([_centre(power, omega, lo, hi) for lo, hi in spans])
    peaks = np.array([power[lo : hi + 1].max() for lo, hi in spans])
    cumulative = np.concatenate([[0.0], np.cumsum(cluster_power)])  # spans ascend in frequency

    def around(w, bins):
        return min(w / 2, w - bins * resolution), max(2 * w, w + bins * resolution)

    floor = np.median(power[1:])
    found = []  # (frequency, power fraction)
    for w, p, peak in zip(frequencies, cluster_power, peaks):
        lo, hi = around(w, 8)
        band = cumulative[np.searchsorted(frequencies, hi, "right")] - cumulative[np.searchsorted(frequencies, lo)]
        if p < min_band_fraction * band or peak < prominence * floor:
            continue
        if p < min_power_fraction * total:
            lo, hi = around(w, 16)
            if peak < prominence * np.median(power[(omega >= lo) & (omega <= hi)]):
                continue
        found.append((w, p / total))
    found.sort(key=lambda f: -f[1])
    found = [f for f in found if whole_cycle_segment(f[0], n_samples, dt)[0] >= 1][:max_sines]
    found.sort(key=lambda f: f[0])
    frequencies = np.array([f[0] for f in found], dtype=np.float64)
    cycles, segment = whole_cycle_segment(frequencies, n_samples, dt)
    return DetectedSines(
        frequencies=frequencies,
        power_fraction=np.array([f[1] for f in found], dtype=np.float64),
        segment_samples=np.atleast_1d(segment),
        cycles=np.atleast_1d(cycles),
    )


def _merged_clusters(power, omega, cluster_level, merge_within):
    """Bin spans ``(lo, hi)`` of the spectrum's clusters, ascending: every local peak's
    (:func:`_cluster_edge`, strongest first), then touching spans whose power-weighted
    frequencies are within ``merge_within`` of each other joined."""
    interior = np.arange(1, power.size - 1)
    is_peak = (power[interior] > power[interior - 1]) & (power[interior] >= power[interior + 1])
    peaks = interior[is_peak]
    peaks = peaks[np.argsort(power[peaks])[::-1]]
    taken = np.zeros(power.size, bool)
    spans = []
    for peak in peaks:
        if taken[peak]:
            continue
        lo = _cluster_edge(power, taken, peak, -1, cluster_level)
        hi = _cluster_edge(power, taken, peak, +1, cluster_level)
        taken[lo : hi + 1] = True
        spans.append((lo, hi))
    merged = []
    for lo, hi in sorted(spans):
        if (merged and lo == merged[-1][1] + 1
                and abs(_centre(power, omega, lo, hi) / _centre(power, omega, *merged[-1]) - 1) <= merge_within):
            merged[-1] = (merged[-1][0], hi)
        else:
            merged.append((lo, hi))
    return merged


def _centre(power, omega, lo, hi):
    """The power-weighted frequency of bins lo..hi."""
    return np.sum(omega[lo : hi + 1] * power[lo : hi + 1]) / power[lo : hi + 1].sum()


def _cluster_edge(power, taken, peak, step, cluster_level, valley_ratio=0.5):
    """Last bin of the cluster around ``peak`` going in direction ``step`` (+1 or -1).

    The cluster ends where the power falls below ``cluster_level`` times the peak's, at a bin
    already taken by a stronger cluster, or at a valley: when the power rises again to more
    than 1/valley_ratio times the lowest point passed, the cluster is cut at that lowest point
    (two resolved sines, not one drifting sine).
    """
    level = cluster_level * power[peak]
    edge = valley = peak
    k = peak + step
    while 1 <= k < power.size and not taken[k] and power[k] >= level:
        if power[k] < power[valley]:
            valley = k
        elif power[k] * valley_ratio > power[valley]:
            return valley
        edge = k
        k += step
    return edge
