"""Continuous-time model structures H(s)·e^{-tau s} for the output-error fit.

A :class:`Model` is a small immutable, hashable object holding only *structure*
(its name, parameter names, orders, integrator flag). Values live in arrays, so a
jitted fit compiles once per structure and never again when only data or values
change. Every model is a product of factors that are well conditioned on their own,

    H(s) = gain · N(s) · Π_i S_i(s),       N(s) = 1 + n_1 s + ... + n_m s^m,

with the sections S_i one of

- an integrator ``1/s``;
- a first-order lag ``b/(s + b)`` (unit gain at s = 0);
- a second-order lag ``wn²/(s² + 2 zeta wn s + wn²)`` (unit gain at s = 0).

The state-space realisation (:meth:`Model.state_space`) is the series connection of
the sections, each in a scaled form (a second-order section uses the states y and
ẏ/wn, so its entries are all of the size wn), with the numerator N(s) applied as an
output combination of the chain's derivatives (C_total = Σ_j n_j C A^j, exact because
the all-pole chain has relative degree n). No companion form is ever built, so poles
that are far apart (an integrator and a 10 rad/s neuromuscular mode) stay well
conditioned.

Parameters are reached through smooth transforms of an unconstrained vector ``z``
(:meth:`Model.to_physical`, :meth:`Model.to_unconstrained`); there is no clipping:

- ``"positive"``: p = exp(z), for gains, time constants, break frequencies, wn and zeta
  (so zeta > 0, any damping, over- or under-damped);
- ``"delay"``: tau = 0.1 s · softplus(z): positive and nearly linear above ~0.1 s (a constant
  gradient over the delays a pilot has, where exp's would grow with tau); below ~0.01 s it is
  exp-like, so tau -> 0 is approached, not reached (the fit flags such a delay, and its standard
  error is taken over tau itself, see ``fit_oe``);
- ``"real"``: p = z, for the coefficients of a user model's numerator (any sign).

A model fitted to samples at interval dt (:meth:`Model.sampled_at`, as ``fit_oe`` does) keeps
each second-order section's poles in the primary strip |Im s| < pi/dt: samples cannot tell
a mode from its aliases s + 2 pi j k/dt, and an undamped mode above the Nyquist frequency
would otherwise be free to fit a slow disturbance through its aliased free response. The
section is then reached through sigma = zeta·wn = exp(z_zeta) and
wn² = (sigma² + (pi/dt)²)·logistic(z_wn): any damping, any wn, damped frequency below pi/dt.

Names (:func:`get_model`):

- ``"crossover"``: wc/s · e^{-tau s};
- ``"crossover-nm"``: K wn²/(s (s² + 2 zeta wn s + wn²)) · e^{-tau s};
- ``"precision"``: Kp (TL s + 1)/(TI s + 1) · wn²/(s² + 2 zeta wn s + wn²) · e^{-tau s};
- ``"precision-k/s"``: the precision model times 1/s;
- ``"table1:N"``: the seed's Table 1 entry N (1-8), column 3, times e^{-tau s}, with the
  parameter names of :data:`pvid_jax.sampled.TABLE1` (K, a, b, zeta, omega);
- :func:`rational_model` for user-defined orders.

Units: s for time constants and tau, rad/s for frequencies (wc, wn, omega, a, b);
frequency responses are complex (absolute magnitude, phase in rad).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, replace

import jax
import jax.numpy as jnp
import numpy as np

from pvid_jax._numerics import check_dt, whole_number

__all__ = [
    "MODEL_NAMES",
    "Model",
    "get_model",
    "rational_model",
]

DELAY_SCALE = 0.1
"""Scale (s) of the delay transform tau = DELAY_SCALE · softplus(z)."""

MODEL_NAMES = ("crossover", "crossover-nm", "precision", "precision-k/s") + tuple(
    f"table1:{n}" for n in range(1, 9)
)

_TRANSFORMS = ("positive", "real", "delay")


def _forward(kind: str, z, xp=jnp):
    """The transform ``kind`` of z with the array module ``xp`` (jax.numpy, or NumPy outside a
    trace); softplus is written as logaddexp(z, 0), which is how jax.nn.softplus computes it."""
    if kind == "positive":
        return xp.exp(z)
    if kind == "delay":
        return DELAY_SCALE * xp.logaddexp(z, 0.0)
    return z


def _inverse(kind: str, p, name: str):
    p = np.asarray(p, dtype=np.float64)
    if kind == "positive":
        if np.any(~(p > 0)):
            raise ValueError(f"{name} must be > 0 (a positive parameter); got {p}")
        return np.log(p)
    if kind == "delay":
        if np.any(~(p > 0)):
            raise ValueError(f"the delay tau must be > 0 s for the softplus transform; got {p}")
        x = p / DELAY_SCALE
        # softplus^{-1}(x) = log(expm1(x)) = x + log(1 - e^{-x}), stable for large and small x
        return x + np.log(-np.expm1(-x))
    return p


def _strip_forward(z_wn, z_zeta, nyquist):
    """(wn, zeta) with sigma = zeta·wn = exp(z_zeta), wn² = (sigma² + nyquist²)·logistic(z_wn)."""
    log_wn = 0.5 * (jnp.logaddexp(2.0 * z_zeta, 2.0 * np.log(nyquist)) + jax.nn.log_sigmoid(z_wn))
    return jnp.exp(log_wn), jnp.exp(z_zeta - log_wn)


def _strip_inverse(wn, zeta, nyquist, names):
    wn, zeta = np.asarray(wn, dtype=np.float64), np.asarray(zeta, dtype=np.float64)
    if np.any(~(wn > 0)) or np.any(~(zeta > 0)):
        raise ValueError(f"{names[0]} and {names[1]} must be > 0; got {wn}, {zeta}")
    log_sigma = np.log(zeta * wn)
    log_ratio = 2.0 * np.log(wn) - np.logaddexp(2.0 * log_sigma, 2.0 * np.log(nyquist))
    if np.any(log_ratio >= 0):
        damped = wn * np.sqrt(np.clip(1.0 - zeta**2, 0.0, None))
        raise ValueError(f"{names[0]} = {wn}, {names[1]} = {zeta}: the damped frequency {damped} rad/s is not "
                         f"below the Nyquist frequency {nyquist} rad/s, where samples cannot place the mode")
    return log_ratio - np.log(-np.expm1(log_ratio)), log_sigma  # logit of the ratio, log sigma


# Section kinds of the all-pole chain: number of states and realisation.
_SECTION_ORDER = {"integrator": 1, "lag": 1, "second-order": 2}


def _section_matrices(kind: str, values):
    """(A, B, C) of one unit-gain section; second-order uses the states (y, ẏ/wn)."""
    if kind == "integrator":
        one = jnp.ones((1, 1))
        return jnp.zeros((1, 1)), jnp.ones(1), one[0]
    if kind == "lag":
        (b,) = values
        return -b * jnp.ones((1, 1)), b * jnp.ones(1), jnp.ones(1)
    wn, zeta = values
    A = jnp.array([[0.0, 1.0], [-1.0, -2.0 * zeta]]) * wn
    B = jnp.array([0.0, 1.0]) * wn
    C = jnp.array([1.0, 0.0])
    return A, B, C


def _section_polynomials(kind: str, values):
    """(num, den) of one section, descending powers of s."""
    if kind == "integrator":
        return jnp.ones(1), jnp.array([1.0, 0.0])
    if kind == "lag":
        (b,) = values
        return jnp.reshape(b, (1,)), jnp.stack([jnp.ones_like(b), b])
    wn, zeta = values
    return jnp.reshape(wn**2, (1,)), jnp.stack([jnp.ones_like(wn), 2.0 * zeta * wn, wn**2])


def _section_response(kind: str, values, s):
    if kind == "integrator":
        return 1.0 / s
    if kind == "lag":
        (b,) = values
        return b / (s + b)
    wn, zeta = values
    return wn**2 / (s**2 + 2.0 * zeta * wn * s + wn**2)


def _section_phase(kind: str, values, omega):
    """Continuous (unwrapped) phase in rad of a section at omega > 0 (rad/s)."""
    if kind == "integrator":
        return -0.5 * jnp.pi * jnp.ones_like(omega)
    if kind == "lag":
        (b,) = values
        return -jnp.arctan2(omega, b)
    wn, zeta = values
    # arg of wn² - ω² + 2jζwnω sweeps (0, π) continuously for ζ > 0
    return -jnp.arctan2(2.0 * zeta * wn * omega, wn**2 - omega**2)


PHASE_GRID = 2048
"""Points of :func:`_numerator_phase`'s unwrapping grid (log-spaced)."""


