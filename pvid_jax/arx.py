"""ARX least squares (the seed's NIPIP): Table 1 structures 1-8 with the bias B of Eq. (15).

Model, per run, with y the output and u the input sampled at T = dt s:

    y_n = a_1 y_{n-1} + ... + a_na y_{n-na} + b_1 u_{n-1} + ... + b_nb u_{n-nb} + B

(entry 2 fixes a_1 = 1 and writes its input coefficient as b_1 T, so b_1 = K in 1/s).
The coefficients minimise sum (y_n - yhat_n)^2 over every row n whose samples
y_{n-L..n}, u_{n-L..n} (L = max(na, nb)) are all real (mask). Each run is one float64
SVD least-squares solve; a batch of runs, and a sliding window (another mask), are
``jax.vmap`` axes over that solve, so a run's result never depends on the batch.

The identified G(z) = (b_1 z^-1 + ...)/(1 - a_1 z^-1 - ...) is read in the frequency
domain through the w' transform (the seed's reading): the w' transfer function at j omega,
which equals G(e^{j Omega T}) with omega = (2/T) tan(Omega T/2) (Eq. 11).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from pvid_jax._numerics import check_dt, float64, on_padded_rows, whole_number
from pvid_jax._uncertainty import NULL_SHARE, information_criteria, profiled_log_likelihood
from pvid_jax.runs import DataError, Runs
from pvid_jax.sampled import table1, w_prime

__all__ = ["ArxFit", "ArxModel", "arx_model", "fit_arx"]

def _z_of_w_prime(omega, dt):
    """z = (1 + j omega T/2)/(1 - j omega T/2): the point of the unit circle read as w' = j omega."""
    w = 1j * np.asarray(omega, dtype=np.float64)
    return (1.0 + w * dt / 2.0) / (1.0 - w * dt / 2.0)


def _response_on_circle(a, b, z):
    """G(z) = sum b_i z^-i / (1 - sum a_i z^-i) for a [..., na], b [..., nb], z [freqs] -> [..., freqs]."""
    inverse = 1.0 / np.asarray(z)
    powers_a = inverse[:, None] ** np.arange(1, a.shape[-1] + 1)  # [freqs, na]
    powers_b = inverse[:, None] ** np.arange(1, b.shape[-1] + 1)
    numerator = np.einsum("...k,fk->...f", b.astype(complex), powers_b)
    denominator = 1.0 - np.einsum("...k,fk->...f", a.astype(complex), powers_a)
    return numerator / denominator


@dataclass(frozen=True, eq=False)
class ArxModel:
    """One identified ARX model G(z) = (b_1 z^-1 + ... + b_nb z^-nb)/(1 - a_1 z^-1 - ... - a_na z^-na).

    Attributes:
        a: ``[na]`` output coefficients; b: ``[nb]`` input coefficients (z-domain, so for
            Table 1 entry 2 this is b_1 T); dt: sample time in s; bias: B of Eq. (15).
    """

    a: np.ndarray
    b: np.ndarray
    dt: float
    bias: float = 0.0

    @property
    def numd(self) -> np.ndarray:
        """Numerator of G(z), descending powers of z (length max(na, nb) + 1, leading 0)."""
        n = max(len(self.a), len(self.b))
        return np.concatenate([[0.0], self.b, np.zeros(n - len(self.b))])

    @property
    def dend(self) -> np.ndarray:
        """Denominator of G(z), descending powers of z, dend[0] = 1."""
        n = max(len(self.a), len(self.b))
        return np.concatenate([[1.0], -self.a, np.zeros(n - len(self.a))])

    def w_prime(self):
        """(num, den) of the w' transfer function, descending powers of w' (rad/s)."""
        return w_prime(self.numd, self.dend, self.dt)

    def frequency_response(self, omega, *, plane: str = "w'") -> np.ndarray:
        """Complex response at omega (rad/s), the shape of ``omega``.

        plane="w'": the w' transfer function at w' = j omega (the seed's continuous
        reading, Eq. 11); plane="z": G(e^{j omega T}).
        """
        omega = np.asarray(omega, dtype=np.float64)
        if plane == "w'":
            z = _z_of_w_prime(omega.ravel(), self.dt)
        elif plane == "z":
            z = np.exp(1j * omega.ravel() * self.dt)
        else:
            raise ValueError(f"Unknown plane: {plane!r}. It needs to be one of [\"w'\", 'z']")
        return _response_on_circle(np.asarray(self.a, float), np.asarray(self.b, float), z).reshape(omega.shape)

    def crossover(self, *, plane: str = "w'") -> dict:
        """Crossover of G read in ``plane``: dict(wc rad/s, phase_margin_deg deg, tau_e s); NaN if none."""
        from pvid_jax.analysis import crossover_of

        if not (np.all(np.isfinite(self.a)) and np.all(np.isfinite(self.b))):
            return dict(wc=np.nan, phase_margin_deg=np.nan, tau_e=np.nan)
        # The z reading is periodic; stay below the Nyquist frequency pi/T.
        omega_max = 1e3 if plane == "w'" else 0.999 * np.pi / self.dt
        return crossover_of(lambda w: self.frequency_response(w, plane=plane), omega_max=omega_max)


