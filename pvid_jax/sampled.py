"""Sampled-data conversion: ZOH H(s) -> G(z) (Eq. 5), Table 1, the w' transform and nu'.

Conventions: polynomials ``num``/``den`` are NumPy arrays in descending powers of s, z or
w' (the scipy convention); ``dt`` is the sample time T in s; ``omega`` is in rad/s.
Frequency responses are complex (absolute magnitude, phase in rad via ``np.angle``).

Eq. (5) of the seed: the least-squares identifier sees the continuous H(s) through a
zero-order hold, G(z) = Z[(1 - e^{-sT})/s * H(s)]. The w' transform (inverse Tustin),
w' = (2/T)(z - 1)/(z + 1), turns an identified G(z) back into a transfer function that
resembles H(s) well below the sampling frequency; on the unit circle z = e^{j omega T}
it maps to w' = j nu' with nu' = (2/T) tan(omega T / 2) (Eq. 11).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg

from pvid_jax._numerics import check_dt, whole_number

__all__ = [
    "TABLE1",
    "Table1Entry",
    "freqresp",
    "table1",
    "w_prime",
    "w_prime_frequency",
    "zoh",
]


def _as_poly(coefficients, name: str) -> np.ndarray:
    """A 1-D float64 polynomial with its leading zeros removed (at least one coefficient)."""
    p = np.atleast_1d(np.asarray(coefficients, dtype=np.float64))
    if p.ndim != 1 or p.size == 0:
        raise ValueError(f"{name} must be a 1-D sequence of polynomial coefficients, got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError(f"{name} has non-finite coefficients: {p}")
    nonzero = np.flatnonzero(p)
    return p[nonzero[0]:] if nonzero.size else np.zeros(1)


def _controllable_form(num: np.ndarray, den: np.ndarray):
    """State space (A [n,n], B [n], C [n], D) of a proper num/den in controllable canonical form."""
    if len(num) > len(den):
        raise ValueError(f"H(s) must be proper: numerator degree {len(num) - 1} > denominator degree {len(den) - 1}")
    num, den = num / den[0], den / den[0]
    n = len(den) - 1
    num = np.concatenate([np.zeros(n + 1 - len(num)), num])
    direct = num[0]
    # Strictly proper remainder: num - direct * den, of degree < n.
    remainder = (num - direct * den)[1:]
    A = np.zeros((n, n))
    if n:
        A[0, :] = -den[1:]
        A[1:, :-1] = np.eye(n - 1)
    B = np.zeros(n)
    if n:
        B[0] = 1.0
    return A, B, remainder, direct


def zoh(num, den, dt: float, *, delay_samples: int = 0):
    """Zero-order-hold equivalent G(z) of a continuous H(s) (Eq. 5).

    G(z) = Z[(1 - e^{-sT})/s * H(s)] * z^{-delay_samples}, computed from the state space
    of H(s) and one matrix exponential of the augmented matrix [[A, B], [0, 0]] T
    (Van Loan), which gives Phi = e^{AT} and Gamma = int_0^T e^{As} ds B. The denominator
    is the characteristic polynomial of Phi; the numerator is the denominator times the
    Markov parameters h_0 = D, h_k = C Phi^{k-1} Gamma (exact for a polynomial of degree n).

    Args:
        num, den: H(s), descending powers of s; must be proper.
        dt: sample time T in s.
        delay_samples: whole samples of extra delay z^{-d} (e.g. 1 for a biproper H(s)
            read by an ARX model whose first input lag is one sample).

    Returns:
        (numd, dend): G(z) in descending powers of z, of equal length n + 1 + d, with
        dend[0] = 1.
    """
    num = _as_poly(num, "num")
    den = _as_poly(den, "den")
    check_dt(dt)
    if not whole_number(delay_samples, 0):
        raise ValueError(f"delay_samples must be a whole number >= 0, got {delay_samples!r}")
    if not np.any(den):
        raise ValueError("den is identically zero")
    A, B, C, D = _controllable_form(num, den)
    n = A.shape[0]
    augmented = np.zeros((n + 1, n + 1))
    augmented[:n, :n] = A
    augmented[:n, n] = B
    exponential = scipy.linalg.expm(augmented * dt)
    Phi, Gamma = exponential[:n, :n], exponential[:n, n]
    dend = np.real(np.poly(np.linalg.eigvals(Phi))) if n else np.ones(1)
    markov = np.empty(n + 1)
    markov[0] = D
    state = Gamma.copy()
    for k in range(1, n + 1):
        markov[k] = C @ state
        state = Phi @ state
    # N(z) = D(z) G(z): the coefficient of z^{n-k} is sum_j d_j h_{k-j}, k = 0..n.
    numd = np.array([np.dot(dend[: k + 1], markov[k::-1]) for k in range(n + 1)])
    d = int(delay_samples)
    return np.concatenate([np.zeros(d), numd]), np.concatenate([dend, np.zeros(d)])


def w_prime(numd, dend, dt: float):
    """The w' transform (inverse Tustin) of G(z): substitute z = (1 + w T/2)/(1 - w T/2).

    Args:
        numd, dend: G(z) in descending powers of z.
        dt: sample time T in s.

    Returns:
        (num, den) in descending powers of w' (units of w' are rad/s, like s), scaled so
        that den[0] = 1. Evaluated at w' = j nu' with nu' = w_prime_frequency(omega, dt)
        it equals G(e^{j omega T}) exactly.
    """
    numd = _as_poly(numd, "numd")
    dend = _as_poly(dend, "dend")
    check_dt(dt)
    n = max(len(numd), len(dend)) - 1
    numd = np.concatenate([np.zeros(n + 1 - len(numd)), numd])
    dend = np.concatenate([np.zeros(n + 1 - len(dend)), dend])
    half = dt / 2.0
    plus = np.array([half, 1.0])  # 1 + w T/2, descending powers of w
    minus = np.array([-half, 1.0])  # 1 - w T/2

    def substitute(coefficients):
        # Multiply through by (1 - wT/2)^n: z^{n-k} -> (1 + wT/2)^{n-k} (1 - wT/2)^k.
        total = np.zeros(n + 1)
        for k, c in enumerate(coefficients):
            term = np.array([c])
            for _ in range(n - k):
                term = np.polymul(term, plus)
            for _ in range(k):
                term = np.polymul(term, minus)
            total = np.polyadd(total, term)
        return total

    num, den = _as_poly(substitute(numd), "num"), _as_poly(substitute(dend), "den")
    return num / den[0], den / den[0]


def w_prime_frequency(omega, dt: float):
    """nu' = (2/T) tan(omega T / 2) in rad/s (Eq. 11), the w'-plane frequency of omega (rad/s)."""
    check_dt(dt)
    omega = np.asarray(omega, dtype=np.float64)
    return (2.0 / dt) * np.tan(omega * dt / 2.0)


def freqresp(num, den, omega, *, tau: float = 0.0) -> np.ndarray:
    """H(j omega) e^{-j omega tau} of a continuous rational H = num/den (descending powers of s).

    Args:
        num, den: polynomials in s.
        omega: frequencies in rad/s, any shape.
        tau: pure delay in s.

    Returns:
        Complex response, the shape of ``omega``.
    """
    omega = np.asarray(omega, dtype=np.float64)
    s = 1j * omega
    return np.polyval(np.asarray(num, float), s) / np.polyval(np.asarray(den, float), s) * np.exp(-s * tau)


@dataclass(frozen=True)
class Table1Entry:
    """One row of the seed's Table 1: a z-plane ARX structure and the H(s) it comes from.

    Column 2: G(z) = (b_1 z^-1 + ... + b_nb z^-nb) / (1 - a_1 z^-1 - ... - a_na z^-na),
    the ARX model y_n = sum_i a_i y_{n-i} + sum_i b_i u_{n-i} (+ B, Eq. 15).
    Column 3: H(s), made by :meth:`continuous` from the named parameters; [zeta; omega]
    stands for s^2 + 2 zeta omega s + omega^2 (omega in rad/s).

    Attributes:
        entry: 1-8.
        n_a, n_b: numbers of a's and b's in column 2.
        fixed_a: a's that the structure fixes (entry 2: a_1 = 1, the integrator), else None.
        b_times_dt: True where column 2 writes b_1 T (entry 2), so b_1 = K in 1/s.
        delay_samples: whole-sample delay between column 3 and column 2. Column 2 always
            starts at z^-1, so a biproper H(s) (entries 1 and 6) appears as the ZOH of
            H(s) e^{-sT}; strictly proper H(s) has this lag from the hold itself.
        parameters: names of the column-3 parameters, in the order :meth:`continuous` takes.
        g_text, h_text: the columns as printed.
    """

    entry: int
    n_a: int
    n_b: int
    fixed_a: tuple[float, ...] | None
    b_times_dt: bool
    delay_samples: int
    parameters: tuple[str, ...]
    g_text: str
    h_text: str
    _make: Callable = field(default=None, repr=False, compare=False)

    def continuous(self, **params):
        """Column 3: (num, den) of H(s) in descending powers of s from the named parameters."""
        missing = set(self.parameters) - set(params)
        extra = set(params) - set(self.parameters)
        if missing or extra:
            raise ValueError(
                f"Table 1 entry {self.entry} takes parameters {self.parameters}; "
                f"missing {sorted(missing)}, unexpected {sorted(extra)}"
            )
        num, den = self._make(**params)
        return np.atleast_1d(np.asarray(num, float)), np.atleast_1d(np.asarray(den, float))

    def discrete(self, dt: float, **params):
        """Column 2 as implied by Eq. (5): (numd, dend) of ZOH[H(s)] z^{-delay_samples}."""
        num, den = self.continuous(**params)
        return zoh(num, den, dt, delay_samples=self.delay_samples)


def _quadratic(zeta, omega):
    """[zeta; omega] = s^2 + 2 zeta omega s + omega^2."""
    return [1.0, 2.0 * zeta * omega, omega**2]


TABLE1: dict[int, Table1Entry] = {
    e.entry: e
    for e in (
        Table1Entry(1, 0, 1, None, False, 1, ("K",), "b1 z^-1", "K",
                    lambda K: ([K], [1.0])),
        Table1Entry(2, 1, 1, (1.0,), True, 0, ("K",), "b1 T z^-1 / (1 - z^-1)", "K/s",
                    lambda K: ([K], [1.0, 0.0])),
        Table1Entry(3, 1, 1, None, False, 0, ("K", "a"), "b1 z^-1 / (1 - a1 z^-1)", "K a/(s + a)",
                    lambda K, a: ([K * a], [1.0, a])),
        Table1Entry(4, 2, 2, None, False, 0, ("K", "zeta", "omega"),
                    "(b1 z^-1 + b2 z^-2) / (1 - a1 z^-1 - a2 z^-2)", "K omega^2 / [zeta; omega]",
                    lambda K, zeta, omega: ([K * omega**2], _quadratic(zeta, omega))),
        Table1Entry(5, 2, 2, None, False, 0, ("K", "a", "zeta", "omega"),
                    "(b1 z^-1 + b2 z^-2) / (1 - a1 z^-1 - a2 z^-2)", "K (s + a) / [zeta; omega]",
                    lambda K, a, zeta, omega: ([K, K * a], _quadratic(zeta, omega))),
        Table1Entry(6, 1, 2, None, False, 1, ("K", "a", "b"),
                    "(b1 z^-1 + b2 z^-2) / (1 - a1 z^-1)", "K (s + a)/(s + b)",
                    lambda K, a, b: ([K, K * a], [1.0, b])),
        Table1Entry(7, 2, 2, None, False, 0, ("K", "a", "b"),
                    "(b1 z^-1 + b2 z^-2) / (1 - a1 z^-1 - a2 z^-2)", "K (s + a) / (s (s + b))",
                    lambda K, a, b: ([K, K * a], [1.0, b, 0.0])),
        Table1Entry(8, 3, 3, None, False, 0, ("K", "a", "b", "zeta", "omega"),
                    "(b1 z^-1 + b2 z^-2 + b3 z^-3) / (1 - a1 z^-1 - a2 z^-2 - a3 z^-3)",
                    "K (s + a) / ((s + b) [zeta; omega])",
                    lambda K, a, b, zeta, omega: ([K, K * a], np.polymul([1.0, b], _quadratic(zeta, omega)))),
    )
}


def table1(entry: int) -> Table1Entry:
    """The seed's Table 1 row ``entry`` (1-8)."""
    if isinstance(entry, bool) or entry not in TABLE1:  # True == 1 would pick entry 1
        raise ValueError(f"Unknown Table 1 entry: {entry!r}. It needs to be one of {sorted(TABLE1)}")
    return TABLE1[entry]
