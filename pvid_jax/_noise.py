"""Discrete noise models H(q) = C(q)/D(q) for the prediction-error (Box-Jenkins) fit.

The output-error fit minimises the prediction errors

    eps_k = H(q)^{-1} (y_k - yhat_k) = D(q)/C(q) (y_k - yhat_k),

with C(q) = 1 + c_1 q^-1 + ... + c_nc q^-nc and D(q) = 1 + d_1 q^-1 + ... + d_nd q^-nd
monic. Both are parametrised by reflection coefficients k_i = tanh(z_i) and the Levinson
step-up recursion, which maps every real z onto a polynomial with all roots strictly
inside the unit circle: H is then stable and minimum phase by construction, for any value
the optimiser tries, without clipping. z = 0 gives C = D = 1 (white residuals, plain
output error).

Names: ``None`` (output error), ``"ar:p"`` (D of degree p, C = 1: an AR noise model),
``"arma:p,q"`` (D of degree p, C of degree q).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from pvid_jax._linalg import SCAN_UNROLL


def parse_noise_model(noise_model) -> tuple[str, int, int]:
    """``None | "none" | "ar:p" | "arma:p,q"`` -> (kind, p, q) with p = deg D, q = deg C."""
    if noise_model is None or noise_model == "none":
        return ("none", 0, 0)
    text = str(noise_model)
    try:
        kind, orders = text.split(":", 1)
        if kind == "ar":
            p, q = int(orders), 0
        elif kind == "arma":
            p_text, q_text = orders.split(",")
            p, q = int(p_text), int(q_text)
        else:
            raise ValueError
    except ValueError:
        raise ValueError(
            f"Unknown noise_model: {noise_model!r}. It needs to be None, 'ar:p' or 'arma:p,q' "
            "(p, q whole numbers, e.g. 'ar:2', 'arma:2,2')"
        ) from None
    if p < 0 or q < 0 or p + q == 0:
        raise ValueError(f"noise_model {noise_model!r}: orders must be >= 0 and not both 0")
    return (kind, p, q)


def step_up(z):
    """Monic polynomial [1, a_1, ..., a_n] (in q^-1) with all roots inside the unit circle.

    Reflection coefficients k_i = tanh(z_i), |k_i| < 1; Levinson step-up:
    a^(m) = a^(m-1) + k_m · reverse(a^(m-1)), a^(m)_m = k_m.
    """
    z = jnp.asarray(z)
    poly = jnp.ones(1, dtype=z.dtype)
    for m in range(z.shape[0]):
        k = jnp.tanh(z[m])
        extended = jnp.concatenate([poly, jnp.zeros(1, dtype=z.dtype)])
        poly = extended + k * extended[::-1]
    return poly


def step_down(poly) -> np.ndarray:
    """Inverse of :func:`step_up` (NumPy): monic stable polynomial -> z = atanh(k)."""
    poly = np.asarray(poly, dtype=np.float64)
    z = []
    while poly.size > 1:
        k = poly[-1]
        if not abs(k) < 1:
            raise ValueError(f"polynomial {poly} has a root on or outside the unit circle")
        z.append(np.arctanh(k))
        poly = ((poly - k * poly[::-1]) / (1 - k * k))[:-1]
    return np.array(z[::-1])


def polynomials(noise, z_noise):
    """(C, D) monic polynomials in q^-1 from the noise parameters ``z_noise`` = [z_D..., z_C...]."""
    _, p, q = noise
    dtype = z_noise.dtype
    D = step_up(z_noise[:p]) if p else jnp.ones(1, dtype=dtype)
    C = step_up(z_noise[p:p + q]) if q else jnp.ones(1, dtype=dtype)
    return C, D


def whiten(noise, z_noise, columns):
    """Apply D(q)/C(q) along axis 0 of ``columns`` ``[samples, k]`` with zero initial conditions."""
    kind, p, q = noise
    if kind == "none":
        return columns
    C, D = polynomials(noise, z_noise)
    n = columns.shape[0]
    # FIR part D(q): sum_j d_j x_{t-j}, the record's past taken as zero
    filtered = columns * D[0]
    for j in range(1, p + 1):
        shifted = jnp.concatenate([jnp.zeros((j,) + columns.shape[1:], columns.dtype), columns[: n - j]], axis=0)
        filtered = filtered + D[j] * shifted
    if q == 0:
        return filtered
    # IIR part 1/C(q): e_t = w_t - sum_j c_j e_{t-j}; stable because C is minimum phase
    c = C[1:]

    def step(past, w):
        e = w - c @ past
        return jnp.concatenate([e[None], past[:-1]], axis=0), e

    _, out = jax.lax.scan(step, jnp.zeros((q,) + columns.shape[1:], columns.dtype), filtered, unroll=SCAN_UNROLL)
    return out


def n_noise_params(noise) -> int:
    return noise[1] + noise[2]
