"""Fourier-coefficient identification on a sum of sines (seed Eqs. 2-4).

For each run and forcing frequency omega_i (rad/s) the Fourier coefficient of a signal x is

    C_x(j omega_i) = (1/T_i) int_0^T_i x(t) cos(omega_i t) dt - j (1/T_i) int_0^T_i x(t) sin(omega_i t) dt,

over T_i, the longest whole number of cycles of omega_i within the run's own (masked) length,
and the transfer function at omega_i is the ratio C_output / C_input (Eq. 2). For
x = A sin(omega t + phi) this gives C = (A/2) (sin phi - j cos phi) = (A/2) e^{j(phi - pi/2)}.

On samples, the integrals are read as the least-squares fit over the whole-cycle segment of
x_n ~ c_0 + sum_k (a_k cos(omega_k t_n) + b_k sin(omega_k t_n)) with all of the run's
frequencies at once, C_i = (a_i - j b_i)/2 (``method="least-squares"``, the default). When the
segment holds whole cycles of every sine on whole samples this *is* the discrete sum of
Eqs. (3)-(4) (the regressors are orthogonal), exact for sampled sines. When it does not (the
seed's 85.485 s is 1025.82 samples at 1/12 s; detected frequencies never fall on whole samples)
the plain sum leaks the strong low-frequency sines into the weak high-frequency ones (about
3 dB and 10 deg at 16 rad/s on the seed's loop), and the joint fit removes that leakage.
``method="sum"`` gives the plain discrete sum (1/M) sum_n x_n e^{-j omega_i t_n} over the
segment's M samples, the literal Eqs. (3)-(4).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pvid_jax.analysis import _unwrapped_phase
from pvid_jax.runs import Runs
from pvid_jax.signals import whole_cycle_segment

__all__ = ["FourierResult", "fourier_coefficients"]

_METHODS = ("least-squares", "sum")


@dataclass(frozen=True, eq=False)
class FourierResult:
    """Fourier coefficients per run and frequency, ``[runs, freqs]``.

    Attributes:
        frequencies: rad/s, ``[runs, freqs]`` (NaN where a run has fewer frequencies).
        input_coefficients, output_coefficients: complex C(j omega) of Eqs. (3)-(4), signal units.
        ratio: C_output / C_input, complex, ``[runs, freqs]``.
        magnitude_db: 20 log10 |ratio|, dB.
        phase_deg: angle of ratio in deg, unwrapped in ascending frequency within each run,
            the lowest frequency's in (-270, 90] (as :mod:`pvid_jax.analysis` reads phases).
        forcing_coefficients: complex C of the forcing function, or None when runs have none.
        segment_samples: samples used per run and frequency (the whole-cycle segment), int.
        cycles: whole cycles of omega in that segment, int.
    """

    frequencies: np.ndarray
    input_coefficients: np.ndarray
    output_coefficients: np.ndarray
    ratio: np.ndarray
    magnitude_db: np.ndarray
    phase_deg: np.ndarray
    forcing_coefficients: np.ndarray | None
    segment_samples: np.ndarray
    cycles: np.ndarray


def fourier_coefficients(runs: Runs, *, frequencies, method: str = "least-squares") -> FourierResult:
    """Eqs. (2)-(4): complex Fourier coefficients of input, output (and forcing) per run.

    Args:
        runs: a :class:`~pvid_jax.runs.Runs` batch; each run uses only its own real samples.
        frequencies: rad/s, ``[freqs]`` (the same for every run), ``[runs, freqs]`` (e.g. per-run
            detected; NaN marks an absent frequency), or a list with one 1-D array or
            :class:`~pvid_jax.signals.DetectedSines` per run (ragged lists are NaN-padded).
        method: ``"least-squares"`` (default; leakage-free, see the module docstring) or
            ``"sum"`` (the plain discrete Eqs. 3-4 over each whole-cycle segment).

    Returns:
        :class:`FourierResult` with ``[runs, freqs]`` arrays.

    Raises:
        ValueError: a bad shape, a frequency that is not positive or not below Nyquist, a
            frequency of which not one whole cycle fits in a run, or two frequencies of a run
            closer than half a cycle over it (names run and frequencies).
    """
    if method not in _METHODS:
        raise ValueError(f"unknown method {method!r}; use one of {_METHODS}")
    omega = _some_frequencies(_frequency_table(frequencies, runs.n_runs))
    lengths = runs.lengths
    nyquist = np.pi / runs.dt
    cycles = np.zeros(omega.shape, int)
    segments = np.zeros(omega.shape, int)
    for r in range(runs.n_runs):
        for i, w in enumerate(omega[r]):
            if np.isnan(w):
                continue
            if not (0 < w < nyquist):
                raise ValueError(
                    f"run {runs.names[r]!r}: frequency {float(w):.6g} rad/s must be positive and below the "
                    f"Nyquist frequency {nyquist:.6g} rad/s"
                )
            cycles[r, i], segments[r, i] = whole_cycle_segment(w, lengths[r], runs.dt)
            if cycles[r, i] < 1:
                raise ValueError(
                    f"run {runs.names[r]!r}: frequency {w:.6g} rad/s does not complete one cycle in "
                    f"the run's {lengths[r]} samples ({lengths[r] * runs.dt:.6g} s)"
                )
        _check_separation(omega[r], lengths[r] * runs.dt, runs.names[r])

    signals = [runs.input, runs.output] + ([runs.forcing] if runs.forcing is not None else [])
    coefficients = np.full((len(signals),) + omega.shape, np.nan + 0j)
    for r in range(runs.n_runs):
        stacked = np.stack([s[r] for s in signals], axis=-1)  # [samples, signals]
        coefficients[:, r] = _run_coefficients(stacked, omega[r], segments[r], runs.dt, method, runs.names[r]).T

    c_in, c_out = coefficients[0], coefficients[1]
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = c_out / c_in
        magnitude_db = 20 * np.log10(np.abs(ratio))
    return FourierResult(
        frequencies=omega,
        input_coefficients=c_in,
        output_coefficients=c_out,
        ratio=ratio,
        magnitude_db=magnitude_db,
        phase_deg=np.degrees(_unwrapped_phase(ratio, omega)),
        forcing_coefficients=coefficients[2] if runs.forcing is not None else None,
        segment_samples=segments,
        cycles=cycles,
    )


def _frequency_table(frequencies, n_runs) -> np.ndarray:
    """Frequencies as a ``[runs, freqs]`` float array, NaN-padded."""
    if isinstance(frequencies, (list, tuple)) and any(
        hasattr(f, "frequencies") or np.ndim(f) == 1 for f in frequencies
    ):
        rows = [np.asarray(getattr(f, "frequencies", f), dtype=np.float64).ravel() for f in frequencies]
        if len(rows) != n_runs:
            raise ValueError(f"{len(rows)} per-run frequency lists for {n_runs} runs")
        width = max(len(row) for row in rows)
        table = np.full((n_runs, width), np.nan)
        for r, row in enumerate(rows):
            table[r, : len(row)] = row
        return table
    omega = np.asarray(getattr(frequencies, "frequencies", frequencies), dtype=np.float64)
    if omega.ndim == 1:
        return np.broadcast_to(omega, (n_runs, omega.size)).copy()
    if omega.ndim == 2 and omega.shape[0] == n_runs:
        return omega.copy()
    raise ValueError(f"frequencies must be [freqs] or [{n_runs} runs, freqs] in rad/s, got shape {omega.shape}")


def _some_frequencies(omega: np.ndarray) -> np.ndarray:
    if not np.any(np.isfinite(omega)):
        raise ValueError("frequencies holds none: give at least one sine frequency (rad/s)")
    return omega


def _check_separation(omega, duration, name):
    """Refuse two of a run's frequencies closer than half a cycle over its ``duration`` (s):
    neither the joint fit nor the plain sum can tell their coefficients apart."""
    present = np.sort(omega[np.isfinite(omega)])
    gaps = np.diff(present)
    if gaps.size and np.min(gaps) * duration < np.pi:
        k = int(np.argmin(gaps))
        raise ValueError(
            f"run {name!r}: frequencies {present[k]:.6g} and {present[k + 1]:.6g} rad/s are closer than half a "
            f"cycle over the run's {duration:.6g} s (they must differ by at least {np.pi / duration:.3g} rad/s): "
            "their coefficients cannot be told apart; give each sine once"
        )


def _run_coefficients(x, omega, segments, dt, method, name) -> np.ndarray:
    """Coefficients of one run: x ``[samples, signals]`` -> ``[freqs, signals]`` complex."""
    present = np.flatnonzero(~np.isnan(omega))
    out = np.full((omega.size, x.shape[1]), np.nan + 0j)
    for i in present:
        m = segments[i]
        t = np.arange(m) * dt
        if method == "sum":
            out[i] = np.exp(-1j * omega[i] * t) @ x[:m] / m
            continue
        # All of the run's sines as regressors (plus the mean), so none leaks into another.
        w = omega[present]
        design = np.concatenate(
            [np.ones((m, 1)), np.cos(np.outer(t, w)), np.sin(np.outer(t, w))], axis=1
        )
        solution, _, rank, _ = np.linalg.lstsq(design, x[:m], rcond=None)
        if rank < design.shape[1]:
            raise ValueError(
                f"run {name!r}: the joint fit at {omega[i]:.6g} rad/s has {design.shape[1]} regressors (the mean and "
                f"{len(w)} sines) on {m} samples of rank {rank}: the frequencies are not resolved; give fewer "
                "frequencies or a longer run"
            )
        k = 1 + int(np.flatnonzero(present == i)[0])
        cos_amp, sin_amp = solution[k], solution[k + len(w)]
        out[i] = (cos_amp - 1j * sin_amp) / 2
    return out
