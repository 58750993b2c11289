"""Exact sampled-data discretisation of H(s)·e^{-tau s} with a continuous delay tau.

The continuous model is a SISO state space driven by the delayed, reconstructed input

    dx/dt = A x + B v(t),    y(t) = C x + D v(t),    v(t) = ũ(t - tau),

where ũ(t) is rebuilt from the samples u_k = u(k·dt) by a hold (see ``method``):

- ``"zoh"``:   piecewise constant, ũ = u_j on [j dt, (j+1) dt);
- ``"foh"``:   piecewise linear through the samples (the non-causal triangle hold of
  scipy's ``cont2discrete(method="foh")``);
- ``"cubic"``: Catmull-Rom cubic (Keys, a = -1/2): cubic Hermite through the samples with
  slopes (u_{j+1} - u_{j-1}) / (2 dt). ũ is then continuously differentiable.

On segment j, with r = (t - j dt)/dt in [0, 1), every hold is ũ = Σ_i p_i(r)·u_{j+i}
for a few fixed offsets i and polynomials p_i of degree <= 3.

**Delay split.** Write tau = (m + φ)·dt with the whole samples m = floor(tau/dt) and the
fraction φ in [0, 1). Over the step [k dt, (k+1) dt) the delayed input v covers

1. for σ in [0, φ dt): the end of input segment k-m-1, at r = 1 - φ + σ/dt;
2. for σ in [φ dt, dt): the start of input segment k-m, at r = (σ - φ dt)/dt.

So the exact state update is

    x_{k+1} = Φ x_k + w_k,    Φ = e^{A dt},
    w_k = e^{A h2} ∫_0^{h1} e^{A(h1-s)} B ũ_{k-m-1}(1-φ + s/dt) ds
          + ∫_0^{h2} e^{A(h2-s)} B ũ_{k-m}(s/dt) ds,        h1 = φ dt,  h2 = (1-φ) dt.

Expanding each p_i in a Taylor series about the start of its sub-interval,
p_i(a + s/dt) = Σ_q p_i^{(q)}(a)·(s/dt)^q/q!, reduces everything to the moments

    M_q(h) = ∫_0^h e^{A(h-s)} B (s/dt)^q / q! ds,   q = 0 .. degree,

which come, together with e^{A h}, from ONE matrix exponential per sub-interval
(Van Loan's block trick with a Jordan chain; see :func:`_moments`). The result is a
short FIR filter on the shifted input,

    w_k = Σ_j Γ_j u_{k - lag - j},        y_k = C x_k + Σ_j D_j u_{k - lag - j},

with ``lag = m - max(offset)`` and ``j = 0 .. taps-1`` (zoh 2 taps, foh 3, cubic 5).

**Smoothness in tau.** Γ_j and D_j are polynomials in φ times matrix exponentials of
φ·dt, so they are smooth for φ in [0, 1). At φ -> 1 they equal the φ = 0 values of
m + 1 shifted by one tap, so y is continuous in tau everywhere and jax.grad / jacfwd in
tau exist everywhere: y = C x is C^0 in tau for zoh, C^1 for foh and C^2 for cubic (the
state integrates the input once). The direct term D·ũ(k dt - tau) is only as smooth as ũ
itself: it jumps at whole samples for zoh (right-continuous there, as scipy's zoh) and
has a kink for foh. The whole-sample shift m is piecewise constant; it is applied with
a clipped gather, so tau may be traced under jit and vmap.

**Edge extension.** Samples before the start or after the end of the record are taken
equal to the first or last sample (``u_j = u_0`` for j < 0); the hold is applied to the
extended sequence.

All functions are pure JAX, for one run; batch them with ``jax.vmap``. The public ones are
jitted (their static arguments: ``dt``, ``method``, ``forward_only``, ``propagation``,
``n_samples``), so that a call outside a traced function compiles one program per shape, not
one per operation (the delay tests: 158 -> 74 s), and inside one it is inlined. They need float64
(run them under ``jax.enable_x64(True)`` or ``pvid_jax._numerics.float64()``) and refuse float32.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pvid_jax._numerics import whole_number
from pvid_jax._linalg import block_length, blocked_recurrence, by_doubling, expm, expm_forward, matrix_power

__all__ = [
    "METHODS",
    "DelayedDiscrete",
    "discretize",
    "forced_response",
    "free_response",
    "pade",
    "simulate",
]


class _Hold(NamedTuple):
    """ũ on segment j is Σ_i p_i(r) u_{j + offsets[i]}; ``polynomials[i]`` ascending in r."""

    offsets: tuple[int, ...]
    polynomials: np.ndarray  # [len(offsets), degree + 1]


_HOLDS = {
    "zoh": _Hold(offsets=(0,), polynomials=np.array([[1.0]])),
    "foh": _Hold(offsets=(0, 1), polynomials=np.array([[1.0, -1.0], [0.0, 1.0]])),
    # Catmull-Rom: 0.5·[2u_j + (u_{j+1}-u_{j-1}) r + (2u_{j-1}-5u_j+4u_{j+1}-u_{j+2}) r^2
    #                   + (-u_{j-1}+3u_j-3u_{j+1}+u_{j+2}) r^3]
    "cubic": _Hold(
        offsets=(-1, 0, 1, 2),
        polynomials=0.5
        * np.array(
            [
                [0.0, -1.0, 2.0, -1.0],
                [2.0, 0.0, -5.0, 3.0],
                [0.0, 1.0, 4.0, -3.0],
                [0.0, 0.0, -1.0, 1.0],
            ]
        ),
    ),
}

_WHOLE_SAMPLE_SNAP = 1e-9  # samples; only zoh's direct term needs it (it jumps there)

METHODS = tuple(_HOLDS)
"""The holds :func:`discretize` knows: ``("zoh", "foh", "cubic")``."""


class DelayedDiscrete(NamedTuple):
    """The exact discrete model of H(s)·e^{-tau s} for one hold and sample time (a pytree).

    x_{k+1} = Phi x_k + Σ_j Gamma[j] u_{k-lag-j},   y_k = C x_k + Σ_j D_taps[j] u_{k-lag-j},
    j = 0 .. taps-1, with u edge-extended outside the record.

    Attributes:
        Phi: ``[n, n]`` state transition e^{A dt}.
        Gamma: ``[taps, n]`` input taps (taps = 2 zoh, 3 foh, 5 cubic).
        C: ``[n]`` output row (unchanged from the continuous model).
        D_taps: ``[taps]`` direct-term taps, D times the hold's weights at t = k dt - tau.
        lag: integer scalar, the sample shift of tap 0: floor(tau/dt) - max hold offset
            (so it is -1 for foh and -2 for cubic at tau = 0: those holds look ahead).
    """

    Phi: jax.Array
    Gamma: jax.Array
    C: jax.Array
    D_taps: jax.Array
    lag: jax.Array


def _moments(A, B, h, dt, degree, exponential_of):
    """e^{A h} and M_q(h) = ∫_0^h e^{A(h-s)} B (s/dt)^q / q! ds for q = 0..degree, for each
    step ``h`` ``[k]``: one batch of matrix exponentials (one program for every sub-interval).

    Each is the exponential of the (n + degree + 1) block matrix
        [[A, B, 0, ..., 0], [0, 0, 1/dt, ...], ..., [0, ..., 1/dt], [0, ..., 0]] · h.
    Why it works: the chain ξ' = ξ_next/dt started at ξ_q = 1 makes ξ_0(s) = (s/dt)^q/q!,
    which drives x' = A x + B ξ_0; so column n + q of the exponential holds M_q(h).
    The 1/dt scaling keeps every moment of the size h·|B| (well conditioned).

    ``exponential_of``: the matrix exponential to use. Returns ``(expAh [k, n, n], moments
    [k, n, degree + 1])``.
    """
    n = A.shape[0]
    size = n + degree + 1
    generator = jnp.zeros((size, size), dtype=A.dtype)
    generator = generator.at[:n, :n].set(A).at[:n, n].set(B)
    for q in range(degree):
        generator = generator.at[n + q, n + q + 1].set(1.0 / dt)
    exponential = jax.vmap(exponential_of)(generator * h[:, None, None])
    return exponential[:, :n, :n], exponential[:, :n, n:]


def _taylor_weights(polynomials, a):
    """Derivatives p_i^{(q)}(a), ``[polys, degree + 1]``, of ascending-coefficient polynomials."""
    degree = polynomials.shape[1] - 1
    powers = [jnp.ones_like(a)]
    for _ in range(degree):
        powers.append(powers[-1] * a)
    columns = []
    for q in range(degree + 1):
        # d^q/dr^q Σ_d c_d r^d = Σ_{d>=q} c_d · d!/(d-q)! · r^{d-q}
        column = sum(
            polynomials[:, d] * (math.factorial(d) / math.factorial(d - q)) * powers[d - q]
            for d in range(q, degree + 1)
        )
        columns.append(column)
    return jnp.stack(columns, axis=1)


def _need_float64(dtype, what: str):
    """Refuse float32 arithmetic (x64 off where the caller runs): near-integrator matrix
    exponentials lose about 1e-5 of the output in it, without a word."""
    if jnp.dtype(dtype) != jnp.float64:
        cause = ("its arguments are float32: pass float64 arrays" if jax.config.jax_enable_x64 else
                 "JAX's x64 is off here: run it under jax.enable_x64(True) or pvid_jax._numerics.float64() "
                 "(fit_oe does so itself)")
        raise TypeError(f"{what} computes in {jnp.dtype(dtype).name}: pvid_jax.delay needs float64, and {cause}")


def _check_model(A, B, C, D):
    A, B, C, D = (jnp.asarray(v) for v in (A, B, C, D))
    if A.ndim != 2 or A.shape[0] != A.shape[1]:
        raise ValueError(f"A must be square [n, n]; got shape {A.shape}")
    n = A.shape[0]
    for name, value in (("B", B), ("C", C)):
        if value.shape != (n,):
            raise ValueError(f"{name} must have shape [n] = ({n},) for a SISO model; got {value.shape}")
    if D.shape != ():
        raise ValueError(f"D must be a scalar for a SISO model; got shape {D.shape}")
    dtype = jnp.result_type(A, B, C, D, float)
    _need_float64(dtype, "discretize")
    return A.astype(dtype), B.astype(dtype), C.astype(dtype), D.astype(dtype)


def discretize(A, B, C, D, tau, *, dt: float, method: str = "cubic", forward_only: bool = False) -> DelayedDiscrete:
    """Exact discrete model of H(s)·e^{-tau s} for a held input sampled every dt.

    dx/dt = A x + B ũ(t - tau), y = C x + D ũ(t - tau), with ũ the ``method`` hold of the
    samples u_k (module docstring). With tau = (m + φ) dt, m = floor(tau/dt):

        x_{k+1} = e^{A dt} x_k + Σ_j Γ_j u_{k-lag-j},   y_k = C x_k + Σ_j D_j u_{k-lag-j},

    Γ_j from the moments ∫ e^{A(h-s)} B s^q ds over the two sub-intervals h1 = φ dt and
    h2 = (1-φ) dt, one matrix exponential each. Smooth in φ, continuous in tau across whole
    samples; differentiable in A, B, C, D and tau; traceable under jit and vmap.

    Args:
        A: ``[n, n]`` continuous state matrix (1/s).
        B: ``[n]`` input vector.
        C: ``[n]`` output row.
        D: scalar direct term.
        tau: scalar delay (s), tau >= 0; may be traced. (A negative tau advances the input.)
        dt: sample time (s), static Python float > 0.
        method: static, one of ``"zoh"``, ``"foh"``, ``"cubic"``.
        forward_only: static; True: differentiable in forward mode (jvp, jacfwd) only, not
            reverse mode, for less work (the matrix exponentials square only as often as
            their norms need: :func:`~pvid_jax._linalg.expm_forward`). The solver's choice.

    Returns:
        :class:`DelayedDiscrete`, with tap j acting on u_{k - lag - j}.
    """
    if method not in _HOLDS:
        raise ValueError(f"Unknown delay method {method!r}; it must be one of {list(_HOLDS)}")
    try:
        if isinstance(dt, (str, bytes, bool, np.bool_)):  # float() would parse "0.1", read True as 1 s
            raise TypeError
        dt = float(dt)
    except TypeError as error:
        raise TypeError(f"dt must be a static Python float (s); got {type(dt).__name__}") from error
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a finite number of seconds > 0; got {dt}")
    if not isinstance(tau, jax.core.Tracer) and not np.all(np.isfinite(np.asarray(tau, float))):
        raise ValueError(f"tau must be a finite delay (s); got {tau!r}")
    return _discretize(A, B, C, D, tau, dt=dt, method=method, forward_only=forward_only)


@functools.partial(jax.jit, static_argnames=("dt", "method", "forward_only"))
def _discretize(A, B, C, D, tau, *, dt: float, method: str, forward_only: bool) -> DelayedDiscrete:
    """:func:`discretize` after its static arguments are checked."""
    A, B, C, D = _check_model(A, B, C, D)
    tau = jnp.asarray(tau, dtype=A.dtype)
    if tau.shape != ():
        raise ValueError(f"tau must be a scalar (s); got shape {tau.shape}")

    hold = _HOLDS[method]
    degree = hold.polynomials.shape[1] - 1
    polynomials = jnp.asarray(hold.polynomials, dtype=A.dtype)

    samples = tau / dt
    whole = jnp.floor(samples)
    fraction = samples - whole  # φ in [0, 1); its gradient in tau is 1/dt
    h1 = fraction * dt
    h2 = dt - h1

    exponential_of = expm_forward if forward_only else expm
    (exp1, exp2), (moments1, moments2) = _moments(A, B, jnp.stack([h1, h2]), dt, degree, exponential_of)
    Phi = exp2 @ exp1

    # Sub-interval 1: the end of segment k-m-1, starting at r = 1 - φ; carried to the step
    # end by e^{A h2}. Sub-interval 2: the start of segment k-m, starting at r = 0.
    weights1 = _taylor_weights(polynomials, 1.0 - fraction)  # [polys, degree + 1]
    weights2 = _taylor_weights(polynomials, jnp.zeros_like(fraction))
    part1 = (exp2 @ moments1) @ weights1.T  # [n, polys]
    part2 = moments2 @ weights2.T

    # Offsets relative to k-m run from min(offsets) - 1 to max(offsets); tap j <-> offset
    # max(offsets) - j, so tap 0 is the newest sample.
    newest = max(hold.offsets)
    taps = newest - (min(hold.offsets) - 1) + 1
    Gamma = jnp.zeros((taps, A.shape[0]), dtype=A.dtype)
    D_taps = jnp.zeros((taps,), dtype=A.dtype)
    for i, offset in enumerate(hold.offsets):
        Gamma = Gamma.at[newest - (offset - 1)].add(part1[:, i])
        Gamma = Gamma.at[newest - offset].add(part2[:, i])
        # v(k dt) = ũ(k dt - tau) is the end of segment k-m-1, at r = 1 - φ.
        D_taps = D_taps.at[newest - (offset - 1)].add(D * weights1[i, 0])
    if method == "zoh":
        # The held input jumps at whole samples; there take the right-continuous value
        # u_{k-m}, as scipy's zoh does (y_k = C x_k + D u_k). The 1e-9-sample snap keeps
        # tau = m·dt from falling on the other side through rounding of tau/dt.
        D_taps = jnp.where(
            fraction > _WHOLE_SAMPLE_SNAP, D_taps, jnp.zeros_like(D_taps).at[newest].set(D)
        )

    lag = whole.astype(jnp.int32) - newest
    return DelayedDiscrete(Phi=Phi, Gamma=Gamma, C=C, D_taps=D_taps, lag=lag)


def _delayed_sequence(disc: DelayedDiscrete, u):
    """``[samples + taps - 1]``: u_{j - lag - taps + 1}, edge-extended by clipping the index;
    the shifted inputs' row k, tap t, is its element k - t + taps - 1."""
    n_samples = u.shape[0]
    taps = disc.Gamma.shape[0]
    index = jnp.arange(n_samples + taps - 1) - (taps - 1) - disc.lag
    return u[jnp.clip(index, 0, n_samples - 1)]