def arx_model(a, b, *, dt: float, bias: float = 0.0) -> ArxModel:
    """An :class:`ArxModel` from coefficients of y_n = sum a_i y_{n-i} + sum b_i u_{n-i} + B.

    Args:
        a: ``[na]``; b: ``[nb]`` (nb >= 1); dt: sample time in s; bias: B.
    """
    a = np.atleast_1d(np.asarray(a, dtype=np.float64))
    b = np.atleast_1d(np.asarray(b, dtype=np.float64))
    if a.ndim != 1 or b.ndim != 1 or b.size == 0:
        raise ValueError(f"a and b must be 1-D with at least one b; got a shape {a.shape}, b shape {b.shape}")
    check_dt(dt)
    return ArxModel(a=a, b=b, dt=float(dt), bias=float(bias))


@dataclass(frozen=True, eq=False)
class ArxFit:
    """ARX least-squares results for a batch of runs.

    Shapes: ``[runs]`` per run, or ``[runs, windows]`` with a sliding window; ``a`` and
    ``b`` add a last axis of na and nb. Windows that do not lie wholly within a run's
    real samples hold NaN in the float fields (their integer counts, n_rows and rank, are
    what the rows inside the run give).

    Attributes:
        a: output coefficients (entry 2: all 1, fixed). b: input coefficients as Table 1
            writes them (entry 2: b_1 = K in 1/s; the z-numerator is b_1 T).
        bias: B of Eq. (15) (0 when fitted without bias), in output units.
        r2: Eq. (14) with the squares, 1 - sum (y - yhat)^2 / sum y^2, yhat the
            one-step regression prediction, over the rows used.
        condition_number: 2-norm condition number (largest/smallest singular value) of
            the observation matrix of the rows used (bias column included).
        n_rows: number of regression rows used.
        stderr: ``[..., coefficients]`` standard errors of the free a's, the b's (as Table 1
            writes them) and B, in that order: the diagonal of s²·(XᵀX)⁻¹, s² the squared
            errors over n_rows less the coefficients (white equation errors assumed); inf for
            the coefficients that a rank-deficient observation matrix leaves undetermined
            (those with a share in its null space).
        rank: numerical rank of that observation matrix (singular values above
            max(rows used, columns)·eps of the largest, as numpy.linalg.matrix_rank). Below
            ``n_estimated`` the input does not excite the structure: the coefficients are then the minimum-norm solution, not
            determined by the data.
        residual_variance: mean square of the one-step prediction errors over the rows used
            (output units², the maximum-likelihood variance).
        log_likelihood: Gaussian log-likelihood of those errors at that variance,
            -n_rows/2·(log(2π·residual_variance) + 1). n_estimated: coefficients estimated
            per run (the free a's, the b's and B).
        aic, bic: -2·log_likelihood + 2·n_estimated (Akaike) and + n_estimated·log(n_rows)
            (Schwarz); fpe: Akaike's final prediction error, residual_variance·(1 + d/N)/(1 - d/N)
            (d = n_estimated, N = n_rows; MATLAB's ``fpe``). Lower is better. They compare
            entries fitted to the same rows: fit each with the same ``first_row`` (3, Table 1's
            largest lag). They do not compare with :func:`~pvid_jax.fit_oe`'s, which fit other
            samples and errors.
        first_row: the first sample of each run (or window) fitted as a regression target.
        entry: Table 1 entry; dt: sample time in s; names, conditions: per run.
        window_start: ``[windows]`` start sample of each window, or None.
        window_length: samples per window, or None.
    """

    a: np.ndarray
    b: np.ndarray
    bias: np.ndarray
    r2: np.ndarray
    condition_number: np.ndarray
    n_rows: np.ndarray
    stderr: np.ndarray
    rank: np.ndarray
    residual_variance: np.ndarray
    log_likelihood: np.ndarray
    n_estimated: int
    aic: np.ndarray
    bic: np.ndarray
    fpe: np.ndarray
    first_row: int
    entry: int
    dt: float
    names: tuple[str, ...] = ()
    conditions: tuple[str, ...] = ()
    window_start: np.ndarray | None = None
    window_length: int | None = None

    @property
    def z_b(self) -> np.ndarray:
        """Input coefficients of G(z) (entry 2: b_1 T), same shape as ``b``."""
        return self.b * self.dt if table1(self.entry).b_times_dt else self.b

    def model_for(self, run: int, window: int | None = None) -> ArxModel:
        """The :class:`ArxModel` of one run (and one window when fitted with a window)."""
        index = (run,) if window is None else (run, window)
        if (self.window_start is None) != (window is None):
            raise ValueError("give a window index exactly when the fit has a sliding window")
        return ArxModel(a=self.a[index], b=self.z_b[index], dt=self.dt, bias=float(self.bias[index]))

    def models(self) -> list:
        """One :class:`ArxModel` per run (a list of lists over windows with a sliding window)."""
        if self.window_start is None:
            return [self.model_for(i) for i in range(self.a.shape[0])]
        return [[self.model_for(i, k) for k in range(self.a.shape[1])] for i in range(self.a.shape[0])]

    def frequency_response(self, omega, *, plane: str = "w'") -> np.ndarray:
        """Complex responses ``[runs, freqs]`` (or ``[runs, windows, freqs]``) at omega (rad/s)."""
        omega = np.atleast_1d(np.asarray(omega, dtype=np.float64))
        if plane == "w'":
            z = _z_of_w_prime(omega, self.dt)
        elif plane == "z":
            z = np.exp(1j * omega * self.dt)
        else:
            raise ValueError(f"Unknown plane: {plane!r}. It needs to be one of [\"w'\", 'z']")
        return _response_on_circle(self.a, self.z_b, z)

    def crossover(self, *, plane: str = "w'") -> dict:
        """dict of ``[runs]`` (or ``[runs, windows]``) arrays: wc (rad/s), phase_margin_deg, tau_e (s)."""
        shape = self.a.shape[:-1]
        count = int(np.prod(shape))
        a_rows = self.a.reshape(count, self.a.shape[-1])  # explicit count: entry 1 has no a's
        b_rows = self.z_b.reshape(count, self.b.shape[-1])
        flat = [ArxModel(a=a, b=b, dt=self.dt).crossover(plane=plane) for a, b in zip(a_rows, b_rows)]
        return {key: np.array([c[key] for c in flat]).reshape(shape) for key in ("wc", "phase_margin_deg", "tau_e")}


