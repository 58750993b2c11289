"""Float64 without touching the user's global JAX configuration.

Near-integrator poles make the ARX normal equations and the matrix exponentials
of the delay discretisation ill-conditioned in float32. Every public entry point
of pvid_jax that runs JAX code does so inside :func:`float64`, a context that
enables x64 for its own duration only and restores the caller's setting on exit.
Results are returned as NumPy float64 arrays.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import jax
import numpy as np

try:  # public since jax 0.7; older releases keep it in jax.experimental
    _enable_x64 = jax.enable_x64
except AttributeError:  # pragma: no cover
    from jax.experimental import enable_x64 as _enable_x64


@contextlib.contextmanager
def float64() -> Iterator[None]:
    """Run the enclosed JAX code in float64, leaving the global setting as it was."""
    with _enable_x64(True):
        yield


def padded_size(n: int) -> int:
    """``n`` rounded up to a power of two up to 16, then to a multiple of 16: the batch sizes
    pvid_jax's batched programs are compiled for, so that nearby numbers of runs share them.
    (Coarser steps cost the start fit more: it computes its padding rows; 43 -> 64 rows took
    0.90 s against 0.70 s unpadded.)"""
    return 1 << (n - 1).bit_length() if n <= 16 else -(-n // 16) * 16


def padded_rows(x, count: int):
    """The first ``count`` rows of x (a NumPy array), those past its end repeats of its last row:
    padding that keeps a call's shapes (the copies' results are dropped)."""
    x = np.asarray(x)
    return x[np.minimum(np.arange(count), len(x) - 1)]


def on_padded_rows(fn, *rows):
    """``fn(*rows)`` with the arrays ``rows`` (same first axis, n) padded by repeats of their last
    row to :func:`padded_size` (n), and the padding's outputs dropped (NumPy arrays). For
    functions whose rows are independent (vmapped)."""
    n = len(rows[0])
    padded = [padded_rows(x, padded_size(n)) for x in rows]
    return jax.tree.map(lambda v: np.asarray(v)[:n], fn(*padded))