def _taps(sequence, taps: int):
    """``[samples, taps]`` rows of :func:`_delayed_sequence`: row k, tap t = u_{k - lag - t}."""
    n_samples = sequence.shape[0] - taps + 1
    return sequence[jnp.arange(n_samples)[:, None] - jnp.arange(taps)[None, :] + taps - 1]


def _shifted_inputs(disc: DelayedDiscrete, u):
    """``[samples, taps]`` matrix of u_{k - lag - j}, edge-extended by clipping the index."""
    return _taps(_delayed_sequence(disc, u), disc.Gamma.shape[0])


def _propagate(Phi, drive, x0, propagation):
    """States x_k, k = 0..N-1, of x_{k+1} = Phi x_k + drive_k, x_0 = x0. ``[N, n]``."""
    if propagation == "scan":

        def step(x, w):
            return Phi @ x + w, x

        _, states = jax.lax.scan(step, x0, drive)
        return states
    if propagation == "associative":
        # x_{i+1} = F_i x_0 + g_i with (F_i, g_i) the composition of the affine maps
        # x -> Phi x + w_0, ..., x -> Phi x + w_i; composition is associative:
        # (later ∘ earlier) = (F2 F1, F2 g1 + g2).
        if drive.shape[0] == 1:
            return x0[None]

        def compose(earlier, later):
            F1, g1 = earlier
            F2, g2 = later
            return F2 @ F1, jnp.einsum("...ij,...j->...i", F2, g1) + g2

        maps = jnp.broadcast_to(Phi, (drive.shape[0] - 1, *Phi.shape))
        F, g = jax.lax.associative_scan(compose, (maps, drive[:-1]))
        return jnp.concatenate([x0[None], F @ x0 + g], axis=0)
    raise ValueError(f"Unknown propagation {propagation!r}; it must be one of ['scan', 'associative', 'blocked', 'fft']")