def _fit_one(y, u, sample_mask, target_mask, *, n_a, n_b, integrator, b_scale, bias):
    """Least-squares ARX of one run: y, u, sample_mask, target_mask ``[samples]`` -> (theta,
    r2, cond, rows, sum of squared errors, rank of the observation matrix, diag of (XᵀX)⁻¹).

    theta = [a free..., b..., B?]. A row n is used where the samples n-L..n are all real and
    target_mask[n]; the others are zeroed, which removes them from the normal equations and
    leaves the singular values of the used rows unchanged.
    """
    lag = max(n_a, n_b)
    n = y.shape[0]
    rows = n - lag

    def delayed(x, i):  # x_{n-i} for the rows n = lag..n-1 (static slice)
        return x[lag - i:lag - i + rows]

    valid = delayed(target_mask, 0)
    for i in range(lag + 1):
        valid = valid & delayed(sample_mask, i)
    target = y[lag:]
    known = delayed(y, 1) if integrator else jnp.zeros(rows)  # entry 2's fixed a_1 = 1
    columns = [delayed(y, i) for i in range(1, n_a + 1) if not integrator]
    columns += [b_scale * delayed(u, i) for i in range(1, n_b + 1)]
    if bias:
        columns.append(jnp.ones(rows))
    weight = valid.astype(y.dtype)
    regressors = jnp.stack(columns, axis=1) * weight[:, None]
    rhs = (target - known) * weight
    left, singular, right_t = jnp.linalg.svd(regressors, full_matrices=False)
    # numpy's matrix_rank tolerance over the rows used, not the batch's padded length
    cutoff = singular[0] * jnp.finfo(y.dtype).eps * jnp.maximum(jnp.sum(valid), regressors.shape[1])
    safe = jnp.where(singular > cutoff, singular, 1.0)
    theta = right_t.T @ jnp.where(singular > cutoff, (left.T @ rhs) / safe, 0.0)
    prediction = regressors @ theta + known
    residual = (target - prediction) * weight
    r2 = 1.0 - jnp.sum(residual**2) / jnp.sum((target * weight) ** 2)
    condition = singular[0] / singular[-1]
    # diag (XᵀX)⁻¹ from the SVD: the coefficients' variances per unit error variance; infinite
    # for a coefficient with a share in the null space (rank deficient: the data do not fix it)
    unit_variance = jnp.sum(right_t**2 * jnp.where(singular > cutoff, 1.0 / safe**2, 0.0)[:, None], axis=0)
    undetermined = jnp.sum(right_t**2 * (singular <= cutoff)[:, None], axis=0) > NULL_SHARE
    unit_variance = jnp.where(undetermined, jnp.inf, unit_variance)
    return theta, r2, condition, jnp.sum(valid), jnp.sum(residual**2), jnp.sum(singular > cutoff), unit_variance


