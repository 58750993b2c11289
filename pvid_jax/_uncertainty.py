"""Parameter covariances from the residual Jacobian: Cramér-Rao and Morelli's correction.

For a least-squares estimate with residuals r (length M) and Jacobian J = dr/dtheta
(M x P) at the optimum:

- **Cramér-Rao (white residuals):** Cov = s² (JᵀJ)⁻¹, s² = Σr²/(M - P_total).
- **Morelli's correction for coloured residuals** (Morelli & Klein, *Aircraft System
  Identification*, 2006, the estimator of SIDPAC's ``m_colores``):

      Cov = (JᵀJ)⁻¹ [Σ_i Σ_j J_iᵀ R(i - j) J_j] (JᵀJ)⁻¹,

  with R(k) the residual autocorrelation. The double sum is evaluated exactly, for every
  lag, by FFT (zero-padded to avoid circular wrap). R(k) is the biased estimate
  (1/M)Σ r_t r_{t+k} tapered by a Bartlett window of ``lags`` lags, so the implied
  residual spectrum is non-negative and its variance bounded; with white residuals the
  correction reduces to the Cramér-Rao bound.

- **Ljung-Box** portmanteau test of whiteness (Ljung & Box 1978), for the residual analysis.
- **Information criteria** (Akaike's AIC, Schwarz's BIC) from the Gaussian log-likelihood of
  the one-step prediction errors, each channel's variance at its maximum-likelihood value.

All NumPy; one run at a time.
"""

from __future__ import annotations

import numpy as np
from scipy import stats


WHITENESS_LAGS = 20
"""Lags of the residual analysis' Ljung-Box test (MATLAB's ``resid`` plots 25); twice the
noise model's parameters where that is more (see :func:`whiteness_lags`)."""

RCOND = 1e-15
"""Relative cutoff of the pseudo-inverse of JᵀJ (NumPy's default), and of :func:`undetermined`."""

NULL_SHARE = 1e-12
"""A parameter whose squared share in the null space of JᵀJ exceeds this is undetermined
(:func:`undetermined`); rounding leaves the others about 1e-30."""


def whiteness_lags(fitted: int) -> int:
    """Lags of the whiteness test of residuals whitened by ``fitted`` noise parameters: the
    test has lags - fitted degrees of freedom, so at least twice ``fitted`` (an ``"ar:20"``
    model would otherwise leave none)."""
    return max(WHITENESS_LAGS, 2 * int(fitted))


def _fft_size(n: int) -> int:
    """A power of two of at least 2n: circular correlation at it is linear for lags < n."""
    return int(2 ** np.ceil(np.log2(2 * max(n, 1))))


def _lagged_products(x, size: int):
    """Σ_t x_t x_{t+k} for k = 0 .. size - 1 (by FFT; the linear sums for k < len(x) when
    size >= 2 len(x), see :func:`_fft_size`)."""
    return np.fft.irfft(np.abs(np.fft.rfft(x, size)) ** 2, size)


def ljung_box(x, *, lags: int, fitted: int = 0) -> float:
    """p-value of the Ljung-Box statistic Q = n(n+2) Σ_{k<=lags} ρ_k²/(n-k) of the series x
    against chi² with ``lags - fitted`` degrees of freedom (``fitted``: ARMA parameters
    estimated from x, e.g. a noise model's). Small: x is not white. NaN for a series of
    ``lags`` samples or fewer, or one without variance."""
    x = np.asarray(x, float)
    x = x - x.mean()
    n = x.size
    products = _lagged_products(x, _fft_size(n))
    if n <= lags or not products[0] > 0:
        return float("nan")
    k = np.arange(1, lags + 1)
    rho = products[k] / products[0]
    q = n * (n + 2) * np.sum(rho**2 / (n - k))
    return float(stats.chi2.sf(q, lags - fitted))