@functools.partial(jax.jit, static_argnames=("propagation",))
def forced_response(disc: DelayedDiscrete, u, *, propagation: str = "scan", free=None):
    """Output due to the input alone (x_0 = 0), ``[samples]``.

    The driving terms w_k = Σ_j Γ_j u_{k-lag-j} are one gather and one matrix product;
    only x_{k+1} = Φ x_k + w_k is a recursion. ``propagation``: ``"scan"`` (lax.scan),
    ``"associative"`` (lax.associative_scan over the affine maps), ``"blocked"`` (blocks of
    :func:`~pvid_jax._linalg.block_length` samples: dense products inside a block, a short
    scan across blocks; the fastest here, and what :func:`~pvid_jax.oe.fit_oe` uses) or
    ``"fft"`` (the impulse
    response C Φ^k Γ_j convolved with the shifted input by FFT). All agree to about 1e-12.

    Args:
        disc: from :func:`discretize`.
        u: ``[samples]`` input samples at k·dt.
        free: for ``"blocked"`` and ``"fft"``, :func:`free_response` of ``disc`` when the
            caller has it already.
    """
    u = _one_run(u, disc, "forced_response")
    sequence = _delayed_sequence(disc, u)
    n_samples = u.shape[0]
    needed = min(block_length(n_samples), n_samples) if propagation == "blocked" else n_samples
    if free is not None and free.shape[0] < needed:
        raise ValueError(f"free has {free.shape[0]} rows, fewer than the {n_samples} samples of u: give "
                         f"free_response(disc, {n_samples})")
    if propagation == "blocked":
        head = _head(disc, n_samples) if free is None else free[:block_length(n_samples)]
        return blocked_recurrence(disc.Phi, head, sequence, disc.Gamma, direct=disc.D_taps)
    shifted = _taps(sequence, disc.Gamma.shape[0])
    if propagation == "fft":
        # C x_k = Σ_{i<k} C Φ^{k-1-i} w_i: a causal convolution, lagged by one sample.
        free = free_response(disc, n_samples) if free is None else free
        impulse = free @ disc.Gamma.T  # [samples, taps]
        size = 1 << int(2 * n_samples - 1).bit_length()
        spectrum = jnp.fft.rfft(impulse, size, axis=0) * jnp.fft.rfft(shifted, size, axis=0)
        convolved = jnp.fft.irfft(jnp.sum(spectrum, axis=1), size)[: n_samples - 1]
        state_part = jnp.concatenate([jnp.zeros(1, dtype=convolved.dtype), convolved])
        return state_part + shifted @ disc.D_taps
    drive = shifted @ disc.Gamma  # [samples, n]
    x0 = jnp.zeros(disc.Phi.shape[0], dtype=disc.Phi.dtype)
    states = _propagate(disc.Phi, drive, x0, propagation)
    return states @ disc.C + shifted @ disc.D_taps


