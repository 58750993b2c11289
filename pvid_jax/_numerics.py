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

try:  # public since jax 0.7; older releases keep it in jax.experimental
    _enable_x64 = jax.enable_x64
except AttributeError:  # pragma: no cover
    from jax.experimental import enable_x64 as _enable_x64


@contextlib.contextmanager
def float64() -> Iterator[None]:
    """Run the enclosed JAX code in float64, leaving the global setting as it was."""
    with _enable_x64(True):
        yield