@functools.partial(jax.jit, static_argnames=("n_a", "n_b", "integrator", "b_scale", "bias"))
def _fit_batch(y, u, masks, targets, *, n_a, n_b, integrator, b_scale, bias):
    """vmap over runs of a vmap over windows: y, u ``[runs, samples]``, masks and targets
    ``[runs, windows, samples]``."""
    one = functools.partial(_fit_one, n_a=n_a, n_b=n_b, integrator=integrator, b_scale=b_scale, bias=bias)
    over_windows = jax.vmap(one, in_axes=(None, None, 0, 0))
    return jax.vmap(over_windows)(y, u, masks, targets)


def fit_arx(runs: Runs, *, entry: int = 8, bias: bool = True, window: tuple[int, int] | None = None,
            first_row: int | None = None) -> ArxFit:
    """Fit Table 1 structure ``entry`` to every run by least squares (the seed's NIPIP).

    Args:
        runs: :class:`~pvid_jax.runs.Runs`; input u and output y ``[runs, samples]``, dt in s.
        entry: Table 1 entry 1-8 (8 subsumes the others).
        bias: include the bias B of Eq. (15).
        window: ``(length, step)`` in samples for a sliding-window fit: windows start at
            0, step, 2 step, ... while they fit in the longest run; each window uses the rows
            whose samples lie inside it. Results gain a windows axis.
        first_row: the first sample of each run (or window) fitted as a regression target;
            None: the entry's own lag, max(na, nb). Entries fitted with the same first_row
            (at least each one's lag; 3 covers Table 1) are fitted to the same rows, so their
            ``aic``, ``bic`` and ``fpe`` compare.

    Returns:
        :class:`ArxFit`.

    Raises:
        DataError: a run has too few real samples for the structure (the run is named).
    """
    structure = table1(entry)
    if not isinstance(bias, (bool, np.bool_)):
        raise ValueError(f"bias must be True or False; got {bias!r}")
    integrator = structure.fixed_a is not None
    n_free_a = 0 if integrator else structure.n_a
    n_params = n_free_a + structure.n_b + int(bias)
    lag = max(structure.n_a, structure.n_b)
    first = lag if first_row is None else first_row
    if not (isinstance(first, (int, np.integer)) and first >= lag):
        raise ValueError(f"first_row must be an integer of at least Table 1 entry {entry}'s lag {lag}; got {first_row!r}")
    first = int(first)
    lengths = runs.lengths
    for name, length in zip(runs.names, lengths):
        if length - first <= n_params:  # no residual degree of freedom: no error variance, no standard errors
            raise DataError(
                f"run {name!r}: {length} real samples give {max(length - first, 0)} regression rows from sample "
                f"{first}; Table 1 entry {entry} {'with' if bias else 'without'} bias needs more than {n_params}"
            )
    mask = runs.mask
    samples = np.arange(runs.n_samples)
    if window is None:
        starts = None
        masks = mask[:, None, :]
    else:
        if not (np.shape(window) == (2,) and all(whole_number(v) for v in window)):
            raise ValueError(f"window=(length, step) must be two whole numbers of samples; got {window!r}")
        length, step = (int(v) for v in window)
        if length - first <= n_params or step < 1 or length > runs.n_samples:
            raise ValueError(
                f"window=(length, step) must have length - {first} > {n_params} (entry {entry}, first_row "
                f"{first}), step >= 1 and length <= {runs.n_samples} samples; got {window!r}"
            )
        starts = np.arange(0, runs.n_samples - length + 1, step)
        inside = (samples[None, :] >= starts[:, None]) & (samples[None, :] < starts[:, None] + length)
        masks = mask[:, None, :] & inside[None, :, :]
    targets = samples[None, None, :] >= (first if starts is None else starts[None, :, None] + first)
    targets = np.broadcast_to(targets, masks.shape)
    with float64():
        theta, r2, condition, n_rows, squares, rank, unit_variance = on_padded_rows(
            lambda y, u, m, t: _fit_batch(y, u, m, t, n_a=structure.n_a, n_b=structure.n_b, integrator=integrator,
                                          b_scale=runs.dt if structure.b_times_dt else 1.0, bias=bias),
            runs.output, runs.input, masks, targets)
    if window is not None:
        # Every window has the same length: one reaching past a run's real samples is NaN.
        complete = np.array([[mask[i, s:s + length].all() for s in starts] for i in range(runs.n_runs)])
        theta = np.where(complete[..., None], theta, np.nan)
        r2 = np.where(complete, r2, np.nan)
        condition = np.where(complete, condition, np.nan)
        squares = np.where(complete, squares, np.nan)
    else:
        theta, r2, condition, n_rows, squares, rank, unit_variance = (
            v[:, 0] for v in (theta, r2, condition, n_rows, squares, rank, unit_variance))
    if integrator:
        a = np.broadcast_to(np.asarray(structure.fixed_a), theta.shape[:-1] + (structure.n_a,)).copy()
        a = np.where(np.isnan(theta[..., :1]), np.nan, a)
    else:
        a = theta[..., :n_free_a]
    b = theta[..., n_free_a:n_free_a + structure.n_b]
    bias_values = theta[..., -1] if bias else np.where(np.isnan(theta[..., 0]), np.nan, 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):  # a window past a run's end has no rows: NaN
        variance = squares / n_rows
        stderr = np.sqrt(unit_variance * (squares / np.maximum(n_rows - n_params, 1))[..., None])
        log_likelihood = profiled_log_likelihood(variance, n_rows)
        aic, bic = information_criteria(log_likelihood, n_params, n_rows)
        fpe = variance * (1.0 + n_params / n_rows) / (1.0 - n_params / n_rows)
    return ArxFit(
        a=a, b=b, bias=bias_values, r2=r2, condition_number=condition, n_rows=n_rows,
        stderr=stderr, rank=rank, residual_variance=variance, log_likelihood=log_likelihood, n_estimated=n_params,
        aic=aic, bic=bic,
        fpe=fpe, first_row=first,
        entry=entry, dt=runs.dt, names=runs.names, conditions=runs.conditions,
        window_start=starts, window_length=None if window is None else length,
    )