def _one_run(u, disc: DelayedDiscrete, what: str):
    """u as ``[samples]`` (at least one) in the model's dtype, which must be float64."""
    u = jnp.asarray(u, dtype=disc.Phi.dtype)
    _need_float64(u.dtype, what)
    if u.ndim != 1 or u.shape[0] == 0:
        raise ValueError(f"u must be one run, shape [samples] with at least one sample; got {u.shape} (vmap over runs)")
    return u


def _head(disc: DelayedDiscrete, n_samples: int):
    """Rows C Φ^k, k < min(block_length(n_samples), n_samples), by doubling."""
    return by_doubling(disc.C[None, :], disc.Phi, min(block_length(n_samples), int(n_samples)))


def free_response(disc: DelayedDiscrete, n_samples: int):
    """Output due to each unit initial state, ``[samples, n]``: row k is C Φ^k.

    y = forced_response(disc, u) + free_response(disc, N) @ x0, so an initial state (and an
    output bias, a column of ones) can be solved for linearly (variable projection).
    ``n_samples`` is static. The first L = :func:`~pvid_jax._linalg.block_length` rows by
    doubling (rows k + 2^m = rows k · Φ^{2^m}), then every block at once from them and the
    powers Φ^{b·L}: no
    sequential loop, and under forward mode about half the cost of doubling over all N rows
    (which concatenates ~log2(N) ever larger pieces).
    """
    _need_float64(disc.Phi.dtype, "free_response")
    if not whole_number(n_samples, 1):
        raise ValueError(f"n_samples must be a whole number >= 1; got {n_samples!r}")
    return _free_response(disc, int(n_samples))


