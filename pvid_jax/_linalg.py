"""Small dense linear algebra in plain XLA operations (no LAPACK custom calls).

Why: inside the batched solver loops, jaxlib 0.10's CPU custom calls (the batched triangular
solve behind ``jnp.linalg.solve`` and ``jax.scipy.linalg.expm``, and the FFT) fan their batch
out over the same thread pool they run on, and the process then deadlocks. These versions are
loops of matrix-vector products over static sizes: differentiable in both modes, batchable,
and fast for the sizes used here (n <= ~20).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

_TAYLOR_DEGREE = 18  # remainder 1/19! ~ 8e-18 for a scaled norm <= 1
_MAX_SQUARINGS = 24  # norms up to 2^24: far beyond any physical model here


@jax.jit  # compiled once per shape: eager callers do not re-trace the loops
def cholesky_solve(A, b):
    """Solve A x = b for symmetric positive definite ``A [n, n]``, ``b [n]`` (Cholesky)."""
    n = A.shape[0]
    index = jnp.arange(n)

    def factor(j, L):
        v = A[:, j] - L @ L[j, :]  # columns >= j of L are still zero
        d = jnp.sqrt(jnp.maximum(v[j], jnp.finfo(A.dtype).tiny))
        column = jnp.where(index > j, v / d, jnp.where(index == j, d, 0.0))
        return L + column[:, None] * (index == j)[None, :]

    L = jax.lax.fori_loop(0, n, factor, jnp.zeros_like(A))
    diagonal = jnp.diagonal(L)

    def forward(j, y):  # L y = b
        return y + (index == j) * (b[j] - L[j, :] @ y) / diagonal[j]

    def backward(k, x):  # L^T x = y
        j = n - 1 - k
        return x + (index == j) * (y[j] - L[:, j] @ x) / diagonal[j]

    y = jax.lax.fori_loop(0, n, forward, jnp.zeros_like(b))
    return jax.lax.fori_loop(0, n, backward, jnp.zeros_like(b))


@jax.jit
def expm(M):
    """e^M by a degree-18 Taylor polynomial of M / 2^s (||M / 2^s||_1 <= 1), squared s times."""
    norm = jnp.max(jnp.sum(jnp.abs(M), axis=0))
    squarings = jnp.clip(jnp.ceil(jnp.log2(jnp.maximum(norm, 1e-300))), 0, _MAX_SQUARINGS)
    scaled = M * jnp.exp2(-squarings)
    eye = jnp.eye(M.shape[0], dtype=M.dtype)

    def horner(k, E):  # E <- I + (scaled / k) E, k = degree .. 1
        return eye + (scaled @ E) / (_TAYLOR_DEGREE - k)

    E = jax.lax.fori_loop(0, _TAYLOR_DEGREE, horner, eye)

    def square(i, E):
        return jnp.where(i < squarings, E @ E, E)

    return jax.lax.fori_loop(0, _MAX_SQUARINGS, square, E)