def _numerator_phase(numerator, omega):
    """Continuous angle (rad) of 1 + n_1 s + ... + n_m s^m at s = jω: unwrapped in ascending
    frequency along a log grid of :data:`PHASE_GRID` points from 1000 times below both its
    smallest possible root (Cauchy's bound |n_0| / (|n_0| + max |n_j|)) and omega, where the
    angle is 0, up to max omega, the requested points merged in. So a frequency's phase does
    not depend on which others are asked for (it did when only they were unwrapped: 30 rad/s
    came out 360 deg apart alone and among 0.1-30 rad/s), while no factor's angle moves by π
    between grid points, whose spacing the requested range sets (a zero pair damped less than
    about 0.01 can break that)."""
    coefficients = jnp.stack([jnp.asarray(c) for c in numerator])
    shape = jnp.shape(omega)
    omega = jnp.ravel(jnp.asarray(omega, dtype=coefficients.dtype))
    lowest_root = jnp.abs(coefficients[0]) / (jnp.abs(coefficients[0]) + jnp.max(jnp.abs(coefficients[1:])))
    low = 1e-3 * jnp.minimum(lowest_root, jnp.min(omega))
    grid = jnp.exp(jnp.linspace(jnp.log(low), jnp.log(jnp.max(omega)), PHASE_GRID))
    merged = jnp.concatenate([grid, omega])
    order = jnp.argsort(merged)
    angle = jnp.unwrap(jnp.angle(jnp.polyval(coefficients[::-1], 1j * merged[order])))
    return angle[jnp.argsort(order)][PHASE_GRID:].reshape(shape)