def input_independence(error, u, used, *, lags: int, fitted: int = 0) -> float:
    """p-value that the errors are independent of the past input (the cross-correlation test of
    MATLAB's ``resid``, in one number): Q = N·R², R² of the least-squares regression of the
    errors e_t on φ_t = (u_{t-1}, ..., u_{t-lags}) over the ``used`` samples t >= lags, is
    χ² on rank(φ) degrees of freedom (lags, unless the input is a few sines) when e is white
    and independent of the past input (Söderström & Stoica, System
    Identification, 1989, §11.4: N r̂ᵀR̂⁻¹r̂/σ̂², r̂ = Σ e_t φ_t/N, R̂ = Σ φ_t φ_tᵀ/N). Past inputs
    only, so feedback does not reject it: in closed loop u_t depends on past errors, never on
    later ones. Small: the model leaves input-driven dynamics in the errors. ``fitted``: lags
    the errors were fitted orthogonal to (an ARX model's n_b input coefficients), taken off
    the degrees of freedom as Ljung-Box takes a noise model's. NaN where the test cannot be
    made."""
    error, u = np.asarray(error, float), np.asarray(u, float)
    rows = np.flatnonzero(np.asarray(used, bool) & (np.arange(error.size) >= lags))
    if rows.size <= 2 * lags:
        return float("nan")
    e = error[rows] - error[rows].mean()
    phi = np.stack([u[rows - k] for k in range(1, lags + 1)], axis=1)
    phi = phi - phi.mean(axis=0)
    rank = np.linalg.matrix_rank(phi)  # below lags for an input of few sines: their span
    if not (e @ e > 0) or rank == 0:
        return float("nan")
    explained = phi @ np.linalg.lstsq(phi, e, rcond=None)[0]
    q = rows.size * float(explained @ explained) / float(e @ e)
    return float(stats.chi2.sf(q, max(rank - fitted, 1)))


def kept_svd(J):
    """(U, ``[P]`` 1/s, V) of J = U·diag(s)·Vᵀ (thin), 1/s 0 where s² is at most RCOND of the
    largest (the pseudo-inverse's cut, and :func:`undetermined`'s). From J itself, not JᵀJ,
    whose forming loses a small singular value's digits (s = 1e-7 beside 1: 2 % of s²). The
    functions below take it as ``svd=`` where the caller has it, so J is decomposed once."""
    U, s, Vt = np.linalg.svd(np.asarray(J, float), full_matrices=False)
    kept = s**2 > RCOND * np.max(s) ** 2
    return U, np.where(kept, 1.0 / np.where(kept, s, 1.0), 0.0), Vt.T


def cramer_rao_factor(jacobian, residual, *, n_linear: int = 0, n_residuals: int | None = None, svd=None):
    """``[P, P]`` F with F·Fᵀ = s² (JᵀJ)⁺ (V·diag(s/σ), :func:`kept_svd`) and s², the
    residual variance on N - P - n_linear dof, N the ``n_residuals`` fitted (the rows M of J by
    default; rows of zero weight, padding and burn-in, are not residuals).

    A variance propagated as |Fᵀg|² is a variance and keeps its digits where gᵀ(F·Fᵀ)g,
    summed over the covariance's huge entries along a flat valley, loses them to rounding."""
    J = np.asarray(jacobian, float)
    r = np.asarray(residual, float)
    m, p = J.shape
    m = m if n_residuals is None else int(n_residuals)
    dof = max(m - p - n_linear, 1)
    variance = float(r @ r) / dof
    _, inverse_s, V = kept_svd(J) if svd is None else svd
    return np.sqrt(variance) * V * inverse_s, variance


def cramer_rao(jacobian, residual, **options):
    """s² (JᵀJ)⁻¹ and s² (:func:`cramer_rao_factor`'s F·Fᵀ)."""
    factor, variance = cramer_rao_factor(jacobian, residual, **options)
    return factor @ factor.T, variance


def profiled_log_likelihood(variance, n):
    """-n/2 · (log(2π V) + 1): the Gaussian log-likelihood of n errors whose variance is at
    its maximum-likelihood value V (their mean square)."""
    return -0.5 * n * (np.log(2.0 * np.pi * variance) + 1.0)


def gaussian_log_likelihood(residual, n_used, scale) -> float:
    """Log-likelihood of Gaussian prediction errors, each channel's variance profiled out:
    Σ_c -n_c/2 · (log(2π V_c) + 1), V_c = Σ_t e_ct² / n_c. residual ``[channels, samples]``
    in units of the measured output divided by ``scale`` ``[channels]`` (zero outside the
    ``n_used`` fitted samples); the result is in the measured units, so fits of the same
    samples compare, whatever their model."""
    r = np.asarray(residual, float)
    variance = np.sum(r**2, axis=-1) * np.asarray(scale, float) ** 2 / n_used
    return float(np.sum(profiled_log_likelihood(variance, n_used)))


def information_criteria(log_likelihood, n_estimated, n_residuals):
    """(AIC, BIC): -2 log L + 2k (Akaike) and -2 log L + k log N (Schwarz)."""
    return (-2.0 * log_likelihood + 2.0 * n_estimated,
            -2.0 * log_likelihood + n_estimated * np.log(n_residuals))


def default_lags(n_samples: int) -> int:
    """Bartlett window length for the residual autocorrelation: 2·sqrt(N), at least 10."""
    return int(max(10, round(2.0 * np.sqrt(n_samples))))


