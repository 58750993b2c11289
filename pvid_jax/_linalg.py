"""Small dense linear algebra and linear recurrences in plain XLA operations (no LAPACK or
FFT custom calls).

Why: inside the batched solver loops, jaxlib 0.10's CPU custom calls (the batched triangular
solve behind ``jnp.linalg.solve`` and ``jax.scipy.linalg.expm``, and the FFT) fan their batch
out over the same thread pool they run on, and the process then deadlocks. These versions are
loops of matrix-vector products over static sizes: differentiable in both modes, batchable,
and fast for the sizes used here (n <= ~20).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

_TAYLOR_DEGREE = 18  # remainder 1/19! ~ 8e-18 for a scaled norm <= 1
_MAX_SQUARINGS = 24  # norms up to 2^24: far beyond any physical model here
SCAN_UNROLL = 8  # steps of a short recurrence per XLA loop iteration: an iteration costs more than a step


@jax.jit  # compiled once per shape: eager callers do not re-trace the loops
def cholesky_factor(A):
    """The lower Cholesky factor L of a symmetric positive definite ``A [n, n]`` (A = L Lᵀ)."""
    n = A.shape[0]
    index = jnp.arange(n)

    def factor(j, L):
        v = A[:, j] - L @ L[j, :]  # columns >= j of L are still zero
        d = jnp.sqrt(jnp.maximum(v[j], jnp.finfo(A.dtype).tiny))
        column = jnp.where(index > j, v / d, jnp.where(index == j, d, 0.0))
        return L + column[:, None] * (index == j)[None, :]

    return jax.lax.fori_loop(0, n, factor, jnp.zeros_like(A))


@jax.jit
def factored_solve(L, b):
    """Solve L Lᵀ x = b for the factor L of :func:`cholesky_factor` and ``b`` ``[n]`` or
    ``[n, k]`` (k right-hand sides at once: one factorisation serves them all)."""
    n = L.shape[0]
    index = jnp.arange(n).reshape((n,) + (1,) * (b.ndim - 1))
    diagonal = jnp.diagonal(L)

    def forward(j, y):  # L y = b
        return y + (index == j) * (b[j] - L[j, :] @ y) / diagonal[j]

    def backward(k, x):  # Lᵀ x = y
        j = n - 1 - k
        return x + (index == j) * (y[j] - L[:, j] @ x) / diagonal[j]

    y = jax.lax.fori_loop(0, n, forward, jnp.zeros_like(b))
    return jax.lax.fori_loop(0, n, backward, jnp.zeros_like(b))


@jax.jit
def cholesky_solve(A, b):
    """Solve A x = b for symmetric positive definite ``A [n, n]``, ``b`` ``[n]`` or ``[n, k]``."""
    return factored_solve(cholesky_factor(A), b)


def _scaled_taylor(M):
    """(T, s): the degree-18 Taylor polynomial T of X = M / 2^s, ||X||_1 <= 1, so e^M = T^(2^s).

    By Paterson-Stockmeyer: X², X³, X⁴, then Horner in X⁴ (7 products instead of 18).
    """
    norm = jnp.max(jnp.sum(jnp.abs(M), axis=0))
    squarings = jnp.clip(jnp.ceil(jnp.log2(jnp.maximum(norm, 1e-300))), 0, _MAX_SQUARINGS).astype(jnp.int32)
    X = M * jnp.exp2(-squarings.astype(M.dtype))
    eye = jnp.eye(M.shape[0], dtype=M.dtype)
    X2 = X @ X
    powers = (eye, X, X2, X2 @ X)
    X4 = X2 @ X2
    coefficients = [1.0 / math.factorial(k) for k in range(_TAYLOR_DEGREE + 1)]
    groups = [coefficients[i:i + 4] for i in range(0, _TAYLOR_DEGREE + 1, 4)]
    T = None
    for group in reversed(groups):
        chunk = sum(c * P for c, P in zip(group, powers))
        T = chunk if T is None else chunk + X4 @ T
    return T, squarings


@jax.jit
def expm(M):
    """e^M by scaling and squaring (:func:`_scaled_taylor`), differentiable in both modes: the
    squarings run in a loop of _MAX_SQUARINGS trips, the unneeded ones masked (reverse mode
    needs a static trip count)."""
    T, squarings = _scaled_taylor(M)
    return jax.lax.fori_loop(0, _MAX_SQUARINGS, lambda i, E: jnp.where(i < squarings, E @ E, E), T)


@jax.jit
def expm_forward(M):
    """:func:`expm` with only the needed squarings (a loop of dynamic length; under vmap, the
    batch's largest count): forward mode and vmap, not reverse mode."""
    T, squarings = _scaled_taylor(M)
    return jax.lax.while_loop(lambda c: c[0] < squarings, lambda c: (c[0] + 1, c[1] @ c[1]), (jnp.int32(0), T))[1]


# ---------------------------------------------------------------------------------------------
# linear recurrences without an N-step loop
# ---------------------------------------------------------------------------------------------

def block_length(n_samples: int) -> int:
    """Samples per block of :func:`blocked_recurrence` for a record of ``n_samples``.

    A block costs L² products inside and one step of the sequential scan across blocks, so
    short blocks suit short records and long ones long records. Measured with six forward-mode
    tangents: 1026 samples x 32 lanes 4.7 ms at L = 16 against 6.2 ms at 32; 10 000 x 6 lanes
    5.4 against 6.2 ms; 100 000 x 1 lane 13.9 against 10.5 ms.
    """
    return 16 if int(n_samples) <= 16384 else 32


def matrix_power(Phi, k: int):
    """Φ^k for a static k >= 1 by repeated squaring."""
    result, power = None, Phi
    while k:
        if k & 1:
            result = power if result is None else result @ power
        k >>= 1
        if k:
            power = power @ power
    return result


def by_doubling(first, Phi, count: int):
    """``[count, ...]``: row k = first · Φ^k (rows k + 2^m = rows k · Φ^{2^m}; ~log2(count) products)."""
    rows, power = first, Phi
    while rows.shape[0] < count:
        rows = jnp.concatenate([rows, rows @ power], axis=0)
        power = power @ power
    return rows[:count]


def blocked_recurrence(Phi, head, sequence, Gamma, x0=None, direct=None):
    """C x_k + Dᵀ v_k, k = 0..N-1, for x_{k+1} = Φ x_k + Γᵀ v_k from x_0 = x0 (zero if None),
    D = ``direct`` ``[m]`` (zero if None), where
    the inputs are the taps of one sequence: v_k[t] = ``sequence``[k - t + m - 1], t < m
    (``sequence`` ``[N + m - 1]``, ``Gamma`` ``[m, n]``). In blocks of L = ``head.shape[0]``
    (normally :func:`block_length`) samples; ``head``: rows C Φ^k, k < L (:func:`by_doubling`).
    ``[N]``.

    Inside a block, C x_{b+k} = C Φ^k x_b + Σ_{i<k} C Φ^{k-1-i} Γᵀ v_{b+i}: the first L taps of
    the impulse response, summed over the taps that read the same sample, times a window of
    L + m - 1 samples; the direct term joins that kernel (it reads sample i = k). The
    block-start states follow x_{b+L} = Φ^L x_b + Σ_i Φ^{L-1-i} Γᵀ v_{b+i},
    a scan of N/L steps. Dense products only: no FFT (XLA's CPU FFT can deadlock its thread pool
    when batched in a loop, jaxlib 0.10) and no N-step sequential loop, which is slow on a CPU.
    The model enters only through L x (L + m - 1) and n x (L + m - 1) matrices, so a tangent in
    the model costs products of those with the samples, which have no tangent.
    """
    m = Gamma.shape[0]
    n_samples = sequence.shape[0] - m + 1
    n = Phi.shape[0]
    length = head.shape[0]
    blocks = -(-n_samples // length)
    width = length + m - 1
    padded = jnp.concatenate([sequence, jnp.zeros(blocks * length - n_samples, sequence.dtype)])
    windows = padded[length * jnp.arange(blocks)[:, None] + jnp.arange(width)[None, :]]  # [blocks, L + m - 1]
    # window position s holds v_{b+i}[t] for i = s + t - (m - 1)
    i = jnp.arange(width)[:, None] + jnp.arange(m)[None, :] - (m - 1)  # [s, t]
    t = jnp.broadcast_to(jnp.arange(m)[None, :], i.shape)
    k = jnp.arange(length)[:, None, None]
    impulse = head @ Gamma.T  # [L, m]: C Φ^j Γᵀ
    inside = (i >= 0) & (i < k)  # [L, s, t]
    kernel = jnp.where(inside, impulse[jnp.clip(k - 1 - i, 0, length - 1), t], 0.0)  # [L, s, t]
    if direct is not None:
        kernel = kernel + jnp.where(i == k, direct[t], 0.0)
    within = jnp.sum(kernel, axis=-1)  # [L, s]
    powers = by_doubling(jnp.eye(n, dtype=Phi.dtype)[None], Phi, length)  # Φ^k, k = 0..L-1
    block_power = powers[-1] @ Phi
    to_end = powers[::-1] @ Gamma.T  # [L, n, m]: Φ^{L-1-i} Γᵀ
    valid = (i >= 0) & (i < length)  # [s, t]
    end = jnp.sum(jnp.where(valid[:, :, None], to_end[jnp.clip(i, 0, length - 1), :, t], 0.0), axis=1)  # [s, n]
    carried = windows @ end  # [blocks, n]

    def step(x, g):
        return block_power @ x + g, x

    x0 = jnp.zeros(n, Phi.dtype) if x0 is None else x0
    _, starts = jax.lax.scan(step, x0, carried, unroll=SCAN_UNROLL)  # x at each block start
    out = starts @ head.T + windows @ within.T
    return out.reshape(-1)[:n_samples]
