"""Float64 without touching the user's global JAX configuration.

Near-integrator poles make the ARX normal equations and the matrix exponentials
of the delay discretisation ill-conditioned in float32. The fits and their results'
methods run their JAX code inside :func:`float64`, a context that enables x64 for its
own duration only and restores the caller's setting on exit (the low-level ``delay``
functions run in the caller's context and refuse float32).
Results are returned as NumPy float64 arrays.

Also the batch padding of the compiled programs, and the checks of counts and sample times
that several modules share.
"""

from __future__ import annotations

import contextlib
import math
import numbers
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


def finite_real(value) -> bool:
    """Whether value is a finite real scalar (a Python or NumPy number, not a bool or a string):
    the test of the tolerances and times given as numbers; a 0-d array is read as its value."""
    if np.ndim(value) == 0 and hasattr(value, "item"):  # NumPy and JAX scalars and 0-d arrays
        value = value.item()
    return isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(value)


def whole_number(value, least: int | None = None) -> bool:
    """Whether value is a whole number (a Python or NumPy scalar or a 0-d array, not a bool),
    at least ``least`` when given: the one test of every count and sample-number argument."""
    if np.ndim(value) != 0:
        return False
    value = value.item() if hasattr(value, "item") else value  # NumPy and JAX scalars and 0-d arrays
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value):
        return False
    return value == int(value) and (least is None or value >= least)


def check_dt(dt, error: type[Exception] = ValueError) -> None:
    """Refuse (raising ``error``) a sample time that is not a finite real scalar > 0 (s): the one
    test of every dt argument (a string or a bool is no time)."""
    if not (finite_real(dt) and dt > 0):
        raise error(f"dt must be a positive number of seconds, got {dt!r}")


def padded_size(n: int) -> int:
    """``n`` rounded up to a power of two (at least 2) up to 16, then to a multiple of 16: the
    runs per call the solver's pool is compiled for, so that nearby numbers of runs share it
    (its lanes are a fixed number whatever the runs, so this sets no row's arithmetic)."""
    return max(2, 1 << (n - 1).bit_length()) if n <= 16 else -(-n // 16) * 16


def padded_rows(x, count: int):
    """The first ``count`` rows of x (a NumPy array), those past its end repeats of its last row:
    padding that keeps a call's shapes (the copies' results are dropped)."""
    x = np.asarray(x)
    return x[np.minimum(np.arange(count), len(x) - 1)]


ROW_CHUNK = 16
"""Rows per call of :func:`on_padded_rows`: every run goes through a program of this many
rows, whatever its batch. XLA compiles batches of other sizes differently: the start fit's
program gave the same run results 1 ulp apart in 2-5 rows and in 6 or more (a review's seed
loop, 2026-12-22), which the output-error fit carries along its flat valleys. (8 rows made
the campaign's start fit about 0.2 s slower than one call of 48; 16 about as fast.)"""


def on_padded_rows(fn, *rows):
    """``fn(*rows)`` called on :data:`ROW_CHUNK` rows at a time of the arrays ``rows`` (same
    first axis, n), the last call's padded by repeats of the last row, and the padding's
    outputs dropped (NumPy arrays). For functions whose rows are independent (vmapped): a
    row's result is then the same bits in any batch."""
    n = len(rows[0])
    padded = [padded_rows(x, -(-n // ROW_CHUNK) * ROW_CHUNK) for x in rows]
    calls = [fn(*(x[k:k + ROW_CHUNK] for x in padded)) for k in range(0, len(padded[0]), ROW_CHUNK)]
    return jax.tree.map(lambda *parts: np.concatenate([np.asarray(v) for v in parts])[:n], *calls)