@dataclass(frozen=True)
class Model:
    """A continuous model structure H(s)·e^{-tau s}; static, hashable, values kept apart.

    Attributes:
        name: the model's name (``"crossover-nm"``, ``"table1:8"``, ``"rational(1,3,integrator)"``).
        param_names: parameter names in the order of the unconstrained vector z; the first
            is the gain, a positive factor of H(s) (the fit relies on it).
        transforms: per parameter, ``"positive"`` (exp), ``"delay"`` (0.1 s·softplus) or
            ``"real"`` (identity); with :attr:`nyquist` set, each (wn, zeta) pair of
            :attr:`second_order_pairs` takes the primary-strip transform instead.
        kind: internal family (``"crossover"``, ``"crossover-nm"``, ``"precision"``,
            ``"table1"``, ``"rational"``).
        entry: Table 1 entry (1-8) for kind ``"table1"``, else 0.
        n_zeros, n_poles: orders of the rational part (the integrator not counted in n_poles).
        integrator: whether H(s) contains a free 1/s.
        delay: whether e^{-tau s} is part of the model (a parameter ``tau``, s).
        nyquist: None, or pi/dt (rad/s) of the sampling the model is fitted at
            (:meth:`sampled_at`): its second-order sections then keep their damped
            frequency below it (the module's notes).
    """

    name: str
    param_names: tuple[str, ...]
    transforms: tuple[str, ...]
    kind: str
    entry: int = 0
    n_zeros: int = 0
    n_poles: int = 0
    integrator: bool = False
    delay: bool = True
    nyquist: float | None = None

    def sampled_at(self, dt: float) -> "Model":
        """This structure fitted to samples at interval dt (s): :attr:`nyquist` = pi/dt."""
        check_dt(dt)
        return replace(self, nyquist=float(np.pi / dt))

    # -- parameters -------------------------------------------------------------------
    @property
    def n_params(self) -> int:
        """Number of parameters (delay included)."""
        return len(self.param_names)

    @property
    def n_states(self) -> int:
        """Number of states of :meth:`state_space` (at least 1)."""
        return max(1, sum(_SECTION_ORDER[k] for k in self.section_kinds))

    @property
    def section_kinds(self) -> tuple[str, ...]:
        """Static kinds of the all-pole chain, in series order from the input."""
        kinds = []
        if self.integrator:
            kinds.append("integrator")
        if self.kind == "crossover-nm":
            kinds.append("second-order")
        elif self.kind == "precision":
            kinds += ["lag", "second-order"]
        elif self.kind == "table1":
            kinds += {1: [], 2: [], 3: ["lag"], 4: ["second-order"], 5: ["second-order"], 6: ["lag"],
                      7: ["lag"], 8: ["lag", "second-order"]}[self.entry]
        elif self.kind == "rational":
            kinds += ["second-order"] * (self.n_poles // 2) + ["lag"] * (self.n_poles % 2)
        return tuple(kinds)

    @property
    def n_integrators(self) -> int:
        """Number of free integrators (0 or 1)."""
        return int(self.integrator)

    @property
    def second_order_pairs(self) -> tuple[tuple[str, str], ...]:
        """(natural frequency, damping) parameter names of each second-order section."""
        if self.kind in ("crossover-nm", "precision"):
            return (("wn", "zeta"),)
        if self.kind == "table1":
            return (("omega", "zeta"),) if self.entry in (4, 5, 8) else ()
        if self.kind == "rational":
            return tuple((f"wn{i}", f"zeta{i}") for i in range(1, self.n_poles // 2 + 1))
        return ()

    def to_physical(self, z) -> dict:
        """Unconstrained ``z`` ``[n_params]`` -> dict name -> physical value (JAX, traceable)."""
        z = jnp.asarray(z)
        names = self.param_names
        strip = {}
        if self.nyquist is not None:
            for wn, zeta in self.second_order_pairs:
                strip[wn], strip[zeta] = _strip_forward(z[..., names.index(wn)], z[..., names.index(zeta)],
                                                        self.nyquist)
        return {name: strip[name] if name in strip else _forward(kind, z[..., i])
                for i, (name, kind) in enumerate(zip(names, self.transforms))}

    def to_unconstrained(self, params) -> np.ndarray:
        """dict name -> physical value (NumPy, broadcastable) -> ``z`` ``[..., n_params]``."""
        missing = [n for n in self.param_names if n not in params]
        if missing:
            raise ValueError(f"model {self.name!r} needs parameters {self.param_names}; missing {missing}")
        strip = {}
        if self.nyquist is not None:
            for wn, zeta in self.second_order_pairs:
                strip[wn], strip[zeta] = _strip_inverse(params[wn], params[zeta], self.nyquist, (wn, zeta))
        z = [strip[name] if name in strip else _inverse(kind, params[name], name)
             for name, kind in zip(self.param_names, self.transforms)]
        return np.stack(np.broadcast_arrays(*z), axis=-1)

    # -- factors ------------------------------------------------------------------------
    def factors(self, params):
        """(gain, numerator ascending [1, n_1, ...], section values) of H(s) (no delay).

        ``section values`` follows :attr:`section_kinds`: () for an integrator, (b,) for a
        lag, (wn, zeta) for a second-order section.
        """
        p = params
        one = jnp.ones_like(jnp.asarray(p[self.param_names[0]]))
        if self.kind == "crossover":
            return p["wc"], [one], [()]
        if self.kind == "crossover-nm":
            return p["K"], [one], [(), (p["wn"], p["zeta"])]
        if self.kind == "precision":
            values = [(1.0 / p["TI"],), (p["wn"], p["zeta"])]
            if self.integrator:
                values = [()] + values
            return p["Kp"], [one, p["TL"]], values
        if self.kind == "table1":
            K = p["K"]
            e = self.entry
            if e == 1:
                return K, [one], []
            if e == 2:
                return K, [one], [()]
            if e == 3:
                return K, [one], [(p["a"],)]
            if e == 4:
                return K, [one], [(p["omega"], p["zeta"])]
            if e == 5:
                return K * p["a"] / p["omega"] ** 2, [one, 1.0 / p["a"]], [(p["omega"], p["zeta"])]
            if e == 6:
                return K * p["a"] / p["b"], [one, 1.0 / p["a"]], [(p["b"],)]
            if e == 7:
                return K * p["a"] / p["b"], [one, 1.0 / p["a"]], [(), (p["b"],)]
            return (K * p["a"] / (p["b"] * p["omega"] ** 2), [one, 1.0 / p["a"]],
                    [(p["b"],), (p["omega"], p["zeta"])])
        # rational
        numerator = [one] + [p[f"n{j}"] for j in range(1, self.n_zeros + 1)]
        values = [()] if self.integrator else []
        for i in range(1, self.n_poles // 2 + 1):
            values.append((p[f"wn{i}"], p[f"zeta{i}"]))
        if self.n_poles % 2:
            values.append((p["p1"],))
        return p["K"], numerator, values

    # -- representations ------------------------------------------------------------------
    def state_space(self, params):
        """(A [n, n], B [n], C [n], D) of H(s) without the delay (JAX, traceable).

        Series connection of the scaled sections; the numerator N(s) enters as
        C = gain·Σ_j n_j C_chain A^j and D = gain·n_n C_chain A^{n-1} B when deg N = n.
        """
        gain, numerator, values = self.factors(params)
        kinds = self.section_kinds
        if not kinds:  # a static gain: one decoupled, unobservable dummy state
            return -jnp.ones((1, 1)), jnp.zeros(1), jnp.zeros(1), gain * numerator[0]
        blocks = [_section_matrices(k, v) for k, v in zip(kinds, values)]
        n = sum(b[0].shape[0] for b in blocks)
        A = jnp.zeros((n, n))
        B = jnp.zeros(n)
        start = 0
        previous = None
        for Ai, Bi, Ci in blocks:
            size = Ai.shape[0]
            A = A.at[start:start + size, start:start + size].set(Ai)
            if previous is None:
                B = B.at[start:start + size].set(Bi)
            else:
                prev_start, prev_C = previous
                A = A.at[start:start + size, prev_start:prev_start + prev_C.shape[0]].set(jnp.outer(Bi, prev_C))
            previous = (start, Ci)
            start += size
        C_chain = jnp.zeros(n).at[previous[0]:previous[0] + previous[1].shape[0]].set(previous[1])
        if len(numerator) - 1 > n:
            raise ValueError(f"model {self.name!r} is improper: {len(numerator) - 1} zeros, {n} poles")
        row = C_chain
        C = numerator[0] * row
        for j in range(1, len(numerator)):
            if j < n:
                row = row @ A
                C = C + numerator[j] * row
        D = jnp.zeros(())
        if len(numerator) - 1 == n:
            D = numerator[-1] * (row @ B)
            # the j = n term of C: C_chain A^n = (C_chain A^{n-1}) A
            C = C + numerator[-1] * (row @ A)
        return A, B, gain * C, gain * D

    def transfer_function(self, params):
        """(num, den) of H(s) without the delay, descending powers of s (JAX, traceable)."""
        gain, numerator, values = self.factors(params)
        num = jnp.stack([jnp.asarray(c) for c in numerator[::-1]]) * gain
        den = jnp.ones(1)
        for kind, v in zip(self.section_kinds, values):
            n_i, d_i = _section_polynomials(kind, v)
            num = jnp.convolve(num, n_i)
            den = jnp.convolve(den, d_i)
        return num, den

    def frequency_response(self, params, omega):
        """H(jω)·e^{-jωτ}, complex (absolute/rad), the shape of ``omega`` (rad/s)."""
        s = 1j * jnp.asarray(omega)
        gain, numerator, values = self.factors(params)
        response = gain * jnp.polyval(jnp.stack([jnp.asarray(c) for c in numerator[::-1]]), s)
        for kind, v in zip(self.section_kinds, values):
            response = response * _section_response(kind, v, s)
        if self.delay:
            response = response * jnp.exp(-s * params["tau"])
        return response

    def phase(self, params, omega):
        """Continuous phase (rad) of H(jω)·e^{-jωτ} at omega > 0 (rad/s), no 2π ambiguity.

        Sums the factors' own continuous angles (an integrator -π/2, a lag -atan2(ω, b), a
        second-order section in (-π, 0)); the numerator's angle is analytic up to degree 2
        and, for higher degrees, unwrapped along a dense grid (:func:`_numerator_phase`),
        whatever frequencies are asked for. K > 0, so the gain adds nothing.
        """
        omega = jnp.asarray(omega)
        gain, numerator, values = self.factors(params)
        total = jnp.zeros_like(omega)
        for kind, v in zip(self.section_kinds, values):
            total = total + _section_phase(kind, v, omega)
        if len(numerator) == 2:
            total = total + jnp.arctan(numerator[1] * omega)
        elif len(numerator) == 3:
            # arg of (1 - n2 ω²) + j n1 ω is continuous in ω unless n1 = 0 exactly
            total = total + jnp.arctan2(numerator[1] * omega, 1.0 - numerator[2] * omega**2)
        elif len(numerator) > 3:
            total = total + _numerator_phase(numerator, omega)
        if self.delay:
            total = total - omega * params["tau"]
        return total

    def delay_of(self, params):
        """The delay tau (s) of these params (0 for a model without a delay)."""
        return params["tau"] if self.delay else jnp.zeros(())

    def default_params(self, *, crossover: float = 2.0, magnitude: float = 1.0, tau: float = 0.15,
                       neuromuscular: float = 10.0) -> dict:
        """Plausible start values (NumPy floats) for a loop crossing near ``crossover`` (rad/s).

        Shape parameters get neutral values (lags and leads at the crossover frequency,
        second-order sections at ``neuromuscular`` rad/s with zeta = 0.5); the gain is then
        scaled so that |H(j·crossover)| = ``magnitude``.
        """
        wc = float(crossover)
        p = {}
        for name in self.param_names:
            if name == "tau":
                p[name] = float(tau)
            elif name in ("wn", "omega") or name.startswith("wn"):
                p[name] = float(neuromuscular)
            elif name.startswith("zeta"):
                p[name] = 0.5
            elif name in ("TL", "TI"):
                p[name] = 1.0 / wc
            elif name in ("a", "b", "p1"):
                p[name] = wc
            elif name.startswith("n") and name[1:].isdigit():
                p[name] = 0.0
            else:  # gains
                p[name] = 1.0
        with jax.enable_x64(True):
            value = float(_magnitude(self, {k: jnp.asarray(v) for k, v in p.items()}, wc))
        gain_name = self.param_names[0]
        p[gain_name] = p[gain_name] * float(magnitude) / value
        return p


@functools.partial(jax.jit, static_argnums=0)
def _magnitude(model: Model, params, omega):
    """|H(jω)| as one compiled program (op by op, a dozen small compilations per model)."""
    return jnp.abs(model.frequency_response(params, omega))


def rational_model(n_zeros: int, n_poles: int, *, integrator: bool = False, delay: bool = True) -> Model:
    """A user-defined rational model, optionally with an integrator and a delay.

        H(s) = K·(1 + n1 s + ... + n_m s^m) / ((s if integrator) · Π_i (s²/wn_i² + 2 zeta_i s/wn_i + 1)
               · (s/p1 + 1 if n_poles is odd)) · e^{-tau s}

    The poles (``n_poles`` of them, the integrator not counted) come in second-order
    sections with wn_i > 0 and zeta_i > 0 (so every pole is stable, real or complex) and,
    for an odd order, one real pole at -p1; the zeros are free (real coefficients n_j, s^j).
    K > 0 is the gain at s = 0 (the velocity gain with an integrator).

    Args:
        n_zeros: numerator degree m >= 0.
        n_poles: number of poles besides the integrator (>= 0).
        integrator: include a free 1/s.
        delay: include e^{-tau s} (parameter ``tau``, s).
    """
    if not (whole_number(n_zeros, 0) and whole_number(n_poles, 0)):
        raise ValueError(f"n_zeros and n_poles must be whole numbers >= 0; got {n_zeros!r}, {n_poles!r}")
    n_zeros, n_poles = int(n_zeros), int(n_poles)
    total = n_poles + int(bool(integrator))
    if n_zeros > total:
        raise ValueError(f"an improper model: {n_zeros} zeros but only {total} poles (integrator included)")
    names, kinds = ["K"], ["positive"]
    for j in range(1, n_zeros + 1):
        names.append(f"n{j}")
        kinds.append("real")
    for i in range(1, n_poles // 2 + 1):
        names += [f"wn{i}", f"zeta{i}"]
        kinds += ["positive", "positive"]
    if n_poles % 2:
        names.append("p1")
        kinds.append("positive")
    if delay:
        names.append("tau")
        kinds.append("delay")
    label = f"rational({n_zeros},{n_poles}{',integrator' if integrator else ''}{'' if delay else ',no-delay'})"
    return Model(name=label, param_names=tuple(names), transforms=tuple(kinds), kind="rational",
                 n_zeros=n_zeros, n_poles=n_poles, integrator=bool(integrator), delay=bool(delay))


def _table1_model(entry: int) -> Model:
    from pvid_jax.sampled import TABLE1  # the parameter names of column 3

    if entry not in TABLE1:
        raise ValueError(f"Unknown Table 1 entry: {entry!r}. It needs to be one of {sorted(TABLE1)}")
    names = tuple(TABLE1[entry].parameters) + ("tau",)
    kinds = tuple("delay" if n == "tau" else "positive" for n in names)
    n_zeros = {5: 1, 6: 1, 7: 1, 8: 1}.get(entry, 0)
    n_poles = {1: 0, 2: 0, 3: 1, 4: 2, 5: 2, 6: 1, 7: 1, 8: 3}[entry]
    return Model(name=f"table1:{entry}", param_names=names, transforms=kinds, kind="table1", entry=entry,
                 n_zeros=n_zeros, n_poles=n_poles, integrator=entry in (2, 7), delay=True)


def get_model(model) -> Model:
    """A :class:`Model` from a model object or one of :data:`MODEL_NAMES` (``"table1:N"``, N = 1..8)."""
    if isinstance(model, Model):
        return model
    if not isinstance(model, str):
        raise TypeError(f"model must be a Model or a name; got {type(model).__name__}. Names: {list(MODEL_NAMES)}")
    if model == "crossover":
        return Model(name=model, param_names=("wc", "tau"), transforms=("positive", "delay"), kind="crossover",
                     integrator=True)
    if model == "crossover-nm":
        return Model(name=model, param_names=("K", "wn", "zeta", "tau"),
                     transforms=("positive", "positive", "positive", "delay"), kind="crossover-nm",
                     n_poles=2, integrator=True)
    if model in ("precision", "precision-k/s"):
        return Model(name=model, param_names=("Kp", "TL", "TI", "wn", "zeta", "tau"),
                     transforms=("positive",) * 5 + ("delay",), kind="precision", n_zeros=1, n_poles=3,
                     integrator=model == "precision-k/s")
    if model.startswith("table1:"):
        try:
            text = model.split(":", 1)[1]
            entry = int(text) if text.isdigit() else None  # not " 8", "+8" or "8 "
        except ValueError:
            entry = None
        if entry is None or not 1 <= entry <= 8:
            raise ValueError(f"Unknown model: {model!r}. Table 1 entries are 'table1:1' to 'table1:8'")
        return _table1_model(entry)
    raise ValueError(f"Unknown model: {model!r}. It needs to be one of {list(MODEL_NAMES)}, "
                     "or a Model (see rational_model)")