def morelli(jacobian, residual, **options):
    """Morelli's covariance for coloured residuals (see module doc): :func:`morelli_factor`'s
    F·Fᵀ."""
    factor = morelli_factor(jacobian, residual, **options)
    return factor @ factor.T


def morelli_factor(jacobian, residual, *, channels: int = 1, lags: int | None = None, n_linear: int = 0,
                   n_residuals: int | None = None, svd=None):
    """``[P, P]`` F with F·Fᵀ Morelli's covariance for coloured residuals (see module doc).
    With J = U·diag(σ)·Vᵀ (:func:`kept_svd`) it is V σ⁻¹ W_U σ⁻¹ Vᵀ, W_U the tapered double
    sum over U's orthonormal columns (well scaled, where J's columns may span decades), and
    F = V σ⁻¹ K with K·Kᵀ = W_U (its eigenvalues that rounding leaves below 0 cut: the sum
    is positive semi-definite, the Bartlett taper's spectrum being non-negative).

    Args:
        jacobian: ``[M, P]`` dr/dtheta. residual: ``[M]``.
        channels: r holds this many measured signals of M / channels samples each, stacked
            and aligned in time (a closed-loop fit's output and error). Their auto- and
            cross-correlations both enter: R(k) is the channels' covariance matrix at lag k,
            as in Morelli & Klein's multi-output form, since one noise drives them all.
        lags: Bartlett window length; None: :func:`default_lags` of the samples fitted per
            channel (those with a non-zero residual).
        n_linear: linear parameters projected out (for the dof of the variance).
        n_residuals: residuals fitted, for that dof (as in :func:`cramer_rao`); None: M.
    """
    J = np.asarray(jacobian, float)
    r = np.asarray(residual, float)
    m, p = J.shape
    if m % channels:
        raise ValueError(f"{m} residuals do not split into {channels} channels of equal length")
    length = m // channels
    U, inverse_s, V = kept_svd(J) if svd is None else svd
    rs, Us = r.reshape(channels, length), U.reshape(channels, length, p)
    fitted = m if n_residuals is None else int(n_residuals)
    dof_scale = fitted / max(fitted - p - n_linear, 1)
    used = max(int(np.max(np.count_nonzero(rs, axis=1))), 1)  # zero-weighted samples carry r = 0 exactly
    n_lags = default_lags(used) if lags is None else int(lags)
    size = _fft_size(length)
    lag = np.minimum(np.arange(size), size - np.arange(size))
    taper = np.clip(1.0 - lag / n_lags, 0.0, None) * dof_scale / used
    spectrum_r = np.fft.rfft(rs, size, axis=1)  # [channels, freqs]
    spectrum_U = np.fft.rfft(Us, size, axis=1)  # [channels, freqs, P]
    # R_cd(k) = Σ_t r_c,t+k r_d,t / used, tapered; Σ_ij U_ci R_cd(i - j) U_dj = (1/size) Σ_f
    # conj(Û_cf) S_cd,f Û_df over the full circle, whose f and -f terms are conjugate
    cross = np.fft.irfft(spectrum_r[:, None] * np.conj(spectrum_r[None, :]), size, axis=-1)
    spectrum = np.fft.rfft(cross * taper, size, axis=-1)  # [channels, channels, freqs]
    weights = np.full(spectrum_U.shape[1], 2.0)
    weights[0] = 1.0
    if size % 2 == 0:
        weights[-1] = 1.0
    middle = np.real(np.einsum("f,cdf,cfa,dfb->ab", weights, spectrum, np.conj(spectrum_U), spectrum_U)) / size
    eigenvalues, vectors = np.linalg.eigh(0.5 * (middle + middle.T))
    return V @ (inverse_s[:, None] * vectors * np.sqrt(np.clip(eigenvalues, 0.0, None)))


def undetermined(jacobian, svd=None) -> np.ndarray:
    """``[P]`` bool: parameters with a share in the null space of J (the singular values
    :func:`kept_svd` cuts), which the data do not fix: their variance is infinite, where the
    pseudo-inverse would put 0."""
    _, inverse_s, V = kept_svd(jacobian) if svd is None else svd
    return np.sum(V[:, inverse_s == 0] ** 2, axis=1) > NULL_SHARE


def correlation(covariance):
    """Correlation matrix of a covariance (NaN in the rows and columns of a variance that is
    not positive and finite)."""
    covariance = np.asarray(covariance, float)
    variance = np.diag(covariance)
    sd = np.sqrt(np.where(np.isfinite(variance) & (variance > 0), variance, np.nan))
    return covariance / np.outer(sd, sd)