@functools.partial(jax.jit, static_argnames=("n_samples",))
def _free_response(disc: DelayedDiscrete, n_samples: int):
    head = _head(disc, n_samples)
    length = head.shape[0]
    blocks = -(-n_samples // length)
    stride = matrix_power(disc.Phi, length)
    starts = by_doubling(jnp.eye(disc.Phi.shape[0], dtype=disc.Phi.dtype)[None], stride, blocks)  # Φ^{b·length}
    return jnp.einsum("jn,bnm->bjm", head, starts).reshape(blocks * length, -1)[:n_samples]


@functools.partial(jax.jit, static_argnames=("propagation",))
def simulate(disc: DelayedDiscrete, u, x0, *, propagation: str = "scan"):
    """Sampled output y_k, k = 0..N-1, of the delayed model from state x0 at t = 0.

    x_{k+1} = Φ x_k + Σ_j Γ_j u_{k-lag-j},  y_k = C x_k + Σ_j D_j u_{k-lag-j}, u edge-extended.
    Linear in x0 (jax.jacfwd in x0 gives :func:`free_response`).

    Args:
        disc: from :func:`discretize`.
        u: ``[samples]`` input samples at k·dt.
        x0: ``[n]`` state at t = 0.
        propagation: ``"scan"`` (default), ``"associative"`` or ``"blocked"`` (see
            :func:`forced_response`).

    Returns:
        ``[samples]`` output.
    """
    u = _one_run(u, disc, "simulate")
    if propagation not in ("scan", "associative", "blocked"):
        raise ValueError(f"Unknown propagation {propagation!r} for simulate; it must be 'scan', 'associative' or "
                         "'blocked'")
    x0 = jnp.asarray(x0, dtype=disc.Phi.dtype)
    if x0.shape != disc.C.shape:
        raise ValueError(f"x0 must have shape {disc.C.shape}; got {x0.shape}")
    sequence = _delayed_sequence(disc, u)
    if propagation == "blocked":
        return blocked_recurrence(disc.Phi, _head(disc, u.shape[0]), sequence, disc.Gamma, x0, direct=disc.D_taps)
    shifted = _taps(sequence, disc.Gamma.shape[0])
    states = _propagate(disc.Phi, shifted @ disc.Gamma, x0, propagation)
    return states @ disc.C + shifted @ disc.D_taps


def pade_coefficients(order: int) -> np.ndarray:
    """c_k = (2N - k)! N! / ((2N)! k! (N - k)!), k = 0..N: D(σ) = Σ c_k σ^k of :func:`pade` (NumPy)."""
    return np.array([math.factorial(2 * order - k) * math.factorial(order)
                     / (math.factorial(2 * order) * math.factorial(k) * math.factorial(order - k))
                     for k in range(order + 1)])


def pade(tau, order: int):
    """[order/order] Padé approximant of the delay e^{-tau s}: ``(num, den)``.

        e^{-tau s} ≈ N(s)/D(s),  D(s) = Σ_{k=0}^{N} c_k (tau s)^k,  N(s) = D(-s),
        c_k = (2N - k)! N! / ((2N)! k! (N - k)!)

    Coefficients in descending powers of s (length order + 1), normalised so the constant
    terms are 1 (``den[-1] = 1``). That form stays finite as tau -> 0, where it tends to 1/1
    (the leading coefficients vanish; drop them before a state-space realisation there).
    Divide both by ``den[0]`` for python-control's monic ``control.pade(tau, order)``.
    N/D is all-pass (|N(jω)/D(jω)| = 1); its phase error at ω·tau = 1 falls from 8e-2 rad
    (order 1, measured 1 - 2·atan(1/2)) by roughly two orders of magnitude per order.

    Args:
        tau: scalar delay (s); may be traced.
        order: static int >= 0.
    """
    if not isinstance(order, (int, np.integer)) or order < 0:
        raise ValueError(f"order must be a static int >= 0; got {order!r}")
    order = int(order)
    tau = jnp.asarray(tau, dtype=jnp.result_type(tau, float))
    _need_float64(tau.dtype, "pade")
    k = np.arange(order + 1)
    c = pade_coefficients(order)
    # Powers by products, not tau ** k, so the gradient at tau = 0 is finite.
    powers = [jnp.ones_like(tau)]
    for _ in range(order):
        powers.append(powers[-1] * tau)
    powers = jnp.stack(powers)
    ascending_den = c * powers
    ascending_num = c * (-1.0) ** k * powers
    return ascending_num[::-1], ascending_den[::-1]
