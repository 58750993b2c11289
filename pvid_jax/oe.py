"""The continuous-delay output-error estimator: fit H(s)·e^{-tau s} to sampled runs.

See :func:`fit_oe`. One run and one start is a pure JAX function (simulate, whiten,
project out the initial state and bias, return residuals); the fit of a batch is
``jax.vmap`` over starts and over runs of a Levenberg-Marquardt solve, compiled once
per structure (model, hold, noise model, loop) and data shape.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import functools
import math
import numbers
import os
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
import optimistix as optx

from pvid_jax import _noise, _uncertainty
from pvid_jax._linalg import cholesky_factor, cholesky_solve, factored_solve
from pvid_jax._numerics import ROW_CHUNK, finite_real, float64, on_padded_rows, padded_rows, padded_size, whole_number
from pvid_jax.analysis import first_crossing, rational_phase
from pvid_jax.delay import DelayedDiscrete, discretize, forced_response, free_response, pade_coefficients, simulate
from pvid_jax.models import Model, _forward, get_model
from pvid_jax.runs import DataError, Runs

__all__ = ["FittedModel", "OEFit", "fit_oe"]

_HOLDS = ("zoh", "foh", "cubic")
_SOLVERS = ("lm", "optimistix-lm", "gauss-newton", "dogleg", "bfgs", "lbfgs", "adam")
_SOLVER_RESULTS = tuple(optx.RESULTS._name_to_item)  # successful, max_steps_reached, ...
_RESULT_NAMES = _SOLVER_RESULTS + ("delay_beyond_pade_range", "delay_beyond_burn_in")

DEFAULT_DELAY_RANGE = (0.03, 0.6)
"""s: the default span of the start delays (geometric spacing)."""

DEFAULT_NOISE_MODEL = "arma:1,1"
"""The default noise model H(q) = (1 + c q^-1)/(1 + d q^-1): the direct prediction-error
method. Tracking data are closed-loop data, and the disturbances reach the measured output
through an integrating plant, so the output error is dominated by a slow, nearly integrated
process; one free pole and one zero whiten it. Measured (README, "Noisy, closed-loop data"): on the
seed loop with white noise at the pilot output it removes the closed-loop bias of plain output
error (crossover mean error -39 % -> -0.3 %, 24 realisations); on the default campaign it beats
ARX entry 8 (median 9.97 % vs 11.0 %, p90 17.0 % vs 30.5 %). None gives plain output error."""

LOOP_PADE_ORDER = 6
"""Padé order of the delay inside a simulated closed loop (``closed_loop=True``)."""


# ---------------------------------------------------------------------------------------------
# static configuration
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Config:
    """Everything static about a fit: the jit cache key."""

    model: Model
    hold: str
    pade_order: int  # > 0: e^{-tau s} by Padé, discretised with zero fractional delay
    noise: tuple
    closed_loop: bool
    forcing_enters: str
    plant: tuple | None  # ((num...), (den...)) of Yc
    loop_pade_order: int
    dt: float
    ridge: float
    input_offset: bool = False  # a constant added to the input, estimated with x0 and the bias

    @property
    def n_model(self) -> int:
        return self.model.n_params

    @property
    def n_params(self) -> int:
        return self.model.n_params + _noise.n_noise_params(self.noise)

    @property
    def channels(self) -> int:
        return 2 if (self.closed_loop and self.plant is not None) else 1

    @property
    def static(self) -> bool:
        """The model is a static gain (K e^{-tau s}): its one state is an unobservable placeholder."""
        return not self.model.section_kinds

    @property
    def gain_is_linear(self) -> bool:
        """Whether the simulated output is exp(z[0]) times something free of z[0]: the model's
        first parameter is its gain (:class:`~pvid_jax.models.Model`), log-parametrised, and
        no loop is closed around it."""
        return not self.closed_loop and self.model.transforms[0] == "positive"


def _parse_delay(delay) -> tuple[str, int]:
    if delay in _HOLDS:
        return delay, 0
    if isinstance(delay, str) and delay.startswith("pade:"):
        try:
            order = int(delay.split(":", 1)[1])
        except ValueError:
            order = -1
        if order >= 1:
            return "cubic", order
    raise ValueError(f"Unknown delay: {delay!r}. It needs to be one of {list(_HOLDS)} or 'pade:N' (N >= 1)")


# ---------------------------------------------------------------------------------------------
# state-space helpers (pure JAX)
# ---------------------------------------------------------------------------------------------


def _companion(num, den):
    """Controllable canonical form (NumPy) of a proper (num, den), descending powers of s."""
    num = np.asarray(num, float)
    den = np.asarray(den, float)
    num, den = num / den[0], den / den[0]
    n = len(den) - 1
    num = np.concatenate([np.zeros(n + 1 - len(num)), num])
    direct = num[0]
    A = np.zeros((n, n))
    A[0, :] = -den[1:]
    A[1:, :-1] = np.eye(n - 1)
    B = np.zeros(n)
    if n:
        B[0] = 1.0
    C = (num - direct * den)[1:]
    return A, B, C, float(direct)


@functools.lru_cache(maxsize=None)
def _pade_sigma(order: int):
    """Constant, balanced realisation of the Padé approximant Q(σ) ≈ e^{-σ} (σ = tau·s)."""
    import scipy.linalg

    c = pade_coefficients(order)  # NumPy: this may first run inside a trace
    A, B, C, direct = _companion((c * (-1.0) ** np.arange(order + 1))[::-1], c[::-1])
    _, (scaling, _) = scipy.linalg.matrix_balance(A, separate=True, permute=False)
    return A * (1.0 / scaling)[:, None] * scaling[None, :], B / scaling, C * scaling, direct


def _pade_state_space(tau, order: int):
    """e^{-tau s} ≈ Q(tau s): A = A_σ/tau, B = B_σ/tau, C = C_σ, D = D_σ (smooth for tau > 0)."""
    A, B, C, D = _pade_sigma(order)
    return jnp.asarray(A) / tau, jnp.asarray(B) / tau, jnp.asarray(C), jnp.asarray(D)


def _series(first, second):
    """State space of ``second`` driven by the output of ``first`` (states [first; second])."""
    A1, B1, C1, D1 = first
    A2, B2, C2, D2 = second
    n1, n2 = A1.shape[0], A2.shape[0]
    A = jnp.zeros((n1 + n2, n1 + n2))
    A = A.at[:n1, :n1].set(A1).at[n1:, n1:].set(A2).at[n1:, :n1].set(jnp.outer(B2, C1))
    B = jnp.concatenate([B1, B2 * D1])
    C = jnp.concatenate([D2 * C1, C2])
    return A, B, C, D2 * D1


def _tf_state_space(num, den):
    """Controllable canonical form of a proper (num, den) given as Python tuples (constant)."""
    A, B, C, direct = _companion(num, den)
    if A.shape[0] == 0:
        return jnp.array([[-1.0]]), jnp.zeros(1), jnp.zeros(1), jnp.asarray(direct)
    return jnp.asarray(A), jnp.asarray(B), jnp.asarray(C), jnp.asarray(direct)


def _pilot_state_space(cfg: _Config, params):
    """The model with its delay as a rational system (Padé) for loop simulation."""
    model_ss = cfg.model.state_space(params)
    if not cfg.model.delay:
        return model_ss
    return _series(_pade_state_space(cfg.model.delay_of(params), cfg.loop_pade_order), model_ss)


def _closed_loop(cfg: _Config, params):
    """Closed compensatory loop driven by the forcing f: (A, B, C_outputs [ch, n], D_outputs [ch]).

    Without a plant the model is the open loop L = Yp·Yc: e = f - y, y = L e; output y.
    With a plant Yc the model is Yp: u = Yp e, y = Yc (u + f_p), e = f_e - y, with
    f_e = f (``forcing_enters="error"``) or f_p = f (``"plant-input"``); outputs (u, e).
    """
    Ap, Bp, Cp, Dp = _pilot_state_space(cfg, params)
    if cfg.plant is None:
        Ac, Bc, Cc, Dc = jnp.zeros((0, 0)), jnp.zeros(0), jnp.zeros(0), jnp.ones(())
    else:
        Ac, Bc, Cc, Dc = _tf_state_space(*cfg.plant)
    n_p, n_c = Ap.shape[0], Ac.shape[0]
    at_error = 1.0 if cfg.forcing_enters == "error" else 0.0
    at_plant = 1.0 - at_error
    # Signals as rows over [x_p, x_c, f]: e = at_error f - y, y = Cc x_c + Dc (u + at_plant f),
    # u = Cp x_p + Dp e  =>  e (1 + Dc Dp) = at_error f - Cc x_c - Dc Cp x_p - Dc at_plant f.
    loop = 1.0 / (1.0 + Dc * Dp)
    e_x = jnp.concatenate([-Dc * Cp, -Cc]) * loop
    e_f = (at_error - Dc * at_plant) * loop
    u_x = jnp.concatenate([Cp, jnp.zeros(n_c)]) + Dp * e_x
    u_f = Dp * e_f
    v_x, v_f = u_x, u_f + at_plant  # plant input
    y_x = jnp.concatenate([jnp.zeros(n_p), Cc]) + Dc * v_x
    y_f = Dc * v_f
    n = n_p + n_c
    A = jnp.zeros((n, n))
    A = A.at[:n_p, :n_p].set(Ap).at[n_p:, n_p:].set(Ac)
    A = A.at[:n_p, :].add(jnp.outer(Bp, e_x)).at[n_p:, :].add(jnp.outer(Bc, v_x))
    B = jnp.concatenate([Bp * e_f, Bc * v_f])
    if cfg.plant is None:
        return A, B, y_x[None], jnp.reshape(y_f, (1,))
    return A, B, jnp.stack([u_x, e_x]), jnp.stack([u_f, e_f])


# ---------------------------------------------------------------------------------------------
# one run, one start: residuals (pure)
# ---------------------------------------------------------------------------------------------


def _continuous(z_model, cfg: _Config):
    """The continuous system that :func:`_channels` discretises: (A, B, C ``[channels, n]``,
    D ``[channels]``, the delay left to the discretisation)."""
    model = cfg.model
    params = model.to_physical(z_model)
    if cfg.closed_loop:
        return (*_closed_loop(cfg, params), 0.0)
    A, B, C, D = model.state_space(params)
    tau = model.delay_of(params)
    if cfg.pade_order and model.delay:
        A, B, C, D = _series(_pade_state_space(tau, cfg.pade_order), (A, B, C, D))
        tau = 0.0
    return A, B, C[None], jnp.reshape(D, (1,)), tau


def _channels(z_model, data, cfg: _Config, forward_only: bool = False):
    """The discrete model of one run for the model's unconstrained parameters ``z_model``:
    the arrays (Φ, Γ, C ``[channels, n]``, D taps ``[channels, taps]``), every measured
    channel sharing Φ and Γ, and the whole-sample lag (an integer, apart for forward mode).
    ``forward_only``: see :func:`~pvid_jax.delay.discretize`."""
    A, B, C_out, D_out, tau = _continuous(z_model, cfg)
    unit = discretize(A, B, C_out[0], 1.0, tau, dt=cfg.dt, method=cfg.hold, forward_only=forward_only)
    return (unit.Phi, unit.Gamma, C_out, D_out[:, None] * unit.D_taps[None]), unit.lag


def _discs(arrays, lag):
    """One :class:`~pvid_jax.delay.DelayedDiscrete` per channel from :func:`_channels`."""
    Phi, Gamma, C_out, D_taps = arrays
    return [DelayedDiscrete(Phi=Phi, Gamma=Gamma, C=C_out[c], D_taps=D_taps[c], lag=lag) for c in range(C_out.shape[0])]


def _drive(data, cfg: _Config):
    """What the simulation is driven by: the forcing in closed loop, else the input."""
    return data["f"] if cfg.closed_loop else data["u"]


def _whitened(cfg: _Config, z_noise, columns, data, c):
    """Channel c's ``[N, k]`` columns scaled by its rms, whitened by the noise model and weighted."""
    return _noise.whiten(cfg.noise, z_noise, columns / data["scale"][c]) * data["weight"][:, None]


def _system(z, data, cfg: _Config, discs=None):
    """Whitened, weighted, scaled target t ``[channels·N]`` and linear-parameter columns Phi
    ``[channels·N, n + offsets + channels]`` (initial state, the input offset where
    ``cfg.input_offset``, then one bias per channel) of one run, and the unwhitened targets
    and columns per channel. The prediction errors are t - Phi·beta.
    ``discs``: the channels' discrete models when the caller has them (they follow from z)."""
    discs = _discs(*_channels(z[: cfg.n_model], data, cfg)) if discs is None else discs
    z_noise = z[cfg.n_model:]
    drive = _drive(data, cfg)
    n_samples = data["weight"].shape[0]
    channels = len(discs)
    targets, bases, whitened_targets, whitened_bases = [], [], [], []
    for c, disc in enumerate(discs):
        free = free_response(disc, n_samples)
        forced = forced_response(disc, drive, propagation="blocked", free=free)
        columns = [free]
        if cfg.input_offset:  # the response to a constant input, there before the record too
            columns.append(forced_response(disc, jnp.ones_like(drive), propagation="blocked", free=free)[:, None])
        columns.append(jnp.zeros((n_samples, channels)).at[:, c].set(1.0))
        targets.append(data["y"][c] - forced)
        bases.append(jnp.concatenate(columns, axis=1))
        filtered = _whitened(cfg, z_noise, jnp.concatenate([targets[c][:, None], bases[c]], axis=1), data, c)
        whitened_targets.append(filtered[:, 0])
        whitened_bases.append(filtered[:, 1:])
    return jnp.concatenate(whitened_targets), jnp.concatenate(whitened_bases, axis=0), targets, bases


def _errors_at(discs, data, cfg: _Config, beta):
    """The prediction errors before whitening, ``[channels, N]``, with the linear parameters
    beta (initial state, input offset, then biases) held: one simulation from x0 per channel,
    no free-response columns (the cheap way to differentiate them in the model parameters)."""
    n = discs[0].Phi.shape[0]
    drive = _drive(data, cfg)
    if cfg.input_offset:
        drive = drive + beta[n]
    first_bias = n + int(cfg.input_offset)
    return jnp.stack([data["y"][c] - simulate(disc, drive, beta[:n], propagation="blocked") - beta[first_bias + c]
                      for c, disc in enumerate(discs)])


def _gram_solver(Phi, ridge, static: bool = False):
    """``v -> (PhiᵀPhi)⁻¹ v`` (v ``[n]`` or ``[n, k]``; one factorisation for every call), with
    column equilibration and a tiny ridge: an integrator state
    and a bias are (nearly) collinear, the ridge picks the smallest-norm split. ``static``: the
    model is a static gain, whose placeholder state's column is zero; it stays unscaled (its
    share is 0). Only then, since any change to this expression moves every fit by rounding."""
    gram = Phi.T @ Phi
    if static:
        column = jnp.sqrt(jnp.where(jnp.diag(gram) > 0, jnp.diag(gram), 1.0))
    else:
        column = jnp.sqrt(jnp.diag(gram)) + 1e-300
    factor = cholesky_factor(gram / jnp.outer(column, column) + ridge * jnp.eye(gram.shape[0]))

    def solve(v):
        scale = jnp.reshape(column, column.shape + (1,) * (v.ndim - 1))
        return factored_solve(factor, v / scale) / scale

    return solve


def _least_squares(Phi, ridge, static: bool = False):
    """``b -> beta`` minimising |b - Phi·beta|² (see :func:`_gram_solver`)."""
    gram_solve = _gram_solver(Phi, ridge, static)
    return lambda b: gram_solve(Phi.T @ b)


def _projected_jacobian(Phi, gram_solve, d_error):
    """Kaufman's variable-projection Jacobian: the derivative ``d_error`` ``[M, P]`` of the
    errors with the linear parameters held, projected off the columns Phi."""
    return d_error - Phi @ gram_solve(Phi.T @ d_error)


def _linearization(z, data, cfg: _Config):
    """Residual at z, Kaufman's variable-projection Jacobian (:func:`_projected_jacobian`), the
    linear parameters beta and the unwhitened prediction errors ``[channels, N]``.

    The discretisation is differentiated once, forward mode. With the fitted initial state and
    biases held, the errors depend on the model parameters through one simulation per channel
    (:func:`_errors_at`, differentiated along the discretisation's tangents) and
    on the noise parameters through the whitening alone, which is linear in the errors. That
    is the same Jacobian (to rounding) as forward passes through the target and every column
    of :func:`_system`, for less: a 32-lane iteration of :func:`_lm_pool` on the clean campaign
    (precision-k/s, 1026 samples) took 20.3 -> 14.8 ms plain, 44 -> 23-25 ms with ARMA(1,1).
    Open loop, the output is linear in the gain, so its column is the simulated output itself:
    one tangent fewer (32 lanes of the noisy campaign, plain: 11.3 -> 10.5 ms).
    """
    t, Phi, gram_solve, beta, errors, d_error = _linear_parts(z, data, cfg)
    return t - Phi @ beta, _projected_jacobian(Phi, gram_solve, d_error), beta, errors


def _linear_parts(z, data, cfg: _Config):
    """:func:`_linearization`'s parts: the whitened target t and linear-parameter columns Phi,
    Phi's Gram solver, beta, the unwhitened errors and their derivative in z with beta held
    (before the projection)."""
    z_model, z_noise = z[: cfg.n_model], z[cfg.n_model:]
    first = 1 if cfg.gain_is_linear else 0
    channels_of = lambda x: _channels(jnp.concatenate([z_model[:first], x]), data, cfg, forward_only=True)
    arrays, d_arrays, lag = _forward_mode(channels_of, z_model[first:], 0, has_aux=True)
    t, Phi = _system(z, data, cfg, discs=_discs(arrays, lag))[:2]
    gram_solve = _gram_solver(Phi, cfg.ridge, cfg.static)
    beta = gram_solve(Phi.T @ t)
    errors_of = lambda a: _errors_at(_discs(a, lag), data, cfg, beta)
    errors, d_errors = jax.vmap(lambda d: jax.jvp(errors_of, (arrays,), (d,)), out_axes=(None, 2))(d_arrays)
    if first:  # d errors / d log(gain) = -(the simulated output), no tangent simulation needed
        simulated = data["y"] - errors - beta[Phi.shape[1] - errors.shape[0]:, None]
        d_errors = jnp.concatenate([-simulated[:, :, None], d_errors], axis=2)
    d_model = jnp.concatenate([_whitened(cfg, z_noise, d_errors[c], data, c) for c in range(errors.shape[0])])
    d_error = d_model
    if z_noise.shape[0]:
        whiten = lambda x: jnp.concatenate([_whitened(cfg, x, e[:, None], data, c)[:, 0] for c, e in enumerate(errors)])
        d_error = jnp.concatenate([d_model, _forward_mode(whiten, z_noise, 1)[1]], axis=1)
    return t, Phi, gram_solve, beta, errors, d_error


def _simulation_errors(targets, bases, data, cfg: _Config):
    """y - ŷ ``[channels, N]`` with the initial state and biases that fit y best in simulation:
    least squares (each channel over its rms) of the targets y - forced response on the
    free-response and bias columns ``bases`` (:func:`_system`).

    Those minimise the whitened errors: under a noise model that nearly integrates a constant
    offset costs almost nothing there, so they are barely determined (a bias of 2.7e11 on a
    run of rms 27 was seen), and so would ŷ, VAF and R² be. MATLAB's compare fits the initial
    state for the simulation likewise. Without a noise model the two are the same."""
    scaled = lambda x, c: x * (data["weight"] / data["scale"][c]).reshape((-1,) + (1,) * (x.ndim - 1))
    columns = jnp.concatenate([scaled(b, c) for c, b in enumerate(bases)])
    # a mode removed (wn -> 1e8) leaves its states' columns zero over the fitted samples, which
    # the whitening's memory hides: guarded like a static gain's placeholder (coefficient 0)
    solve = _least_squares(columns, cfg.ridge, static=True)
    beta = solve(jnp.concatenate([scaled(t, c) for c, t in enumerate(targets)]))
    return jnp.stack([t - b @ beta for t, b in zip(targets, bases)])


def _residual(z, data, cfg):
    """Prediction errors of one run for unconstrained parameters z (variable projection):
    ``[channels·N]``, whitened, weighted, scaled, initial state and bias projected out.

    data: dict with ``u`` (input) ``[N]``, ``y`` measured outputs ``[channels, N]``,
    ``f`` (forcing) ``[N]``, ``weight`` ``[N]`` (0 on padded / burn-in samples), ``scale``
    ``[channels]`` (rms of each measured output).
    """
    t, Phi = _system(z, data, cfg)[:2]
    return t - Phi @ _least_squares(Phi, cfg.ridge, cfg.static)(t)


# ---------------------------------------------------------------------------------------------
# batched solves (compiled once per structure and shape)
# ---------------------------------------------------------------------------------------------


def _make_solver(solver: str, rtol: float, atol: float):
    if solver == "optimistix-lm":
        return optx.LevenbergMarquardt(rtol=rtol, atol=atol)
    if solver == "gauss-newton":
        return optx.GaussNewton(rtol=rtol, atol=atol, linear_solver=lx.AutoLinearSolver(well_posed=False))
    if solver == "dogleg":
        return optx.Dogleg(rtol=rtol, atol=atol, linear_solver=lx.AutoLinearSolver(well_posed=False))
    if solver == "bfgs":
        return optx.BFGS(rtol=rtol, atol=atol)
    if solver == "lbfgs":
        return optx.LBFGS(rtol=rtol, atol=atol)
    if solver == "adam":
        import optax

        return optx.OptaxMinimiser(optax.adam(1e-2), rtol=rtol, atol=atol)
    raise ValueError(f"Unknown solver: {solver!r}. It needs to be one of {list(_SOLVERS)}")


def _result_code(result):
    code = jnp.zeros((), jnp.int32)
    for index, name in enumerate(_SOLVER_RESULTS):
        code = jnp.where(result == getattr(optx.RESULTS, name), index, code)
    return code


def _cost_of(r):
    c = jnp.sum(r**2)
    return jnp.where(jnp.isfinite(c), c, jnp.inf)


def _forward_mode(f, z, tangent_axes, has_aux=False):
    """``(f(z), df/dz)`` by forward mode, one pass per parameter; the parameter axis of each
    output's derivative is at ``tangent_axes`` (an int, or a tuple matching f's outputs).
    ``has_aux``: f returns (outputs, aux), and aux is returned third, not differentiated."""
    basis = jnp.eye(z.shape[0], dtype=z.dtype)
    primal_axes = jax.tree.map(lambda _: None, tangent_axes)
    out_axes = (primal_axes, tangent_axes) + ((None,) if has_aux else ())
    return jax.vmap(lambda v: jax.jvp(f, (z,), (v,), has_aux=has_aux), out_axes=out_axes)(basis)


def _normal_equations(linearize, z):
    """(cost, JᵀJ, Jᵀr, r, J, ...) at z from ``linearize(z)`` = (residual, Jacobian, ...); r, J
    and the rest go on as :func:`_lm_step`'s ``aux``."""
    r, J, *rest = linearize(z)
    return _cost_of(r), J.T @ J, J.T @ r, r, J, *rest


def _damped(H, lam):
    """JᵀJ + lam·diag(JᵀJ) (Marquardt's scaling, with a floor) and the scale diag(JᵀJ)."""
    eye = jnp.eye(H.shape[0], dtype=H.dtype)
    scale = jnp.diag(H) + 1e-12 * jnp.max(jnp.diag(H)) + 1e-300
    return H + lam * jnp.diag(scale) + 1e-14 * jnp.max(scale) * eye, scale


def _plain_step(normal, lam):
    """The Levenberg-Marquardt step -(JᵀJ + lam·D)⁻¹ Jᵀr from ``normal`` = (cost, JᵀJ, Jᵀr)."""
    return -cholesky_solve(_damped(normal[1], lam)[0], normal[2])


def _lm_step(normal, trial_normal, z, lam, ftol, xtol, atol, step=None):
    """One Levenberg-Marquardt iteration from z with damping lam.

    ``normal`` = (cost, JᵀJ, Jᵀr) at z; ``trial_normal(trial)`` gives them at the trial point
    (and anything after them, returned as ``aux``), so that an accepted step carries its
    Jacobian into the next iteration: one linearisation per iteration. ``step``: the step to
    try, when the caller has it (:func:`_geodesic_step`); None: the plain one. Returns
    (z, normal, lam, done, accept, aux) after it.

    Marquardt's scaling (damping lam·diag(JᵀJ)), lam divided by 3 on an accepted step and
    multiplied by 4 on a rejected one. Done when an accepted step lowers the cost by less than
    ``ftol`` relative (or the cost is below ``atol``), or when the damped step has shrunk below
    ``xtol`` of the parameters without lowering the cost. A parameter running off along a flat
    valley (a lead time constant going to 0 under its exp transform) then stops instead of
    crawling to the step limit; it is reported by the correlation report.
    """
    cost = normal[0]
    step = _plain_step(normal, lam) if step is None else step
    trial = z + step
    trial_cost, trial_H, trial_g, *aux = trial_normal(trial)
    accept = trial_cost < cost
    decrease = (cost - trial_cost) / jnp.maximum(cost, 1e-300)
    tiny_step = jnp.max(jnp.abs(step)) <= xtol * (1.0 + jnp.max(jnp.abs(z)))
    done = (accept & (decrease < ftol) & (lam <= 1.0)) | (trial_cost < atol) | (~accept & tiny_step)
    z = jnp.where(accept, trial, z)
    normal = jax.tree.map(lambda new, old: jnp.where(accept, new, old), (trial_cost, trial_H, trial_g), normal)
    lam = jnp.clip(jnp.where(accept, lam / 3.0, lam * 4.0), 1e-12, 1e12)
    return z, normal, lam, done, accept, aux


GEODESIC_ALPHA = 0.75
"""Largest |acceleration| / |velocity| (scaled norms) for which :func:`_geodesic_step` keeps
its acceleration (Transtrum & Sethna's value)."""


def _geodesic_step(normal, J, lam, last_step, last_curvature, accelerate):
    """The Levenberg-Marquardt step with geodesic acceleration (Transtrum & Sethna 2012), its
    curvature taken from the step that led here; the plain step where not ``accelerate``.

    The plain step v follows the residual's tangent plane; the acceleration a = -(JᵀJ +
    lam·D)⁻¹ Jᵀ r_vv corrects it for the second directional derivative r_vv of the residual,
    so that v + a/2 follows a curved valley instead of zig-zagging across it. Instead of an
    extra residual evaluation, r_vv comes from the last step s, taken from z - s to z:
    ``last_curvature`` r_ss = 2 (r(z - s) - r(z) + J s), exact for a quadratic residual,
    scaled to v by its component along s (r_vv ≈ alpha² r_ss, v = alpha s + ...): in a valley
    successive steps point alike. Where |a| > GEODESIC_ALPHA·|v| the plain step is taken.
    ``normal`` and J at z. Both steps from one factorisation: a is linear in alpha².
    """
    _, H, g = normal
    damped, scale = _damped(H, lam)
    solved = -cholesky_solve(damped, jnp.stack([g, J.T @ last_curvature], axis=1))
    v = solved[:, 0]
    alpha = jnp.sum(scale * v * last_step) / jnp.maximum(jnp.sum(scale * last_step**2), 1e-300)
    a = alpha**2 * solved[:, 1]
    d = jnp.sqrt(scale)
    ratio = jnp.linalg.norm(d * a) / jnp.maximum(jnp.linalg.norm(d * v), 1e-300)
    return jnp.where(accelerate & jnp.isfinite(ratio) & (ratio <= GEODESIC_ALPHA), v + 0.5 * a, v)


LM_START_DAMPING = 1e-3


def _levenberg_marquardt(residual, z0, max_steps, rtol, atol):
    """:func:`_lm_step` from z0 until done or ``max_steps``: (z, cost, result code, steps)."""
    normal = functools.partial(_normal_equations, lambda x: _forward_mode(residual, x, 1))

    def body(state):
        z, values, lam, _, steps = state
        return (*_lm_step(values, normal, z, lam, rtol, rtol, atol)[:4], steps + 1)

    def cond(state):
        return ~state[3] & (state[4] < max_steps) & jnp.isfinite(state[1][0])

    init = (z0, normal(z0)[:3], jnp.asarray(LM_START_DAMPING, z0.dtype), jnp.asarray(False), jnp.asarray(0))
    z, values, _, done, steps = jax.lax.while_loop(cond, body, init)
    return z, values[0], _lm_code(done), steps


def _lm_code(done):
    successful = _RESULT_NAMES.index("successful")
    return jnp.where(done, successful, _RESULT_NAMES.index("nonlinear_max_steps_reached")).astype(jnp.int32)


STALL_WINDOW = 10
STALL_TOL = 100.0
"""A lane of :func:`_lm_pool` whose cost fell by less than STALL_TOL · cost_tol residual
variances per step over STALL_WINDOW steps has stalled (a heavily damped crawl along a flat
valley, where single steps never test as converged) and is done. With the default cost_tol,
one residual variance in 10 steps: a change of fit the data cannot tell from none (MATLAB's
default tolerance, 0.01 % of the cost per step, is 0.1 residual variance per step at 1000
samples). Measured on ten 43-run campaigns (``synthetic.campaign(seed=0..4)``, default and
light noise): 430 of 430 runs converged. Against 0.1 residual variance in 10 steps (cost_tol
1e-4, before 2026-12-18): 23-24 % fewer lane steps on seeds 0 and 1 (default noise) and 0
(light), 7 % on a noise-free campaign, the same crossover medians to 0.01 %. With 0.01, three
of 258 runs crawled along the precision model's lag-to-integrator and lead valleys to the
200-step limit."""


def _relative_cost_tol(cost_tol, cfg: _Config, weight):
    """``cost_tol`` residual variances as a fraction of the cost: cost_tol / (number of
    residuals), per run (``weight`` ``[..., samples]``)."""
    return cost_tol / (cfg.channels * jnp.sum(weight, axis=-1))


def _lm_pool(z0, fallback, data, *, cfg):
    """:func:`_lm_step` on every run and start, :func:`lane_chunk` lanes stepping together.

    The limits are data, one per run (:func:`_lm_limits`), so that other limits reuse the
    compiled program: ``max_steps``, ``cost_tol`` (below) and the step's ``rtol`` and ``atol``.

    A lane is done when a step lowers its cost by less than ``cost_tol`` times its residual
    variance (cost / number of residuals), or :data:`STALL_WINDOW` steps lower it by less than
    STALL_TOL · STALL_WINDOW times that: near the minimum the cost exceeds its minimum by
    (distance in standard errors)² times that variance, so the data cannot tell such steps
    apart, whatever the record length.

    A lane that stops hands its slot to the next waiting lane, so the batch runs for about
    (total steps) / (slots) iterations instead of every group waiting for its slowest lane.
    Every iteration linearises each slot once: at its trial point, or at the start of a lane
    that has just taken the slot. Each lane's iterations are the same whatever shares the
    batch with it. A start the data cannot simulate (infinite cost) is replaced by its
    fallback and started afresh; if that fails too, the lane stops (infinite cost, not
    converged).

    Without a noise model a lane's step after an accepted one is geodesically accelerated
    (:func:`_geodesic_step`; no extra simulation). Measured on the noise-free campaigns
    (``campaign(seed=0, 1, 2, remnant=False, gusts=False)``, plain output error): lane steps
    30 203 / 29 501 / 31 971 -> 19 193 / 19 530 / 19 751, lanes at the 200-step limit
    27 / 22 / 37 -> 2 / 0 / 1, the same minima (seed 1: every run's cost to 1e-10 relative,
    crossover to 1e-11, tau to 2e-9 s); the starts that slide down the mode-removal valley
    follow its curve. With the default noise model it saved no
    steps on the default noisy campaign (17 011 against 16 725), so there the steps are plain.

    Each run's best stopped lane is kept with its :func:`_linearization` (the residual, Kaufman's
    Jacobian, the linear parameters and the prediction errors at its end, which its last
    accepted step computed): the diagnosis, without a program of its own. Best: a finite cost
    and parameters, tau within ``data["burn_in"]`` where any start has it, then the lowest
    cost, then the lowest start index (:func:`_best_starts`' rule, less its Padé check).

    z0, fallback ``[runs, starts, P]``, data leaves ``[runs, ...]`` -> z, cost, code, steps per
    run and start; the best start per run (-1: none finite) and its linearisation. The lanes of
    runs not ``data["live"]`` (padding, after the live ones) are never started: they cost no
    iterations and keep no results.
    """
    runs, starts, P = z0.shape
    lanes = runs * starts
    live_lanes = jnp.sum(data["live"]) * starts
    slots = min(lane_chunk(data["weight"].shape[-1]), lanes)
    lane_z0 = jnp.reshape(z0, (lanes, P))
    lane_fallback = jnp.reshape(fallback, (lanes, P))
    # every limit is per run, read through the lane's run
    data = dict(data, ftol=_relative_cost_tol(data["cost_tol"], cfg, data["weight"]))
    geodesic = cfg.noise[0] == "none"
    run_data_of = lambda lane: jax.tree.map(lambda v: v[lane // starts], data)

    def step(z, normal, lam, fresh, lane, plan, here):
        run_data = run_data_of(lane)
        at = functools.partial(_normal_equations, lambda x: _linearization(x, run_data, cfg))
        # geodesic: the step planned at the end of the last iteration (at this z and lam)
        trying = plan if geodesic else _plain_step(normal, lam)
        # a fresh slot evaluates its start instead (step 0, taken as accepted from an infinite cost)
        normal = (jnp.where(fresh, jnp.inf, normal[0]),) + normal[1:]
        *moved, accept, trial = _lm_step(normal, at, z, lam, run_data["ftol"], run_data["rtol"], run_data["atol"],
                                         step=jnp.where(fresh, 0.0, trying))
        start = (z, moved[1], lam, jnp.asarray(False))
        last = z
        z, normal, lam, done = jax.tree.map(lambda a, b: jnp.where(fresh, a, b), start, tuple(moved))
        moved_here = accept | fresh  # the trial's linearisation is now at z
        if geodesic:
            # after an accepted step r and J are at the new z; here[0] was at the last one
            r, J = trial[:2]
            s = z - last
            plan = _geodesic_step(normal, J, lam, s, 2.0 * (here[0] - r + J @ s), accelerate=accept & ~fresh)
        here = jax.tree.map(lambda new, old: jnp.where(moved_here, new, old), tuple(trial), here)
        return z, normal, lam, done, plan, here

    def keep_best(best, stops, lane, z, cost, here):
        """The runs' best lanes so far, given the slots that stop now."""
        run, start = lane // starts, (lane % starts).astype(jnp.int32)
        ok = stops & jnp.isfinite(cost) & jnp.all(jnp.isfinite(z), axis=1)
        late = ~_delay_within_burn_in(cfg, z, data["burn_in"][run], jnp)
        key = (late, cost, start)

        def before(a, b):  # lexicographic a < b
            (late_a, cost_a, start_a), (late_b, cost_b, start_b) = a, b
            return (late_a < late_b) | ((late_a == late_b) & ((cost_a < cost_b) | ((cost_a == cost_b)
                                                                                 & (start_a < start_b))))

        rivals = ok[None, :] & (run[:, None] == run[None, :]) & ~jnp.eye(slots, dtype=bool)
        mine, theirs = tuple(k[:, None] for k in key), tuple(k[None, :] for k in key)
        beats_rivals = jnp.all(~rivals | before(mine, theirs), axis=1)
        record_key, records = best
        wins = ok & beats_rivals & before(key, jax.tree.map(lambda k: k[run], record_key))
        at = jnp.where(wins, run, runs)  # out of range: dropped
        record_key = jax.tree.map(lambda o, v: o.at[at].set(v, mode="drop"), record_key, key)
        # the winners' rows one at a time, in place (a scatter into the records costs as much as
        # all of them, every iteration)
        order = jnp.argsort(~wins)  # the winners first
        write = lambda k, rows: jax.tree.map(
            lambda o, v: jax.lax.dynamic_update_index_in_dim(o, v[order[k]], run[order[k]], 0), rows, here)
        return record_key, jax.lax.fori_loop(0, jnp.sum(wins), write, records)

    def body(state):
        (slot_lane, z, normal, lam, fresh, steps, reference, retried, waiting, plan, here, out, best) = state
        lane = jnp.minimum(slot_lane, lanes - 1)
        z, normal, lam, done, plan, here = jax.vmap(step)(z, normal, lam, fresh, lane, plan, here)
        cost = normal[0]
        steps = jnp.where(fresh, steps, steps + 1)
        window = ~fresh & (steps % STALL_WINDOW == 0)
        ftol, max_steps = data["ftol"][lane // starts], data["max_steps"][lane // starts]
        done = done | (window & (reference - cost < STALL_TOL * STALL_WINDOW * ftol * cost))
        reference = jnp.where(fresh, jnp.inf, jnp.where(window, cost, reference))
        unsimulable = ~jnp.isfinite(cost)  # only ever at a start: a step never raises the cost
        retry = unsimulable & ~retried
        stops = (slot_lane < lanes) & ~retry & (done | (steps >= max_steps) | unsimulable)
        at = jnp.where(stops, slot_lane, lanes)  # out of range: dropped
        out = tuple(o.at[at].set(v, mode="drop") for o, v in zip(out, (z, cost, _lm_code(done), steps)))
        best = keep_best(best, stops, lane, z, cost, here)
        refill = jnp.where(stops, waiting + jnp.cumsum(stops) - 1, slot_lane)
        refill = jnp.where(refill < live_lanes, refill, lanes)  # no lane left: the slot idles
        fresh = stops | retry
        z = jnp.where(stops[:, None], lane_z0[jnp.minimum(refill, lanes - 1)], z)
        z = jnp.where(retry[:, None], lane_fallback[lane], z)
        lam = jnp.where(fresh, LM_START_DAMPING, lam)
        steps = jnp.where(fresh, 0, steps)
        retried = jnp.where(stops, False, retried | retry)
        return (refill, z, normal, lam, fresh, steps, reference, retried, waiting + jnp.sum(stops), plan,
                here, out, best)

    def cond(state):
        return jnp.any(state[0] < lanes)

    dtype = lane_z0.dtype
    out = (jnp.zeros_like(lane_z0), jnp.full(lanes, jnp.inf, dtype), jnp.zeros(lanes, jnp.int32),
           jnp.zeros(lanes, jnp.int32))
    normal = (jnp.full(slots, jnp.inf, dtype), jnp.zeros((slots, P, P), dtype), jnp.zeros((slots, P), dtype))
    shapes = _linearization_shapes(lane_z0[0], run_data_of(0), cfg)
    here = tuple(jnp.zeros((slots,) + v.shape, v.dtype) for v in shapes)
    no_start, no_records = _nothing_kept(runs, shapes)
    best = ((jnp.ones(runs, bool), jnp.full(runs, jnp.inf, dtype), no_start), no_records)
    first = jnp.arange(slots)
    init = (jnp.where(first < live_lanes, first, lanes), lane_z0[:slots], normal,
            jnp.full(slots, LM_START_DAMPING, dtype),
            jnp.ones(slots, bool), jnp.zeros(slots, jnp.int32), jnp.full(slots, jnp.inf, dtype),
            jnp.zeros(slots, bool), jnp.asarray(slots), jnp.zeros((slots, P), dtype), here, out, best)
    *_, out, ((_, _, best_start), records) = jax.lax.while_loop(cond, body, init)
    return tuple(jnp.reshape(v, (runs, starts) + v.shape[1:]) for v in out) + (best_start,) + records


def _lm_limits(n_runs: int, max_steps: int, cost_tol: float, rtol: float, atol: float) -> dict:
    """:func:`_lm_pool`'s limits as data, one row per run."""
    return {"max_steps": np.full(n_runs, max_steps, np.int32), "cost_tol": np.full(n_runs, cost_tol),
            "rtol": np.full(n_runs, rtol), "atol": np.full(n_runs, atol)}


def _linearization_shapes(z, run_data, cfg: _Config):
    """Shapes of :func:`_linearization`'s outputs for one run (residual, Jacobian, linear
    parameters, errors), from the continuous system's size: tracing the linearisation itself
    for them took 2.3 s, 40 % of the solver's tracing."""
    A, _, C_out = jax.eval_shape(lambda x: _continuous(x, cfg)[:3], z[: cfg.n_model])
    channels, n_samples = C_out.shape[0], run_data["weight"].shape[0]
    residuals = channels * n_samples
    shapes = ((residuals,), (residuals, z.shape[0]), (A.shape[0] + int(cfg.input_offset) + channels,),
              (channels, n_samples))
    return tuple(jax.ShapeDtypeStruct(shape, z.dtype) for shape in shapes)


def _nothing_kept(runs: int, shapes):
    """No best start (-1) and NaN for its linearisation, per run."""
    return jnp.full(runs, -1, jnp.int32), tuple(jnp.full((runs,) + v.shape, jnp.nan, v.dtype) for v in shapes)


def _residual_with_kaufman_jacobian(cfg: _Config):
    """``(z, data) -> _residual(z, data, cfg)`` whose derivative in z is Kaufman's Jacobian
    (:func:`_linearization`): what the optimistix solvers differentiate. It has the cost's
    gradient exactly (Jᵀr), and it is cheaper to compile and to evaluate than forward mode
    through every column of :func:`_system`."""

    @jax.custom_jvp
    def residual(z, data):
        return _residual(z, data, cfg)

    @residual.defjvp
    def _(primals, tangents):
        z, data = primals
        r, J = _linearization(z, data, cfg)[:2]
        return r, J @ tangents[0]

    return residual


def _solve_one(z0, fallback, data, cfg, solver, max_steps, cost_tol, rtol, atol):
    """An optimistix solver on one run and start (from the fallback if z0 cannot be simulated).

    A solve that reaches ``max_steps`` where a Gauss-Newton step would lower the cost by less
    than ``cost_tol`` residual variances (the pool's test) counts as converged: optimistix
    checks its tolerances only after an accepted step, and at the rounding floor of a
    noise-free fit every trust-region step can be rejected (dogleg on the seed loop: 200 of 200)."""
    fn = _residual_with_kaufman_jacobian(cfg)
    z0 = jnp.where(jnp.isfinite(_cost_of(fn(z0, data))), z0, fallback)
    sol = optx.least_squares(fn, _make_solver(solver, rtol, atol), z0, args=data, max_steps=max_steps,
                             throw=False, options={"jac": "fwd"})
    z = sol.value
    residual, J = _linearization(z, data, cfg)[:2]
    cost = jnp.sum(residual**2)
    stationary = _gauss_newton_stationary(residual, J, _relative_cost_tol(cost_tol, cfg, data["weight"]))
    code = _result_code(sol.result)
    code = jnp.where((sol.result == optx.RESULTS.nonlinear_max_steps_reached) & stationary,
                     _SOLVER_RESULTS.index("successful"), code)
    return z, cost, code, sol.stats["num_steps"]


def _gauss_newton_stationary(residual, J, ftol):
    """Whether a Gauss-Newton step from here would lower the cost |r|² by less than ``ftol``
    times it: |J J⁺ r|² < ftol |r|² (J⁺ by least squares, for a rank-deficient J too)."""
    decrease = jnp.sum((J @ jnp.linalg.lstsq(J, residual)[0]) ** 2)
    return decrease < ftol * jnp.sum(residual**2)


_RUN_ONCE = {"xla_backend_optimization_level": 0, "xla_llvm_disable_expensive_passes": True}
"""XLA options for programs that run once per fit (start fit, diagnosis, crossover): compiled
with little optimisation, they compile in about 2/3 of the time (clean campaign: 4.5 -> 2.9 s)
and run in well under a second either way. The solver's loop is compiled fully (it runs ~2x
slower unoptimised)."""

LANE_CHUNK = 32
"""Runs x starts solved together, vmapped (records of up to 2048 samples): the slots of
:func:`_lm_pool`, or groups run one after another (lax.map) for the optimistix solvers and
the start costs. Bounds memory."""


def lane_chunk(n_samples: int) -> int:
    """Lanes per group for records of ``n_samples``: fewer for long records (bounded memory)."""
    return max(1, min(LANE_CHUNK, (LANE_CHUNK * 2048) // max(int(n_samples), 1)))


def _chunked_map(f, xs, batch_size: int, *, whole_group: bool = False):
    """``lax.map(f, xs, batch_size=...)`` with the lanes padded (last lane repeated) to a whole
    number of groups: lax.map compiles a second copy of f for a remainder group.
    ``whole_group``: fewer lanes than a group are padded to one too, so that a lane's
    arithmetic does not follow the batch's size (for programs run once per fit)."""
    n = jax.tree.leaves(xs)[0].shape[0]
    if n <= batch_size and not whole_group:
        return jax.vmap(f)(xs)
    pad = -n % batch_size
    padded = jax.tree.map(lambda v: jnp.concatenate([v, jnp.repeat(v[-1:], pad, axis=0)]), xs) if pad else xs
    out = jax.vmap(f)(padded) if n <= batch_size else jax.lax.map(f, padded, batch_size=batch_size)
    return jax.tree.map(lambda v: v[:n], out)


def _map_lanes(one, z0, fallback, data):
    """``one(z, fallback, run_data)`` over every run and start, in groups of :func:`lane_chunk` lanes.

    z0, fallback ``[runs, starts, P]``, data leaves ``[runs, ...]`` -> outputs ``[runs, starts, ...]``.
    """
    runs, starts = z0.shape[:2]
    lanes = (jnp.reshape(z0, (runs * starts, -1)), jnp.reshape(fallback, (runs * starts, -1)),
             jax.tree.map(lambda v: jnp.repeat(v, starts, axis=0), data))
    out = _chunked_map(lambda lane: one(*lane), lanes, lane_chunk(data["weight"].shape[-1]))
    return jax.tree.map(lambda v: jnp.reshape(v, (runs, starts) + v.shape[1:]), out)


def _solve_lanes(starts, data, *, cfg, solver, max_steps, cost_tol, rtol, atol):
    """Solver results per run and start: :func:`_lm_pool`, or :func:`_map_lanes` of
    :func:`_solve_one` for the optimistix solvers (which keep no best start: -1, and NaN for
    its linearisation, which :func:`fit_oe` then computes). starts ``[runs, starts, 2, P]``: each
    start and its fallback."""
    z0, fallback = starts[:, :, 0], starts[:, :, 1]
    if solver == "lm":
        return _lm_pool(z0, fallback, data, cfg=cfg)
    one = functools.partial(_solve_one, cfg=cfg, solver=solver, max_steps=max_steps, cost_tol=cost_tol, rtol=rtol,
                            atol=atol)
    no_start, no_records = _nothing_kept(z0.shape[0], _linearization_shapes(
        z0[0, 0], jax.tree.map(lambda v: v[0], data), cfg))
    return _map_lanes(one, z0, fallback, data) + (no_start,) + no_records


_LM_LIMITS = ("max_steps", "cost_tol", "rtol", "atol")
_SOLVER_SETTINGS = ("cfg", "solver") + _LM_LIMITS  # static: the optimistix solvers build on them
_solve_batch = jax.jit(_solve_lanes, static_argnames=_SOLVER_SETTINGS)


@functools.partial(jax.jit, static_argnames=_SOLVER_SETTINGS + ("mesh",))
def _solve_sharded(starts, data, *, mesh, **settings):
    """:func:`_solve_lanes` with the runs axis split over ``mesh``'s ``"runs"`` axis (shard_map)."""
    spec = jax.sharding.PartitionSpec("runs")
    body = functools.partial(_solve_lanes, **settings)
    return jax.shard_map(body, mesh=mesh, in_specs=(spec, spec), out_specs=spec, check_vma=False)(starts, data)


def _plant_key(plant):
    """``(num, den)`` -> hashable float tuples, leading zeros trimmed; refuses what is not a
    finite, proper transfer function, naming what is wrong."""
    try:
        num, den = plant
        num, den = (np.trim_zeros(np.atleast_1d(np.asarray(p, float)), "f") for p in (num, den))
    except (TypeError, ValueError):
        raise ValueError(f"plant must be (num, den): two sequences of polynomial coefficients in s, highest power "
                         f"first; got {plant!r}") from None
    for name, p in (("numerator", num), ("denominator", den)):
        if p.ndim != 1:
            raise ValueError(f"plant {name} must be a flat sequence of coefficients (one transfer function), not "
                             f"an array of {p.ndim} dimensions; got {plant!r}")
        if p.size == 0 or not np.all(np.isfinite(p)):
            raise ValueError(f"plant {name} must be finite coefficients, not all zero; got {plant!r}")
    if num.size > den.size:
        raise ValueError(f"plant must be proper (num degree <= den degree); got num={tuple(num.tolist())}, "
                         f"den={tuple(den.tolist())}")
    return tuple(num.tolist()), tuple(den.tolist())


def _device_list(devices):
    if devices is None:
        return None
    if isinstance(devices, numbers.Integral) and not isinstance(devices, bool):
        devices = int(devices)
        available = jax.devices()
        if not 1 <= devices <= len(available):
            raise ValueError(f"devices={devices}: this process sees {len(available)} JAX device(s)")
        return available[:devices]
    wrong = TypeError(f"devices must be None, a number of devices or a sequence of jax.Device; got {devices!r}")
    try:
        listed = list(devices)
    except TypeError:
        raise wrong from None
    if not listed or not all(isinstance(d, jax.Device) for d in listed):
        raise wrong
    return listed


def _call_runs(runs_per_call: int, total: int, solver: str, shards: int = 1) -> int:
    """Runs in each solver call: ``runs_per_call`` (at most ``total``); for the pool, the runs
    per shard rounded up by :func:`~pvid_jax._numerics.padded_size`, so that batches of nearby
    sizes share one compiled program (about 10 s each). The padding runs are never
    started (:func:`_lm_pool`); the other solvers would solve them, so they are not padded."""
    runs = min(runs_per_call, total)
    if solver != "lm":
        return runs
    return shards * padded_size(-(-runs // shards))


def _call_rows(count: int, call_runs: int, shards: int):
    """Which of a group's ``count`` runs fills each of a call's ``call_runs`` rows, and which rows
    are live: shard s holds runs s, s + shards, ... (an equal share to one run, interleaved as
    the groups are), then padding (repeats of the last run)."""
    shard, position = np.divmod(np.arange(call_runs), call_runs // shards)
    run = shard + shards * position
    live = run < count
    return np.minimum(run, count - 1), live


def _solve_in_calls(devices, starts, data, runs_per_call, progress, threads, **settings):
    """:func:`_solve_on` over groups of at most ``runs_per_call`` runs, up to ``threads`` groups
    at a time, each from its own thread, calling ``progress(done, total)`` after each group, in
    order. The groups are interleaved (group g: runs g, g + G, ...), so that a campaign's blocks
    of runs of one kind (one condition's slower runs) share out between the threads; which
    group a run is in does not change its lanes. Every call has :func:`_call_runs` runs, the
    group's padded by repeats of its last run (marked not ``live``), so that every call has the
    same shapes."""
    total = starts.shape[0]
    runs_per_call = min(runs_per_call, total)
    shards = 1 if devices is None else len(devices)
    call_runs = _call_runs(runs_per_call, total, settings["solver"], shards)
    n_groups = -(-total // runs_per_call)
    members = [np.arange(g, total, n_groups) for g in range(n_groups)]

    def solve(runs):
        rows, live = _call_rows(len(runs), call_runs, shards)
        group = lambda x: x[runs[rows]]
        with float64():
            out = _solve_on(devices, group(starts), dict({k: group(v) for k, v in data.items()}, live=live),
                            **settings)
        order = np.argsort(rows[live])
        return tuple(v[live][order] for v in out)

    if n_groups == 1:
        out = solve(members[0])
        if progress is not None:
            progress(total, total)
        return out

    pool = concurrent.futures.ThreadPoolExecutor(max_workers=threads, thread_name_prefix="pvid_jax-solve")
    try:
        groups = [pool.submit(solve, runs) for runs in members]
        parts, done = [], 0
        for runs, group in zip(members, groups):
            parts.append(group.result())
            done += len(runs)
            if progress is not None:
                progress(done, total)
    except BaseException:  # a failing group, progress callback or Ctrl-C: drop the waiting groups
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown()
    order = np.argsort(np.concatenate(members))
    return tuple(np.concatenate(column)[order] for column in zip(*parts))


def _solver_threads(threads, devices, runs: int, solver: str) -> int:
    """Groups of runs solved at once, each from its own thread: ``threads``, or by default, on
    a CPU, its cores (one XLA program keeps about one core busy: the clean campaign's lane
    pool took 5.0-5.5 s as one call, 3.5-3.6 s as two halves from two threads on 2 cores);
    one on other devices and with ``devices`` (the devices run their shards concurrently), and
    one for the solvers other than the pool: their linear solves are LAPACK calls, and two
    programs running batched LAPACK calls at once deadlock jaxlib 0.10's CPU thread pool
    (``solver="dogleg"`` on 5 runs: every thread idle; 28 s with one thread)."""
    if devices is not None:
        if threads not in (None, 1):  # sharded calls (and their collectives) must come in one order
            raise ValueError(f"threads={threads!r} with devices: the devices already solve their shards at once")
        return 1
    if solver != "lm":
        if threads not in (None, 1):
            raise ValueError(f"threads={threads!r} with solver={solver!r}: only the default solver 'lm' runs "
                             "from several threads (the others' LAPACK calls deadlock there)")
        return 1
    if threads is None:
        available = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
        threads = available if jax.default_backend() == "cpu" else 1
    return max(1, min(int(threads), runs))


def _runs_layout(devices, runs):
    """The one-axis mesh over ``devices``, the runs' sharding on it, and the padding (repeats
    of the last run) that makes the runs a multiple of the devices."""
    mesh = jax.sharding.Mesh(np.array(devices), ("runs",))
    return mesh, jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("runs")), (-runs) % len(devices)


def _solve_on(devices, starts, data, **settings):
    """Solve every lane, on the default device or sharded over ``devices`` (runs axis)."""
    if devices is None:
        return tuple(np.asarray(v) for v in _solve_batch(jnp.asarray(starts), data, **settings))
    from jax.experimental import multihost_utils

    runs = starts.shape[0]
    mesh, sharding, pad = _runs_layout(devices, runs)

    def global_array(x):
        x = padded_rows(x, runs + pad)
        return jax.make_array_from_callback(x.shape, sharding, lambda index: x[index])

    out = _solve_sharded(global_array(starts), {k: global_array(v) for k, v in data.items()}, mesh=mesh, **settings)
    if jax.process_count() > 1:
        out = multihost_utils.process_allgather(out, tiled=True)
    return tuple(np.asarray(v)[:runs] for v in out)


def _solver_signature(devices, starts_shape, data, runs_per_call, **settings):
    """``(jitted, abstract arguments, keywords)`` of the solver calls :func:`_solve_in_calls`
    makes for starts of ``starts_shape`` and ``data`` (arrays or their shapes)."""
    runs = _call_runs(runs_per_call, starts_shape[0], settings["solver"], 1 if devices is None else len(devices))
    data = dict(data, live=jax.ShapeDtypeStruct((runs,), np.bool_))
    if devices is None:
        spec = lambda shape, dtype: jax.ShapeDtypeStruct((runs,) + tuple(shape[1:]), dtype)
        jitted = _solve_batch
    else:
        mesh, sharding, pad = _runs_layout(devices, runs)
        spec = lambda shape, dtype: jax.ShapeDtypeStruct((runs + pad,) + tuple(shape[1:]), dtype, sharding=sharding)
        jitted, settings = _solve_sharded, dict(settings, mesh=mesh)
    args = (spec(starts_shape, np.float64), {k: spec(v.shape, v.dtype) for k, v in data.items()})
    return jitted, args, settings


@contextlib.contextmanager
def _compiling_ahead(jobs):
    """Compile ``(jitted, abstract arguments, keywords)`` jobs one after another in a background
    thread while the enclosed block goes on (XLA compiles without holding the GIL). The
    programs land in JAX's own cache, where the calls find them. Yields one future per job:
    wait on a job's future before its call, or the call compiles it a second time. A job that
    fails is left for its call to raise, with the caller's traceback. If the block raises, the
    jobs not yet started are cancelled (one already compiling runs to its end)."""

    def compile_one(jitted, args, kwargs):
        try:
            with float64():
                jitted.lower(*args, **kwargs).compile()
        except Exception:  # noqa: BLE001 - the call raises it again, where the user sees it
            pass

    executor = concurrent.futures.ThreadPoolExecutor(max_workers=1, thread_name_prefix="pvid_jax-compile")
    futures = [executor.submit(compile_one, *job) for job in jobs]
    executor.shutdown(wait=False)
    try:
        yield futures
    except BaseException:
        for job in futures:
            job.cancel()
        raise


@functools.partial(jax.jit, static_argnames=("cfg",), compiler_options=_RUN_ONCE)
def _diagnose_batch(z, data, *, cfg):
    """Residuals, Kaufman's Jacobian, linear parameters and prediction errors at z ``[runs, P]``
    (:func:`_linearization`, per run). Kaufman's Jacobian J = (I - P_Phi) dt/dz gives the Cramér-Rao
    bound of the nonlinear parameters with the linear ones (x0, bias) estimated beside them:
    (JᵀJ)⁻¹ is the Schur complement of the joint information, once P_Phi is exact (this one
    carries the solver's ridge; the covariances project it again, :func:`_projected_exactly`).
    The exact (Golub-Pereyra)
    Jacobian of the projected residual adds a term in the range of Phi, proportional to the
    residual, which would only shrink the bound. :func:`_lm_pool` keeps the same at each run's
    best start; this program is compiled only where it did not (another solver, or the Padé
    range check chose another start)."""
    return _chunked_map(lambda lane: _linearization(*lane, cfg), (z, data), lane_chunk(data["weight"].shape[-1]), whole_group=True)


@functools.partial(jax.jit, static_argnames=("cfg",), compiler_options=_RUN_ONCE)
def _final_batch(z, data, *, cfg):
    """At each run's fitted z ``[runs, P]``: the whitened linear-parameter columns Phi
    (:func:`_system`), to project the Jacobian exactly (:func:`_projected_exactly`), and for a
    whitened fit the errors of the simulation (:func:`_simulation_errors`; None without a
    noise model, where they are the fit's own). Once per fit, not in the solver's loop (the
    simulation's errors there made a linearisation about 30 % dearer)."""
    whitened = cfg.noise[1] + cfg.noise[2] > 0

    def one(z_run, run_data):
        _, Phi, targets, bases = _system(z_run, run_data, cfg)
        return Phi, _simulation_errors(targets, bases, run_data, cfg) if whitened else None

    return _chunked_map(lambda lane: one(*lane), (z, data), lane_chunk(data["weight"].shape[-1]), whole_group=True)


@functools.partial(jax.jit, static_argnames=("cfg",), compiler_options=_RUN_ONCE)
def _full_jacobian_batch(z, data, *, cfg):
    """``[runs, channels·N, P_z + linear]`` the whitened Jacobian over every parameter at z,
    nothing projected: dt/dz with the linear parameters held, then their columns Phi (initial
    state, input offset, biases). The input offset's errors are read from it (its marginal
    bound, :func:`_offset_stderr`): the projected Jacobian has mixed the offset's column
    with z's."""
    def one(z_run, run_data):
        _, Phi, _, _, _, d_error = _linear_parts(z_run, run_data, cfg)
        return jnp.concatenate([d_error, Phi], axis=1)

    return _chunked_map(lambda lane: one(*lane), (z, data), lane_chunk(data["weight"].shape[-1]), whole_group=True)


# ---------------------------------------------------------------------------------------------
# initial estimate: ARX -> frequency response -> model parameters at each start delay
# ---------------------------------------------------------------------------------------------


PADE_PHASE_TOL_DEG = 1.0
"""A fit whose delay is a Padé approximant (``closed_loop=True``, ``delay="pade:N"``) has
found a delay only where the approximant's phase is within this of -ωτ at the crossover. Its
phase saturates at -N·180° (order 6 at 1° error: ωτ = 7.7), so a delay running off to
thousands of seconds turns it into an all-pass of -N·180°, for even N a loop with no delay
at all: a good simulation, but no delay (3 of the 43 closed-loop fits of ``campaign()``
before this check, tau 697-7226 s)."""


def _pade_phase_error_deg(order: int, x):
    """|arg Q(jx) + x| in degrees, Q the order-N Padé approximant of e^{-σ}, its phase
    continuous from 0 (a sum of factor angles)."""
    roots = np.roots(pade_coefficients(order)[::-1])
    x = np.asarray(x, float)
    angles = np.arctan2(x[..., None] - roots.imag, -roots.real) - np.arctan2(-roots.imag, -roots.real)
    return np.degrees(np.abs(x - 2.0 * np.sum(angles, axis=-1)))


def _delay_represented(cfg: _Config, z):
    """``[runs, starts]`` bool: each start's Padé delay is within :data:`PADE_PHASE_TOL_DEG` of
    e^{-jωτ} at its crossover (True for an interpolated delay, or where there is no crossing).
    The loop's magnitude, hence its crossover, does not depend on how the delay is represented."""
    order = cfg.loop_pade_order if cfg.closed_loop else cfg.pade_order
    if not order or not cfg.model.delay:
        return np.ones(z.shape[:2], bool)
    flat = np.reshape(z, (-1, z.shape[-1]))[:, : cfg.n_model]
    flat = np.where(np.all(np.isfinite(flat), axis=1, keepdims=True), flat, 0.0)
    with float64():
        physical = on_padded_rows(lambda x: _physical_batch(x, model=cfg.model, noise=("none", 0, 0))[0], flat)
    wc = _crossover_values(cfg.model, physical, cfg.plant)["wc"]
    with np.errstate(invalid="ignore"):
        error = _pade_phase_error_deg(order, np.where(np.isfinite(wc), wc, 0.0) * physical["tau"])
    return np.reshape(~(error > PADE_PHASE_TOL_DEG), z.shape[:2])


def _delay_within_burn_in(cfg: _Config, z, burn_in, xp=np):
    """``z.shape[:-1]`` bool: tau <= burn_in s, so that no fitted sample is predicted from
    input before the record (which the simulation can only take as the first sample held).
    ``xp``: NumPy, or jax.numpy inside a trace."""
    if not cfg.model.delay:
        return xp.ones(z.shape[:-1], bool)
    t = cfg.model.param_names.index("tau")
    tau = _forward(cfg.model.transforms[t], z[..., t], xp)
    return ~(tau > burn_in)


def _plant_at(plant, s, xp=np):
    """Yc(s) (1 without a plant) with the array module ``xp``: NumPy, or jax.numpy inside a trace."""
    if plant is None:
        return xp.ones_like(s)
    num, den = plant
    return xp.polyval(xp.asarray(num, float), s) / xp.polyval(xp.asarray(den, float), s)


def _plant_response(plant, omega):
    """Yc(jω) (NumPy, complex)."""
    return _plant_at(plant, 1j * np.asarray(omega, float))


def _plant_phase(plant, omega):
    """Continuous phase (rad) of the plant along omega > 0 (:func:`~pvid_jax.analysis.rational_phase`)."""
    omega = np.asarray(omega, float)
    return np.zeros_like(omega) if plant is None else rational_phase(*plant, omega)


def _band_weights(runs: Runs, grid):
    """Per run, the input's share of power in log bins around each frequency of its row of grid
    ``[runs, F]``, sqrt, floored."""
    weights = np.zeros(grid.shape)
    for i in range(runs.n_runs):
        ratio = np.sqrt(grid[i, 1] / grid[i, 0])
        edges_low, edges_high = grid[i] / ratio, grid[i] * ratio
        length = int(runs.lengths[i])
        x = runs.input[i, :length] - np.mean(runs.input[i, :length])
        power = np.abs(np.fft.rfft(x)) ** 2
        freq = 2 * np.pi * np.fft.rfftfreq(length, runs.dt)
        binned = np.array([power[(freq >= lo) & (freq < hi)].sum() for lo, hi in zip(edges_low, edges_high)])
        binned = binned / max(binned.max(), 1e-300)
        weights[i] = np.sqrt(np.maximum(binned, 1e-2))
    return weights


def _arx_shape_guess(arx, i, crossover, dt):
    """Natural frequency (rad/s) of the ARX model's least-damped complex pole pair above crossover."""
    a = np.asarray(arx.a[i], float)
    poles_z = np.roots(np.concatenate([[1.0], -a])) if a.size else np.array([])
    nyquist = np.pi / dt
    fallback = min(5.0 * crossover, 0.5 * nyquist)
    best = None
    for p in poles_z:
        if abs(p.imag) < 1e-9 or abs(p) <= 0:
            continue
        s = np.log(p) / dt
        wn = abs(s)
        zeta = -s.real / wn
        if 1.5 * crossover <= wn <= 0.9 * nyquist and 0.0 < zeta < 0.9:
            if best is None or zeta < best[1]:
                best = (wn, zeta)
    return fallback if best is None else best[0]


START_FIT_CHUNK = 512
"""Lanes of the frequency-domain start fit solved together: each group runs until its slowest
lane is done (a third of the 344 lanes of a 43-run campaign reach the 60-step limit), so a
few large groups do the same work in fewer, larger operations (43 runs: 0.90 -> 0.68 s with
groups of 32). Bounds memory for campaigns of thousands of runs."""

START_PRIOR = 0.05
"""Weight of the start fit's pull towards the model's default start, per unconstrained
(log) parameter: one e-fold costs as much as a 5 % misfit at one frequency. Without it a
start delay the data do not support is compensated by running parameters off (wn -> 1e100,
zeta -> 1e-100), and the solver cannot come back from there (zero gradient under exp)."""


def _freq_residual(z_free, args, model, tau_index):
    z0, grid, log_target, weights, free_start = args
    z = jnp.concatenate([z_free[:tau_index], z0[tau_index:tau_index + 1], z_free[tau_index:]]) \
        if tau_index is not None else z_free
    params = model.to_physical(z)
    response = model.frequency_response(params, grid)
    magnitude = jnp.log(jnp.abs(response))
    phase = model.phase(params, grid)
    return jnp.concatenate([weights * (magnitude - log_target[0]), weights * (phase - log_target[1]),
                            START_PRIOR * (z_free - free_start)])


@functools.partial(jax.jit, static_argnames=("model", "tau_index", "max_steps"), compiler_options=_RUN_ONCE)
def _freq_fit_batch(z0, grid, log_target, weights, *, model, tau_index, max_steps):
    """Frequency-domain fit of the model (delay fixed) to a target response, per run and start
    (grid ``[runs, F]``: each run's own)."""

    def one(z_start, grid, target, weight):
        free = z_start if tau_index is None else jnp.concatenate([z_start[:tau_index], z_start[tau_index + 1:]])
        args = (z_start, grid, target, weight, free)
        fn = lambda zf: _freq_residual(zf, args, model, tau_index)
        value, cost, _, _ = _levenberg_marquardt(fn, free, max_steps, 1e-6, 1e-8)
        start_cost = jnp.sum(fn(free) ** 2)
        better = jnp.isfinite(cost) & (cost < start_cost) & jnp.all(jnp.isfinite(value))
        chosen = jnp.where(better, value, free)
        if tau_index is None:
            return chosen
        return jnp.concatenate([chosen[:tau_index], z_start[tau_index:tau_index + 1], chosen[tau_index:]])

    runs, starts = z0.shape[:2]
    lanes = (jnp.reshape(z0, (runs * starts, -1)), jnp.repeat(grid, starts, axis=0),
             jnp.repeat(log_target, starts, axis=0), jnp.repeat(weights, starts, axis=0))
    out = _chunked_map(lambda lane: one(*lane), lanes, START_FIT_CHUNK)
    return jnp.reshape(out, (runs, starts, -1))


def _initial_estimates(runs: Runs, cfg: _Config, *, init, starts, delay_range, init_entry):
    """Unconstrained starts ``[runs, starts, P]``, the model's default starts before the
    frequency-domain fit (same shape) and the start delays."""
    from pvid_jax.analysis import crossover
    from pvid_jax.arx import fit_arx

    model = cfg.model
    # each run's grid from its own length (from its second whole cycle): not the batch's padding
    grids = {int(n): np.geomspace(max(2 * 2 * np.pi / (n * runs.dt), 0.05), 0.7 * np.pi / runs.dt, 48)
             for n in np.unique(runs.lengths)}
    grid = np.stack([grids[int(n)] for n in runs.lengths])  # [runs, F]
    if model.delay:
        delays = np.geomspace(delay_range[0], delay_range[1], starts) if starts > 1 else np.array([np.sqrt(delay_range[0] * delay_range[1])])
    else:
        delays = np.zeros(max(starts, 1))
    plant = cfg.plant
    starts_z = np.zeros((runs.n_runs, len(delays), cfg.n_params))
    if init == "arx":
        arx = fit_arx(runs, entry=init_entry)
        response = np.zeros(grid.shape, complex)
        wc0 = np.ones(runs.n_runs)
        for n, omega in grids.items():
            same = runs.lengths == n
            response[same] = arx.frequency_response(omega, plane="z")[same]
            guess = crossover(omega, response[same] * _plant_response(plant, omega)[None])
            wc0[same] = np.where(np.isfinite(guess["wc"]), guess["wc"], 1.0)
        weights = _band_weights(runs, grid)
    elif isinstance(init, dict):
        arx, response, wc0, weights = None, None, None, None
        optional = {"tau"} if model.delay else set()
        missing = [n for n in model.param_names if n not in init and n not in optional]
        unknown = sorted(set(init) - set(model.param_names))
        if missing or unknown:
            leave = " ('tau' may be left to the start delays)" if model.delay else " (it has no delay)"
            raise ValueError(f"init for model {model.name!r} needs {list(model.param_names)}{leave}; missing "
                             f"{missing}, not parameters of the model {unknown}")
        for name, value in init.items():
            if np.size(value) not in (1, runs.n_runs):
                raise ValueError(f"init[{name!r}] has {np.size(value)} values; it needs one, or one per run "
                                 f"({runs.n_runs})")
            if not np.all(np.isfinite(np.asarray(value, float))):
                raise ValueError(f"init[{name!r}] must be finite; got {value!r}")
        if "tau" in init:  # every start begins at the given delay
            one = np.size(init["tau"]) == 1  # a scalar, or [runs] of one run
            delays = np.full(len(delays), np.asarray(init["tau"], float).reshape(-1)[0] if one else np.nan)
    else:
        raise ValueError(f"Unknown init: {init!r}. It needs to be 'arx' or a dict of parameter values")
    for i in range(runs.n_runs):
        if isinstance(init, dict):
            p = {name: float(np.asarray(value, float).reshape(-1)[i if np.size(value) > 1 else 0])
                 for name, value in init.items()}
        else:  # once per run: the start delays leave the magnitude, so the gain, as it is
            plant_gain = abs(_plant_response(plant, np.array([wc0[i]]))[0])
            p = model.default_params(crossover=float(wc0[i]), magnitude=1.0 / plant_gain,
                                     neuromuscular=_arx_shape_guess(arx, i, wc0[i], runs.dt))
        if model.delay and not (isinstance(init, dict) and "tau" in init):
            p["tau"] = delays
        starts_z[i, :, : model.n_params] = model.to_unconstrained(p)
    fallback = starts_z.copy()
    if init == "arx":
        target_phase = np.unwrap(np.angle(response), axis=-1)
        with float64():
            default_phase = on_padded_rows(lambda z, omega: _start_phase(z, omega, model=model),
                                           starts_z[:, 0, : model.n_params], grid)
        # put the ARX phase on the branch of the start model at the lowest frequencies
        turns = np.round((default_phase[:, :3].mean(1) + delays[0] * grid[:, :3].mean(1) - target_phase[:, :3].mean(1))
                         / (2 * np.pi))
        target_phase = target_phase + 2 * np.pi * turns[:, None]
        log_target = np.stack([np.log(np.abs(response)), target_phase], axis=1)  # [runs, 2, F]
        good = np.all(np.isfinite(log_target), axis=(1, 2))
        tau_index = model.param_names.index("tau") if model.delay else None
        with float64():
            fitted = on_padded_rows(
                lambda z, omega, target, weight: _freq_fit_batch(z, omega, target, weight, model=model,
                                                                 tau_index=tau_index, max_steps=60),
                starts_z[:, :, : model.n_params], grid, np.where(np.isfinite(log_target), log_target, 0.0), weights)
        use = good[:, None, None] & np.all(np.isfinite(fitted), axis=-1, keepdims=True)
        starts_z[:, :, : model.n_params] = np.where(use, fitted, starts_z[:, :, : model.n_params])
        starts_z[:, :, cfg.n_model:] = _arx_noise_start(arx, cfg.noise)[:, None, :]
    return starts_z, fallback, delays


def _arx_noise_start(arx, noise) -> np.ndarray:
    """Noise parameters ``[runs, p + q]`` that start at the ARX noise model 1/A(q).

    With D = A_arx the whitened output error D(q)(y - G u) is the ARX equation error when
    G = B/A, so the prediction-error fit starts at the ARX solution's cost and can only
    improve on it. D of higher degree than A is padded (zero reflection coefficients); of
    lower degree, or when A is not stable, the start is white (z = 0).
    """
    kind, p, q = noise
    z = np.zeros((arx.a.shape[0], p + q))
    if kind == "none" or p == 0:
        return z
    for i, a in enumerate(np.asarray(arx.a)):
        poly = np.concatenate([[1.0], -np.asarray(a, float)])
        if poly.size - 1 > p or not np.all(np.isfinite(poly)):
            continue
        roots = np.roots(poly) if poly.size > 1 else np.zeros(0)
        if np.any(np.abs(roots) >= 0.999):  # keep tanh's argument finite
            poly = np.poly(roots * np.minimum(1.0, 0.999 / np.maximum(np.abs(roots), 1e-300))).real
        z[i, : poly.size - 1] = _noise.step_down(poly)
    return z


# ---------------------------------------------------------------------------------------------
# results
# ---------------------------------------------------------------------------------------------


def _rows_to_params(model: Model, theta):
    return {n: theta[j] for j, n in enumerate(model.param_names)}


def _params_to_rows(model: Model, params: dict, xp=np):
    """Physical values ``{name: [runs] or scalar}`` -> rows ``[runs, P]`` (or ``[P]``) in model
    order, with the array module ``xp``: NumPy, or jax.numpy inside a trace."""
    return xp.stack([xp.asarray(params[n], float) for n in model.param_names], axis=-1)


# Jitted per model (and plant): run eagerly, op by op, a first call compiled ~50 small programs.
@functools.partial(jax.jit, static_argnames=("model",), compiler_options=_RUN_ONCE)
def _responses(values, omega, *, model):
    """H(jω)·e^{-jωτ} ``[runs, F]`` and its continuous phase (rad) for parameter rows ``[runs, P]``
    at omega ``[F]`` (every run) or ``[runs, F]`` (a row per run)."""
    return _response_rows(values, omega, model)


def _response_rows(values, omega, model):
    one = lambda theta, w: (model.frequency_response(_rows_to_params(model, theta), w),
                            model.phase(_rows_to_params(model, theta), w))
    return jax.vmap(one, in_axes=(0, 0 if omega.ndim == 2 else None))(values, omega)


@functools.partial(jax.jit, static_argnames=("model",), compiler_options=_RUN_ONCE)
def _responses_with_jacobian(values, omega, *, model):
    """:func:`_responses` at omega ``[F]`` and d log(H(jω)·e^{-jωτ})/dθ ``[runs, F, P]`` (complex:
    Re is d ln|H|, Im is d arg H), in one program."""
    log_h = lambda theta: jnp.log(model.frequency_response(_rows_to_params(model, theta), omega))
    return _response_rows(values, omega, model) + (jax.vmap(jax.jacfwd(log_h))(values),)


@functools.partial(jax.jit, static_argnames=("model",), compiler_options=_RUN_ONCE)
def _start_phase(z, omega, *, model):
    """Continuous phase (rad) ``[runs, F]`` of the model at unconstrained parameter rows z, each
    at its row of omega ``[runs, F]``."""
    return jax.vmap(lambda zi, wi: model.phase(model.to_physical(zi), wi))(z, omega)


@functools.partial(jax.jit, static_argnames=("model", "plant"), compiler_options=_RUN_ONCE)
def _refine_crossover(values, log_w, *, model, plant):
    """Newton steps on log|L(jω)| = 0 in log ω from log_w ``[runs]``: (wc, H(j wc)·e^{-j wc τ})."""

    def gain_at(theta, lw):
        w = jnp.exp(lw)
        value = model.frequency_response(_rows_to_params(model, theta), w) * _plant_at(plant, 1j * w, jnp)
        return jnp.log(jnp.abs(value))

    refine = jax.vmap(jax.value_and_grad(gain_at, argnums=1))
    for _ in range(6):
        g, dg = refine(values, log_w)
        log_w = log_w - jnp.where(jnp.abs(dg) > 0, g / dg, 0.0)
    wc = jnp.exp(log_w)
    return wc, jax.vmap(lambda t, w: model.frequency_response(_rows_to_params(model, t), w))(values, wc)


@functools.partial(jax.jit, static_argnames=("model", "plant"), compiler_options=_RUN_ONCE)
def _loop_jacobians(values, wc, *, model, plant):
    """d(log|L|, arg L)/dθ ``[runs, 2, P]`` and d/dω ``[runs, 2]`` at wc."""

    def log_l(theta, w):
        value = model.frequency_response(_rows_to_params(model, theta), w) * _plant_at(plant, 1j * w, jnp)
        return jnp.stack([jnp.log(jnp.abs(value)), jnp.angle(value)])

    return (jax.vmap(jax.jacfwd(log_l, argnums=0))(values, wc), jax.vmap(jax.jacfwd(log_l, argnums=1))(values, wc))


@functools.partial(jax.jit, static_argnames=("model", "noise"), compiler_options=_RUN_ONCE)
def _physical_batch(z, *, model: Model, noise):
    """Per run of z ``[runs, P + noise]``: the physical parameters (name -> ``[runs]``), the
    Jacobian dθ/dz ``[runs, P, P]`` of the model's transforms, and the noise polynomials (C, D).
    One program: run op by op, these conversions compiled ~40 small programs (~1.5 s)."""
    P = model.n_params
    physical = jax.vmap(model.to_physical)(z[:, :P])
    rows = lambda zi: _params_to_rows(model, model.to_physical(zi), jnp)
    transform = jax.vmap(jax.jacfwd(rows))(jnp.where(jnp.isfinite(z[:, :P]), z[:, :P], 0.0))
    return physical, transform, jax.vmap(lambda zn: _noise.polynomials(noise, zn))(z[:, P:])


@dataclass(frozen=True, eq=False)
class FittedModel:
    """One run's fitted model: H(s)·e^{-tau s} (and the plant Yc, when given).

    Attributes:
        model: the :class:`~pvid_jax.models.Model` structure.
        params: name -> value (s, rad/s, gains in output/input units).
        plant: (num, den) of the known Yc, or None.
        x0: initial state of the realisation used in the fit; bias: output bias (per
            measured channel).
        noise_C, noise_D: the noise model H(q) = C(q)/D(q), monic, ascending powers of q^-1.
    """

    model: Model
    params: dict
    plant: tuple | None = None
    x0: np.ndarray | None = None
    bias: np.ndarray | None = None
    noise_C: np.ndarray = field(default_factory=lambda: np.ones(1))
    noise_D: np.ndarray = field(default_factory=lambda: np.ones(1))

    def __post_init__(self):
        if self.plant is not None:  # lists or arrays as fit_oe takes them (and hashable for its programs)
            object.__setattr__(self, "plant", _plant_key(self.plant))

    @property
    def tau(self) -> float:
        """The delay (s); 0 for a model without one."""
        return float(self.params.get("tau", 0.0))

    def transfer_function(self):
        """(num, den) of the rational part of H(s) (no delay), descending powers of s."""
        with float64():
            num, den = self.model.transfer_function({k: jnp.asarray(v) for k, v in self.params.items()})
            return np.asarray(num), np.asarray(den)

    def open_loop_transfer_function(self):
        """(num, den) of H(s)·Yc(s) (no delay); H(s) alone without a plant."""
        num, den = self.transfer_function()
        if self.plant is None:
            return num, den
        return np.polymul(num, self.plant[0]), np.polymul(den, self.plant[1])

    def state_space(self):
        """(A, B, C, D) NumPy of the realisation of H(s) (no delay)."""
        with float64():
            return tuple(np.asarray(v) for v in self.model.state_space({k: jnp.asarray(v) for k, v in self.params.items()}))

    def frequency_response(self, omega, *, open_loop: bool = True):
        """Complex response (absolute/rad) at omega (rad/s): H·e^{-jωτ}·Yc (open_loop) or H·e^{-jωτ}."""
        omega = np.asarray(omega, float)
        values = _params_to_rows(self.model, self.params)[None]
        with float64():
            h = on_padded_rows(lambda v: _responses(v, omega.ravel(), model=self.model)[0], values)[0]
        h = h.reshape(omega.shape)
        return h * _plant_response(self.plant, omega) if open_loop else h

    def crossover(self) -> dict:
        """dict(wc rad/s, phase_margin_deg deg, tau_e s) of the open loop (H·Yc when a plant is
        given), and in_band (:meth:`OEFit.crossover`)."""
        values = _crossover_values(self.model, {k: np.array([v]) for k, v in self.params.items()}, self.plant)
        out = {k: float(v[0]) for k, v in values.items()}
        return out | {"in_band": bool(_in_band(self.model, values["wc"])[0])}


def _in_band(model: Model, wc):
    """Whether each crossover exists and lies below the Nyquist frequency the model was fitted at."""
    nyquist = np.inf if model.nyquist is None else model.nyquist
    with np.errstate(invalid="ignore"):
        return np.isfinite(wc) & (np.asarray(wc) < nyquist)


def _crossover_values(model: Model, params: dict, plant, *, grid=None):
    """Crossover of L = H·e^{-jωτ}·Yc for params ``{name: [runs]}``: dict of ``[runs]`` arrays.

    The lowest |L| = 1 crossing on a dense log grid, refined by Newton steps on log|L| in
    log ω; the phase is continuous (sums of factor angles), so PM needs no unwrapping.
    """
    if grid is None:  # 500 points a decade from 1e-3 rad/s to 1e3 or ten times the Nyquist frequency
        top = max(1e3, 10.0 * model.nyquist) if model.nyquist else 1e3
        grid = np.geomspace(1e-3, top, int(round(500 * np.log10(top / 1e-3))))
    values = _params_to_rows(model, params)  # [runs, P]
    with float64():
        response, phase = on_padded_rows(lambda v: _responses(v, grid, model=model), values)
    with np.errstate(divide="ignore"):
        magnitude = np.log(np.abs(response))
    magnitude = magnitude + np.log(np.abs(_plant_response(plant, grid)))[None]
    found, k, fraction = first_crossing(magnitude)
    rows = np.arange(values.shape[0])
    with np.errstate(invalid="ignore"):
        log_w = np.log(grid[k]) + fraction * (np.log(grid[k + 1]) - np.log(grid[k]))
    log_w = np.where(found, log_w, 0.0)
    with float64():
        wc, response_at = on_padded_rows(lambda v, lw: _refine_crossover(v, lw, model=model, plant=plant), values, log_w)
    # continuous phase at wc: the grid's continuous phase at the bracket plus the (small)
    # principal-value step from there to wc
    response_at = response_at * _plant_response(plant, np.where(np.isfinite(wc), wc, 1.0))  # no crossing: NaN
    grid_response = np.exp(magnitude[rows, k] + 1j * (phase[rows, k] + _plant_phase(plant, grid[k])))
    phase_at = phase[rows, k] + _plant_phase(plant, grid[k]) + np.angle(response_at / grid_response)
    phase_margin_deg = 180.0 + np.degrees(phase_at)
    tau_e = np.radians(90.0 - phase_margin_deg) / wc
    nan = np.full(values.shape[0], np.nan)
    return {"wc": np.where(found, wc, nan), "phase_margin_deg": np.where(found, phase_margin_deg, nan),
            "tau_e": np.where(found, tau_e, nan)}


def _crossover_gradients(model: Model, params: dict, plant, wc):
    """d(wc, PM deg, tau_e)/dθ ``[runs, 3, P]`` by the implicit function theorem at |L(j wc)| = 1."""
    values = _params_to_rows(model, params)
    with float64():
        jac_theta, jac_w = on_padded_rows(lambda v, w: _loop_jacobians(v, w, model=model, plant=plant), values, wc)
    dwc = -jac_theta[:, 0, :] / jac_w[:, 0:1]
    dphase = jac_theta[:, 1, :] + jac_w[:, 1:2] * dwc
    return dwc, np.degrees(dphase), dphase


def _delta_stderr(grad, factor):
    """sqrt(gᵀ C g) = |Fᵀg| for grad ``[..., P]`` and the covariance's factor ``[..., P, K]``
    (C = F·Fᵀ, ``OEFit.covariance_factor``)."""
    return np.linalg.norm(np.einsum("...p,...pk->...k", grad, factor), axis=-1)


def _parameter_stderr(factor, undetermined):
    """``[runs, P]`` standard errors from the covariance factors ``[runs, P, K]``: their rows'
    norms, inf where ``undetermined``."""
    return np.where(undetermined, np.inf, np.linalg.norm(factor, axis=-1))


@dataclass(frozen=True, eq=False)
class OEFit:
    """Output-error fits of a batch of runs (arrays over runs, best start of each run).

    Attributes:
        model: the fitted :class:`~pvid_jax.models.Model`; plant: Yc (num, den) or None.
        params: name -> ``[runs]`` physical values (s, rad/s, gains).
        tau: ``[runs]`` delay (s) (0 for a model without a delay).
        converged: ``[runs]`` bool: the solver reported success, the cost is finite, tau is
            within the burn-in and, where the delay is a Padé approximant, it represents a
            delay (:data:`PADE_PHASE_TOL_DEG`).
        result: ``[runs]`` solver result names (``"successful"``, ``"nonlinear_max_steps_reached"``,
            ...), or where no start has a valid delay ``"delay_beyond_pade_range"`` /
            ``"delay_beyond_burn_in"``.
        n_steps: ``[runs]`` solver steps of the kept start.
        cost: ``[runs]`` Σ r² of the (whitened, rms-scaled) residuals at the optimum.
        start_costs: ``[runs, starts]`` final cost of every start; start_converged ``[runs,
            starts]`` whether each start converged; start_steps ``[runs, starts]`` its solver
            steps; start_delays ``[starts]`` (s).
        residual_variance: ``[runs]`` variance of the output's one-step prediction errors in
            output units² (of the output channel alone in a two-channel closed-loop fit).
        vaf: ``[runs]`` variance accounted for, 1 - var(y - ŷ)/var(y), ŷ the simulated output.
        r2: ``[runs]`` 1 - Σ(y - ŷ)²/Σy² (the seed's Eq. 14 form) of the simulated output.
        simulated: ``[runs, channels, samples]`` ŷ, the fitted model's simulated measured
            channels (no noise model; what vaf and r2 compare with y), NaN where not fitted:
            over the burn-in (``settings["burn_in_samples"]``, since the input before the
            record is unknown), over a run's last samples that the hold reads ahead (2 for
            ``"cubic"``, 1 for ``"foh"``: the input after the record is unknown too) and past
            each run's length. Its initial state and biases are those that fit y best in simulation
            (least squares, as MATLAB's compare estimates them); with a noise model they differ
            from ``x0`` and ``bias``, which minimise the whitened errors and, where the noise
            model nearly integrates, are barely determined. Channel 0 is the output; a
            closed-loop fit with a plant also simulates the error (channel 1, as
            ``runs.input``).
        whiteness_p: ``[runs]`` residual analysis: the Ljung-Box p-value of the whitened
            one-step prediction errors over 20 lags (or twice the noise model's parameters, if
            more), less the noise model's parameters (the smallest over the measured channels,
            times their number).
            Small (say < 0.01): the noise model has not whitened the errors. The standard
            errors allow for that (Morelli's correction), but a direct fit on closed-loop data
            is consistent only with a noise model that does whiten them: compare with
            ``closed_loop=True`` (README, "Noisy, closed-loop data").
        independence_p: ``[runs]`` residual analysis: the p-value that the whitened errors
            of the output are independent of the past 20 input samples (runs.input; a χ² on
            their regression, :func:`~pvid_jax._uncertainty.input_independence`, MATLAB's
            ``resid`` cross-correlation in one number). Small: the model misses input-driven
            dynamics. It assumes white errors, so read it where whiteness_p is not small.
        stderr: name -> ``[runs]`` standard errors with Morelli's correction for coloured
            residuals (the reported default; with a plant in closed loop over both channels,
            their cross-correlation included); stderr_cramer_rao: the uncorrected bounds. A
            delay or a positive parameter driven to ~0 (its transform at its limit) gets the
            bound over the parameter itself; inf where the data do not fix it (its transform
            underflowed to 0, a (wn, zeta) section at its limit, or a valley such as Kp, TL and
            TI large together).
        covariance, covariance_cramer_rao: ``[runs, P, P]`` over ``model.param_names``, the
            pseudo-inverse's: conditional on the directions the data do not fix (0 there, so
            the errors :meth:`crossover` and :meth:`bode` propagate are conditional on them
            too; the parameters with a share in them have stderr inf).
        covariance_factor, covariance_factor_cramer_rao: ``[runs, P, P_z]`` F with F·Fᵀ the
            covariance (P_z the model's and the noise model's parameters). The errors are
            propagated through it, as |Fᵀg|: always a variance, and accurate along a flat
            valley, where gᵀ(F·Fᵀ)g summed over the covariance's huge entries loses its digits
            to rounding (a review's fit with Kp 1.7e-55, TL 6.3e54 summed to -1.45 over terms
            of 1e10).
        correlation: ``[runs, P, P]`` parameter correlations (from ``covariance``; NaN in the
            rows of a parameter with stderr inf).
        delay_identifiable: ``[runs]`` False where |corr(tau, other)| > 0.95,
            stderr(tau) > 0.5·tau (or is not finite), or tau < dt/10 (driven to its lower
            bound, zero). A correlation with a parameter of infinite variance is undefined and
            not counted.
        log_likelihood: ``[runs]`` Gaussian log-likelihood of the one-step prediction errors
            over the fitted samples, each measured channel's variance at its maximum-likelihood
            value, in the measured output's units. n_estimated: parameters estimated per run
            (the model's, the noise model's, the initial state and the biases).
        aic, bic: ``[runs]`` -2·log_likelihood + 2·n_estimated (Akaike) and
            + n_estimated·log(residuals) (Schwarz). Lower is better; they compare fits of the
            same runs and samples (the same ``burn_in``, hold and measured channels) with
            different models or noise models, run by run (README, "Choosing a model").
        x0: ``[runs, n]`` initial state; bias: ``[runs, channels]`` output bias: the
            estimator's, which minimise the whitened errors (see ``simulated``).
        input_offset: ``[runs]`` the constant added to the input (``fit_oe(...,
            input_offset=True)``, in the input's units), else None: the estimator's, with x0
            and the bias (``simulated`` refits its own with them, unwhitened).
            input_offset_stderr, input_offset_stderr_cramer_rao: ``[runs]`` its standard
            errors (Morelli-corrected, and not), with every other parameter estimated beside
            it; inf where its column is in the span of the others (a mode near s = 0, a
            second integrator, makes it so). Under a noise model that nearly integrates an
            offset is loosely determined, and these say by how much.
        noise_C, noise_D: ``[runs, q+1]``, ``[runs, p+1]`` monic noise polynomials (q^-1).
        names, conditions: per run. settings: the options used.
    """

    model: Model
    plant: tuple | None
    params: dict
    tau: np.ndarray
    converged: np.ndarray
    result: tuple
    n_steps: np.ndarray
    cost: np.ndarray
    start_costs: np.ndarray
    start_converged: np.ndarray
    start_steps: np.ndarray
    start_delays: np.ndarray
    residual_variance: np.ndarray
    vaf: np.ndarray
    r2: np.ndarray
    simulated: np.ndarray
    whiteness_p: np.ndarray
    independence_p: np.ndarray
    stderr: dict
    stderr_cramer_rao: dict
    covariance: np.ndarray
    covariance_cramer_rao: np.ndarray
    covariance_factor: np.ndarray
    covariance_factor_cramer_rao: np.ndarray
    correlation: np.ndarray
    delay_identifiable: np.ndarray
    log_likelihood: np.ndarray
    n_estimated: int
    aic: np.ndarray
    bic: np.ndarray
    x0: np.ndarray
    bias: np.ndarray
    noise_C: np.ndarray
    noise_D: np.ndarray
    input_offset: np.ndarray | None = None
    input_offset_stderr: np.ndarray | None = None
    input_offset_stderr_cramer_rao: np.ndarray | None = None
    names: tuple = ()
    conditions: tuple = ()
    settings: dict = field(default_factory=dict)

    @property
    def n_runs(self) -> int:
        """Number of runs fitted."""
        return self.tau.shape[0]

    def model_for(self, i: int) -> FittedModel:
        """Run i's :class:`FittedModel`."""
        return FittedModel(model=self.model, params={k: float(v[i]) for k, v in self.params.items()},
                           plant=self.plant, x0=self.x0[i], bias=self.bias[i],
                           noise_C=self.noise_C[i], noise_D=self.noise_D[i])

    def frequency_response(self, omega, *, open_loop: bool = True) -> np.ndarray:
        """``[runs, freqs]`` complex (absolute/rad) at omega (rad/s): ``[freqs]`` for every run,
        or ``[runs, freqs]``, a row per run (NaN gives NaN, e.g. a sine a run lacks).

        open_loop=True: H(jω)·e^{-jωτ}·Yc(jω) (Yp·Yc when fitted with a plant); False: the
        fitted model H(jω)·e^{-jωτ} alone.
        """
        omega = np.atleast_1d(np.asarray(omega, float))
        if omega.ndim > 2 or (omega.ndim == 2 and omega.shape[0] != self.n_runs):
            raise ValueError(f"omega must be [freqs] or [runs = {self.n_runs}, freqs]; got shape {omega.shape}")
        values = _params_to_rows(self.model, self.params)
        with float64():
            if omega.ndim == 2:
                h = on_padded_rows(lambda v, w: _responses(v, w, model=self.model)[0], values, omega)
            else:
                h = on_padded_rows(lambda v: _responses(v, omega, model=self.model)[0], values)
        return h * _plant_response(self.plant, omega) if open_loop else h

    def bode(self, omega, *, open_loop: bool = True, corrected: bool = True) -> dict:
        """Magnitude and phase per run at omega (rad/s, > 0), with delta-method standard errors.

        What MATLAB's ``bode`` returns as mag, phase, sdmag and sdphase: the parameter
        covariance (Morelli-corrected when ``corrected``, else Cramér-Rao) propagated through
        d log H(jω)/dθ. The plant is known, so it moves the values (``open_loop``, as in
        :meth:`frequency_response`), not their errors.

        Returns dict: omega ``[F]``; magnitude_db, phase_deg, magnitude_db_stderr,
        phase_deg_stderr ``[runs, F]``. The phase is continuous (the factors' own angles, as
        :meth:`crossover` reads it), not wrapped into (-180°, 180°].
        """
        omega = np.atleast_1d(np.asarray(omega, float))
        if omega.ndim != 1 or not np.all(np.isfinite(omega) & (omega > 0)):
            raise ValueError(f"omega must be a 1-D array of positive, finite frequencies (rad/s); got {omega!r}")
        with float64():
            response, phase, jacobian = on_padded_rows(lambda v: _responses_with_jacobian(v, omega, model=self.model),
                                                       _params_to_rows(self.model, self.params))
        if open_loop:
            response = response * _plant_response(self.plant, omega)[None]
            phase = phase + _plant_phase(self.plant, omega)[None]
        factor = self.covariance_factor if corrected else self.covariance_factor_cramer_rao
        spread = lambda g: _delta_stderr(g, factor[:, None])
        return {"omega": omega, "magnitude_db": 20.0 * np.log10(np.abs(response)), "phase_deg": np.degrees(phase),
                "magnitude_db_stderr": 20.0 / np.log(10.0) * spread(jacobian.real),
                "phase_deg_stderr": np.degrees(spread(jacobian.imag))}

    def crossover(self, *, corrected: bool = True) -> dict:
        """Crossover of the open loop (H·Yc with a plant) per run, with delta-method errors.

        Returns dict of ``[runs]`` arrays: wc (rad/s), phase_margin_deg (deg), tau_e (s), and
        wc_stderr, phase_margin_deg_stderr, tau_e_stderr propagated from the parameter
        covariance (Morelli-corrected when ``corrected``, else Cramér-Rao) through the
        implicit-function gradients at |L(j wc)| = 1. NaN where there is no crossing between
        1e-3 rad/s and 1e3 rad/s (or ten times the Nyquist frequency, if that is higher). The
        errors are |Fᵀg| (``covariance_factor``).
        in_band: ``[runs]`` bool, False where there is no crossing or it lies above the
        Nyquist frequency π/dt of the samples fitted (``model.nyquist``): the fitted gain
        there is extrapolated, not measured, so such a wc (and its phase margin) is not a
        result of the data, even where the fit converged (README, "Status and known limits").
        """
        values = _crossover_values(self.model, self.params, self.plant)
        wc = values["wc"]
        safe_wc = np.where(np.isfinite(wc), wc, 1.0)
        dwc, dpm_deg, dphase = _crossover_gradients(self.model, self.params, self.plant, safe_wc)
        tau_e = values["tau_e"]
        dtau_e = -dphase / safe_wc[:, None] - np.where(np.isfinite(tau_e), tau_e, 0.0)[:, None] * dwc / safe_wc[:, None]
        factor = self.covariance_factor if corrected else self.covariance_factor_cramer_rao
        out = dict(values)
        for key, grad in (("wc", dwc), ("phase_margin_deg", dpm_deg), ("tau_e", dtau_e)):
            out[f"{key}_stderr"] = np.where(np.isfinite(wc), _delta_stderr(grad, factor), np.nan)
        out["in_band"] = _in_band(self.model, wc)
        return out


# ---------------------------------------------------------------------------------------------
# the public entry point
# ---------------------------------------------------------------------------------------------


def _prepare_data(runs: Runs, cfg: _Config, burn_in_samples: int):
    n = runs.n_samples
    lengths = runs.lengths
    k = np.arange(n)
    lookahead = 2 if cfg.hold == "cubic" else (1 if cfg.hold == "foh" else 0)
    weight = (runs.mask & (k[None] >= burn_in_samples) & (k[None] < (lengths[:, None] - lookahead))).astype(float)
    if cfg.closed_loop:
        if runs.forcing is None:
            raise DataError("closed_loop=True needs runs.forcing (the forcing function), but the runs have none")
        measured = np.stack([runs.output, runs.input], axis=1) if cfg.plant is not None else runs.output[:, None]
        forcing = runs.forcing
    else:
        measured = runs.output[:, None]
        forcing = np.zeros_like(runs.input) if runs.forcing is None else runs.forcing
    # each run's rms over a contiguous row: summed along a strided axis (a column-major batch),
    # NumPy's order, and the last bits, depend on the batch, and along a flat valley a scale
    # 2e-15 off took a review's run to another minimum alone than in its batch
    measured = np.ascontiguousarray(measured)
    scale = np.sqrt(np.sum(weight[:, None] * (measured - np.sum(weight[:, None] * measured, -1, keepdims=True)
                                              / weight.sum(-1)[:, None, None]) ** 2, -1) / weight.sum(-1)[:, None])
    if np.any(~(scale > 0)):
        bad = int(np.flatnonzero(~np.all(scale > 0, axis=1))[0])
        raise DataError(f"run {runs.names[bad]!r}: the output is constant over the fitted samples")
    drive, role = (forcing, "forcing") if cfg.closed_loop else (runs.input, "input")
    held = np.ptp(drive, axis=1) == 0  # Runs pads a run with its last real value
    if np.any(held):
        raise DataError(f"run {runs.names[int(np.flatnonzero(held)[0])]!r}: the {role} is constant over the run: it "
                        "excites nothing, so the model cannot be identified from it")
    return {"u": runs.input, "y": measured, "f": forcing, "weight": weight, "scale": scale,
            "burn_in": np.full(runs.n_runs, burn_in_samples * runs.dt)}


def fit_oe(
    runs: Runs,
    *,
    model,
    delay: str = "cubic",
    noise_model=DEFAULT_NOISE_MODEL,
    init="arx",
    starts: int = 8,
    closed_loop: bool = False,
    plant=None,
    forcing_enters: str = "error",
    solver: str = "lm",
    max_steps: int = 200,
    delay_range: tuple[float, float] = DEFAULT_DELAY_RANGE,
    burn_in: float | None = None,
    init_entry: int = 8,
    cost_tol: float = 1e-3,
    rtol: float = 1e-8,
    atol: float = 1e-10,
    loop_pade_order: int = LOOP_PADE_ORDER,
    devices=None,
    threads: int | None = None,
    runs_per_call: int | None = None,
    progress=None,
    input_offset: bool = False,
) -> OEFit:
    """Fit H(s)·e^{-tau s}, tau a continuous parameter, to every run by output error.

    The model output is simulated from the sampled input through the exact sampled-data
    discretisation of the delayed model (:mod:`pvid_jax.delay`) and fitted to the measured
    output, with each run's initial state and output bias estimated:

        y_k = [H(s) e^{-tau s} ũ](k dt) + (free response of x0)_k + B + v_k,
        minimise Σ_k eps_k²,  eps = D(q)/C(q) v  (eps = v without a noise model).

    Args:
        runs: :class:`~pvid_jax.runs.Runs`; input = the error e, output = the vehicle
            output (model Yp·Yc) or, with ``plant``, the pilot's output (model Yp). dt in s.
        model: a :class:`~pvid_jax.models.Model` or a name (``"crossover"``,
            ``"crossover-nm"``, ``"precision"``, ``"precision-k/s"``, ``"table1:N"``); see
            :mod:`pvid_jax.models` and :func:`~pvid_jax.models.rational_model`. It is fitted
            as ``model.sampled_at(runs.dt)`` (``fit.model``): every second-order section keeps
            its damped frequency below the Nyquist frequency pi/dt, where samples can place it.
        delay: how the sampled input is taken between samples, then delayed by tau exactly:
            ``"cubic"`` (Catmull-Rom, default), ``"foh"`` (linear), ``"zoh"`` (held), or
            ``"pade:N"`` (e^{-tau s} by an order-N Padé approximant, cubic input).
            Measured by this library on ``synthetic.seed_loop()`` (noise-free, truth
            tau = 0.150 s, K = 2, wn = 10 rad/s, zeta = 0.2), model ``"crossover-nm"``,
            default noise model: cubic tau 0.15019 s, K 2.00000, wn 9.9996, zeta 0.1991,
            crossover +0.004 %; foh tau 0.15218 s, zeta 0.1882 (-5.9 %), crossover +0.10 %;
            zoh tau 0.10946 s (the half-sample hold bias, -T/2 = -42 ms), zeta 0.1940.
            With tau under a sample, cubic and foh read the input sample at or after the
            output sample they predict; on closed-loop data with noise on the measured output
            a direct fit can exploit that and shrink tau (README, "Within a sample").
        noise_model: ``"arma:p,q"`` (default ``"arma:1,1"``, :data:`DEFAULT_NOISE_MODEL`) or
            ``"ar:p"``: a discrete noise model H(q) = C(q)/D(q) (monic, stable and minimum
            phase by a reflection-coefficient parametrisation) whose inverse whitens the
            output error (Box-Jenkins, the direct prediction-error method); None: plain output
            error (biased on closed-loop data with remnant; exact and a little faster on
            noise-free data).
        init: ``"arx"``: fit ARX (Table 1 entry ``init_entry``) to each run, then at each start
            delay fit the model's remaining parameters to the ARX frequency response
            (log-magnitude and phase, weighted by the input's power) as the start; or a dict
            name -> value (scalar or ``[runs]``) of physical start values, every parameter of
            the model; ``tau`` left out is taken from the start delays, given it replaces them
            (every start then begins there: use ``starts=1``; ``start_delays`` is NaN for a
            per-run tau).
        starts: number of start delays, spread geometrically over ``delay_range`` (s); all
            are fitted at once (a batch axis) and the lowest-cost start is kept per run.
        closed_loop: simulate the whole compensatory loop from ``runs.forcing`` and fit the
            measured output (with a plant: the pilot's output and the error). Consistent under
            remnant. The delay inside the loop is an order-``loop_pade_order`` Padé
            approximant (the cubic interpolation of a signal simulated inside the loop would
            be non-causal); the forcing itself is taken with the hold ``delay`` names
            (``"cubic"``, ``"foh"`` or ``"zoh"``; ``"pade:N"`` is refused: give
            ``loop_pade_order=N``). A start counts
            only where that approximant is within :data:`PADE_PHASE_TOL_DEG` of e^{-jωτ} at
            its crossover (a run with none: ``result`` ``"delay_beyond_pade_range"``).
        plant: known Yc as (num, den), descending powers of s. The model is then Yp;
            open-loop results (:meth:`OEFit.crossover`, :meth:`OEFit.frequency_response`)
            are for Yp·Yc.
        forcing_enters: with ``closed_loop`` and a plant: ``"error"`` (e = f - y) or
            ``"plant-input"`` (y = Yc (u + f), e = -y: a disturbance at the plant input).
        solver: ``"lm"`` (this library's batched Levenberg-Marquardt, default; with
            ``noise_model=None`` its steps are geodesically accelerated), ``"optimistix-lm"``,
            ``"gauss-newton"``, ``"dogleg"`` (optimistix; the last two with an SVD linear
            solve), or minimisers of the sum of squares: ``"bfgs"``, ``"lbfgs"``,
            ``"adam"`` (optax). Each runs per lane, not pooled, and differentiates the
            residual by the same Kaufman Jacobian as ``"lm"``. Measured on the seed loop, 2
            starts: noise-free, all but ``"adam"`` (200 steps, flagged) reach tau = 0.1502 s,
            ``"optimistix-lm"`` without meeting its step tolerance (flagged: the noise
            polynomials are free on noise-free data); with white noise ``"gauss-newton"``,
            undamped, put 2 of 16 crossovers 62-92 % low and failed on 2 (``"lm"`` and
            ``"dogleg"`` agree to 1e-3 on 3 of 4 realisations compared, 8.6 % vs 6.2 % error
            on the fourth).
        max_steps: solver step limit per start; a run that reaches it is flagged
            (``converged`` False), never hidden.
        delay_range: (low, high) s for the start delays.
        burn_in: seconds at the start of each run left out of the cost (its prediction
            depends on the input before the record); None: ``delay_range[1]`` + 3 samples.
            A start whose tau ends above it is kept only if no start's is within it, and the
            run is then flagged (``result`` ``"delay_beyond_burn_in"``: raise ``burn_in``).
        init_entry: Table 1 entry of the ARX start.
        cost_tol: ``"lm"`` stops a start when a step lowers the cost by less than ``cost_tol``
            times the residual variance (cost / number of residuals), or 10 steps by less than
            1000 times that (a stalled crawl along a flat valley); near a minimum the parameters
            are then within about sqrt(cost_tol) standard errors of it, for any record length.
            The other solvers stop by their own tolerances; one that reaches ``max_steps``
            where a Gauss-Newton step would lower the cost by less than ``cost_tol`` residual
            variances counts as converged (optimistix tests only after accepted steps; on the
            noise-free seed loop ``"dogleg"`` had every step rejected at the rounding floor).
        rtol, atol: solver tolerances on the unconstrained parameters and the residuals
            (``"lm"``: a rejected step shorter than ``rtol`` relative, a cost below ``atol``).
            For ``"lm"``, ``max_steps``, ``cost_tol``, ``rtol`` and ``atol`` are data to its
            compiled program: changing them compiles nothing new. The optimistix solvers are
            compiled for each set.
        loop_pade_order: Padé order of the delay in the closed-loop simulation.
        devices: None (JAX's default device), a number n (the first n of ``jax.devices()``)
            or a sequence of ``jax.Device``: the runs are split over these devices with
            ``jax.sharding`` (a one-axis mesh and ``shard_map``), padded to a multiple of
            their number. Under ``jax.distributed`` pass the global ``jax.devices()`` and
            call ``fit_oe`` with the same runs in every process. Results do not depend on it.
        threads: solve this many groups of runs at once, each from its own thread. None: on a
            CPU (with ``devices=None``), one per core, since one XLA program keeps about one
            core busy (the noise-free 43-run campaign on 2 cores: 1.4-1.7 times faster); else
            1 (and only 1 with ``devices`` or a solver other than ``"lm"``, whose LAPACK calls
            deadlock when two threads run them). Results do not depend on it. The threads run on
            JAX's default device: a ``jax.default_device(...)`` block around the call does not
            reach them (pass ``devices`` instead).
        runs_per_call: fit the runs in interleaved groups of at most this many (one compilation;
            the same results as one call). None: ``threads`` equal groups (all at once with
            one thread), or a multiple of ``threads`` groups of at most about four lane groups
            each when ``progress`` is given.
        progress: None, or a callable ``progress(done_runs, total_runs)`` called after each
            group (the ``pvid`` command uses it for its progress line).
        input_offset: also estimate a constant u0 added to the input, y = H e^{-tau s}(u + u0),
            with the initial state and the bias (linear, projected out): a pilot's trim on an
            integrating model's input, which integrates into a ramp in the output that x0 and
            the bias cannot follow. A trim m0 at the pilot's output ahead of Yc reads as
            u0 = m0 / Yp(0) (Yp(0) is known only where Yc's gain is: the fit is of Yp·Yc); u0
            is as well a constant offset of the error (the display). Only for an open-loop fit
            of a model with an integrator (with a ``plant`` the model is Yp: an integrating
            Yp): elsewhere a constant offset settles to a constant, which the output bias
            already absorbs (so u0 would not be identifiable), and such a call is refused.
            Its standard errors: ``OEFit.input_offset_stderr``.

    Returns:
        :class:`OEFit`.

    Numerics: every JAX computation runs in float64 inside a local context
    (:func:`pvid_jax._numerics.float64`); the global JAX configuration is never changed.
    Compiled once per (model, delay, noise model, loop, plant, solver settings) and data
    shape: fitting new data of the same shape does not recompile. Nearby numbers of runs share
    the programs too: their batches are padded to a power of two up to 16 runs (per solver call
    and shard), then to a multiple of 16 (the solver never starts the padding runs). Measured
    on the default campaign, after a 43-run fit: 42 runs 4.8 s with no compilation (a repeat:
    4.7 s), against 15.9 s unpadded.
    """
    cfg_model = get_model(model).sampled_at(runs.dt)
    device_list = _device_list(devices)
    hold, pade_order = _parse_delay(delay)
    noise = _noise.parse_noise_model(noise_model)
    if forcing_enters not in ("error", "plant-input"):
        raise ValueError(f"Unknown forcing_enters: {forcing_enters!r}. It needs to be one of ['error', 'plant-input']")
    if closed_loop and pade_order:  # was ignored: the loop's delay is loop_pade_order's approximant
        raise ValueError(f"delay={delay!r} with closed_loop=True: the delay inside the simulated loop is always a "
                         "Padé approximant of order loop_pade_order, and delay= names only how the forcing is taken "
                         "between samples ('cubic', 'foh' or 'zoh'); pass loop_pade_order instead")
    if forcing_enters == "plant-input" and (plant is None or not closed_loop):
        raise ValueError("forcing_enters='plant-input' needs closed_loop=True and a plant")
    if solver not in _SOLVERS:
        raise ValueError(f"Unknown solver: {solver!r}. It needs to be one of {list(_SOLVERS)}")
    for name, value in (("cost_tol", cost_tol), ("rtol", rtol), ("atol", atol)):
        if not (finite_real(value) and value > 0):
            raise ValueError(f"{name} must be a number > 0; got {value!r}")
    counts = {"starts": starts, "max_steps": max_steps, "loop_pade_order": loop_pade_order,
              "runs_per_call": runs_per_call, "threads": threads}
    for name, value in counts.items():
        optional = name in ("runs_per_call", "threads")
        if not (optional and value is None) and not whole_number(value, 1):
            raise ValueError(f"{name} must be a whole number >= 1; got {value!r}")
    if not (np.shape(delay_range) == (2,) and np.all(np.isfinite(np.asarray(delay_range, float)))
            and 0 < delay_range[0] <= delay_range[1]):
        raise ValueError(f"delay_range must be (low, high) s, finite, with 0 < low <= high; got {delay_range!r}")
    if burn_in is not None and not (finite_real(burn_in) and burn_in >= 0):
        raise ValueError(f"burn_in must be a finite number of seconds >= 0 (or None); got {burn_in!r}")
    plant_key = None if plant is None else _plant_key(plant)
    check_input_offset(input_offset, cfg_model, closed_loop=closed_loop)
    cfg = _Config(model=cfg_model, hold=hold, pade_order=pade_order, noise=noise, closed_loop=bool(closed_loop),
                  forcing_enters=forcing_enters, plant=plant_key, loop_pade_order=int(loop_pade_order),
                  dt=float(runs.dt), ridge=1e-9, input_offset=bool(input_offset))
    if burn_in is None:
        burn_in = delay_range[1] + 3 * runs.dt
    burn_in_samples = int(math.ceil(burn_in / runs.dt))
    for name, length in zip(runs.names, runs.lengths):
        if length - burn_in_samples < 4 * cfg.n_params + 10:
            parts = f"{cfg.n_model} of the model, {cfg.n_params - cfg.n_model} of the noise model"
            raise DataError(f"run {name!r}: {length} samples leave too few after a burn-in of {burn_in_samples} "
                            f"for {cfg.n_params} parameters ({parts}); it needs at least "
                            f"{burn_in_samples + 4 * cfg.n_params + 10}")
    data = _prepare_data(runs, cfg, burn_in_samples)
    threads = _solver_threads(threads, device_list, runs.n_runs, solver)
    if runs_per_call is None:
        # with progress, groups of about four lane groups
        most = max(1, 4 * lane_chunk(runs.n_samples) // int(starts)) if progress is not None else runs.n_runs
        groups = threads * -(-runs.n_runs // (threads * most))  # a multiple of the threads
        runs_per_call = -(-runs.n_runs // groups)
    limits = dict(max_steps=int(max_steps), cost_tol=float(cost_tol), rtol=float(rtol), atol=float(atol))
    settings = dict(cfg=cfg, solver=solver, **limits)
    solve_data = data
    if solver == "lm":  # the pool's limits are data: other limits compile nothing new
        solve_data = dict(data, **_lm_limits(runs.n_runs, **limits))
        settings.update(dict.fromkeys(_LM_LIMITS))
    z_spec = jax.ShapeDtypeStruct((ROW_CHUNK, cfg.n_params), np.float64)  # on_padded_rows' calls
    # Compiled while the start fit runs. Clean campaign, first call minus a repeat, alternating
    # processes: 9.5-11.6 s -> 7.1-7.5 s.
    jobs = [_solver_signature(device_list, (runs.n_runs, int(starts), 2, cfg.n_params), solve_data, runs_per_call,
                              **settings),
            (_physical_batch, (z_spec,), dict(model=cfg.model, noise=cfg.noise))]
    z_runs = jax.ShapeDtypeStruct((runs.n_runs, cfg.n_params), np.float64)
    if cfg.input_offset:
        jobs.append((_full_jacobian_batch, (z_runs, data), dict(cfg=cfg)))
    if solver != "lm":  # no best start kept by the solver: the diagnosis will be needed
        jobs.append((_diagnose_batch, (z_runs, data), dict(cfg=cfg)))
    jobs.append((_final_batch, (z_runs, data), dict(cfg=cfg)))
    estimate = functools.partial(_initial_estimates, runs, cfg, init=init, starts=int(starts), delay_range=delay_range,
                                 init_entry=init_entry)
    # a given start is checked before anything compiles (a bad one left a compilation running)
    given = None if isinstance(init, str) and init == "arx" else estimate()
    with _compiling_ahead(jobs) as ready:
        z0, fallback, delays = estimate() if given is None else given
        ready[0].result()
        with float64():
            # A start the data cannot simulate (the frequency-domain fit can push a mode the input
            # never excites to an absurd value) is replaced by the model's default start.
            z, cost, code, steps, kept, *diagnosis = _solve_in_calls(
                device_list, np.stack([z0, fallback], axis=2), solve_data, runs_per_call, progress, threads, **settings)
        best, code, start_converged = _best_starts(cfg, z, cost, code, burn_in_samples * runs.dt)
        rows = np.arange(runs.n_runs)
        z_best = z[rows, best]
        cost_best = cost[rows, best]
        code_best = code[rows, best]
        converged = start_converged[rows, best]
        # The solver kept each run's best start with its linearisation, unless the Padé range
        # check chose another start or the solver was not the pool's.
        redo = (kept != best) & np.isfinite(cost_best) & np.all(np.isfinite(z_best), axis=1)
        finite_z = np.where(np.isfinite(z_best), z_best, 0.0)
        if np.any(redo):
            for job in ready[2:]:
                job.result()
            with float64():
                again = _diagnose_batch(jnp.asarray(finite_z), data, cfg=cfg)
            diagnosis = [np.where(redo.reshape((-1,) + (1,) * (d.ndim - 1)), np.asarray(a), d)
                         for d, a in zip(diagnosis, again)]
        residual, jac_z, beta, simulation_error = diagnosis
        ready[-1].result()
        with float64():
            columns, simulated = _final_batch(jnp.asarray(finite_z), data, cfg=cfg)
        columns = np.asarray(columns)
        if simulated is not None:  # whitened: the simulation's x0 and bias differ from the fit's
            simulation_error = np.where(np.isfinite(simulation_error), np.asarray(simulated), simulation_error)
        full_jacobian = None
        if cfg.input_offset:
            ready[2].result()
            with float64():
                full_jacobian = np.asarray(_full_jacobian_batch(jnp.asarray(finite_z), data, cfg=cfg))
        ready[1].result()
    return _assemble(runs, cfg, data, z_best, cost_best, code_best, steps[rows, best], cost, start_converged, steps,
                     delays, converged,
                     residual, simulation_error, beta, jac_z, columns, full_jacobian,
                     settings=dict(delay=delay, noise_model=noise_model, init=init if isinstance(init, str) else "dict",
                                   starts=int(starts), closed_loop=bool(closed_loop), forcing_enters=forcing_enters,
                                   solver=solver, max_steps=int(max_steps), cost_tol=float(cost_tol),
                                   burn_in_samples=burn_in_samples, input_offset=bool(input_offset),
                                   init_entry=init_entry, loop_pade_order=int(loop_pade_order),
                                   devices=None if device_list is None else len(device_list)))


def check_input_offset(input_offset, model: Model, *, closed_loop: bool) -> None:
    """Refuse ``fit_oe(..., input_offset=...)`` where it is not a bool, or where a constant
    input offset would not be identifiable: it settles to a constant there, the output bias."""
    if not isinstance(input_offset, (bool, np.bool_)):
        raise ValueError(f"input_offset must be True or False; got {input_offset!r}")
    if not input_offset:
        return
    absorbed = "a constant offset settles to a constant there, which the output bias already absorbs"
    if closed_loop:
        raise ValueError(f"an input offset is not estimated in closed loop: inside the loop {absorbed}")
    if model.n_integrators == 0:
        raise ValueError(f"an input offset is not estimated for model {model.name!r}, which has no integrator: "
                         f"{absorbed}")


def _best_starts(cfg: _Config, z, cost, code, burn_in: float):
    """Per run, the best start with a valid delay (the best of all where none has one, then
    flagged); the result codes per start with the delay checks; which starts converged."""
    finite = np.isfinite(cost) & np.all(np.isfinite(z), axis=-1)
    represented = _delay_represented(cfg, z)
    within = _delay_within_burn_in(cfg, z, burn_in)
    valid = represented & within
    usable = finite & (valid | ~np.any(finite & valid, axis=1, keepdims=True))
    best = np.argmin(np.where(usable, cost, np.inf), axis=1)
    code = np.where(represented, code, _RESULT_NAMES.index("delay_beyond_pade_range"))
    code = np.where(within, code, _RESULT_NAMES.index("delay_beyond_burn_in"))
    return best, code, finite & (code == _RESULT_NAMES.index("successful"))


def _projected_exactly(Phi, J):
    """J ``[M, P]`` projected off the span of Phi's columns ``[M, L]``, through an orthonormal
    basis of it: Phi's left singular vectors, its columns equilibrated, those with s² at most
    :data:`~pvid_jax._uncertainty.RCOND` of the largest taken as its null space.

    The solver's Kaufman Jacobian projects with a ridge of 1e-9 on Phi's equilibrated Gram
    matrix, which steadies its steps but leaves Phi's directions below it unprojected: an
    initial state nearly collinear with another and the bias (s² 1e-10 of the largest) was
    taken as known, and the bounds of the parameters beside it came out low (heavy campaign
    run 1's Kp: 6.8e9 against 9.3e10 from the whole problem's Jacobian [dt/dz, Phi]).
    Projecting J again is enough: J = dt/dz - Phi·c for some c, whose share this removes.
    In NumPy, as a batched LAPACK call inside a compiled loop can deadlock (README)."""
    if not (np.all(np.isfinite(Phi)) and np.all(np.isfinite(J))):
        return np.full_like(J, np.nan)
    norms = np.linalg.norm(Phi, axis=0)
    basis, s, _ = np.linalg.svd(Phi / np.where(norms > 0, norms, 1.0), full_matrices=False)
    basis = basis[:, s**2 > _uncertainty.RCOND * s[0] ** 2]
    return J - basis @ (basis.T @ J)


PINNED_COLUMN = 1e-4
"""A parameter undetermined over z whose z column is at most this share of the largest is
pinned at its transform's limit (a valley's columns are O(1), only collinear)."""


def _physical_covariances(J, residual, T, *, pairs=(), channels, n_linear, n_residuals):
    """Factors ``[P, P_z]`` of the (Cramér-Rao, Morelli) covariances of the model's physical
    parameters (F·Fᵀ the covariance) from the Jacobian ``J`` over z (the model's P, then the
    noise model's) and dθ/dz ``T``: T·F_z, so T·Cov_z·Tᵀ; and ``[P]`` which parameters the
    data do not fix.

    A parameter pinned at its transform's limit (τ through softplus, or a positive parameter
    through exp, driven to ~0) has a z column that vanishes with dθ/dz, and the pseudo-inverse
    would give it variance 0 although the data bound it. Such a column (undetermined, at most
    PINNED_COLUMN of the largest, the parameter alone in its block of T) is taken over θ
    itself (J[:, k] / T[k, k], rescaled), exact to rounding. The (wn, zeta) pairs (indices
    ``pairs``) stay in z: their coordinates mix, and a row of T near 0 there leaves nothing to
    recover. Directions
    the data still do not fix keep the pseudo-inverse's 0 (the covariance is conditional on
    them); the parameters with a share in them are returned as undetermined."""
    P = T.shape[0]
    fit = dict(n_linear=n_linear, n_residuals=n_residuals)
    columns = np.linalg.norm(J[:, :P], axis=0)
    paired = np.zeros(P, bool)
    paired[[k for pair in pairs for k in pair]] = True
    svd = _uncertainty.kept_svd(J)
    undetermined = _uncertainty.undetermined(J, svd)[:P]
    # undetermined over z because its own column is small (not a valley, whose columns are O(1))
    pinned = (undetermined & (columns <= PINNED_COLUMN * np.max(columns)) & ~paired
              & (np.diagonal(T) != 0) & (columns > 0))
    M = T.copy()  # from the coordinates used to θ
    if pinned.any():
        # over θ_k, rescaled to the largest column's norm (u_k = θ_k·columns[k]/(|T_kk|·max)):
        # exact, and as well scaled as the others for the pseudo-inverse's relative cutoff
        k = np.flatnonzero(pinned)
        factor = np.max(columns) / columns[k]  # dz/du
        J = J.copy()
        J[:, k] *= factor
        M[:, k] = np.eye(P)[:, k] * (np.diagonal(T)[k] * factor)  # dθ/du
        svd = _uncertainty.kept_svd(J)
        undetermined = _uncertainty.undetermined(J, svd)[:P]
    cr, _ = _uncertainty.cramer_rao_factor(J, residual, svd=svd, **fit)
    mo = _uncertainty.morelli_factor(J, residual, channels=channels, svd=svd, **fit)
    return M @ cr[:P], M @ mo[:P], undetermined


def _offset_stderr(M, residual, k: int, *, channels, n_residuals):
    """(Cramér-Rao, Morelli) standard errors of the input offset, column k of the Jacobian M
    over every parameter (:func:`_full_jacobian_batch`): the bounds of the whole least-squares
    problem, its columns equilibrated, with :mod:`~pvid_jax._uncertainty`'s cut; inf where
    the data do not fix the offset (its column in the span of the others)."""
    if not (np.all(np.isfinite(M)) and np.all(np.isfinite(residual))):
        return np.nan, np.nan
    norms = np.linalg.norm(M, axis=0)
    norms = np.where(norms > 0, norms, 1.0)
    M = M / norms
    svd = _uncertainty.kept_svd(M)
    if _uncertainty.undetermined(M, svd)[k]:
        return np.inf, np.inf
    fit = dict(n_residuals=n_residuals, svd=svd)  # M holds every parameter: the fit's dof
    cr, _ = _uncertainty.cramer_rao_factor(M, residual, **fit)
    mo = _uncertainty.morelli_factor(M, residual, channels=channels, **fit)
    return float(np.linalg.norm(cr[k]) / norms[k]), float(np.linalg.norm(mo[k]) / norms[k])


def _assemble(runs, cfg, data, z_best, cost_best, code_best, steps, start_costs, start_converged, start_steps, delays,
              converged,
              residual, simulation_error, beta, jac_z, columns, full_jacobian, *, settings):
    model = cfg.model
    n_runs = runs.n_runs
    P = model.n_params
    with float64():
        physical, transform, C_D = on_padded_rows(lambda z: _physical_batch(z, model=model, noise=cfg.noise), z_best)
    weight = data["weight"]
    channels = cfg.channels
    n_linear = beta.shape[1]
    factor = np.full((n_runs, P, cfg.n_params), np.nan)
    factor_cr = np.full((n_runs, P, cfg.n_params), np.nan)
    undetermined = np.zeros((n_runs, P), bool)
    variance = np.full(n_runs, np.nan)
    vaf = np.full(n_runs, np.nan)
    r2 = np.full(n_runs, np.nan)
    whiteness_p = np.full(n_runs, np.nan)
    independence_p = np.full(n_runs, np.nan)
    log_likelihood = np.full(n_runs, np.nan)
    offset_sd, offset_sd_cr = np.full(n_runs, np.nan), np.full(n_runs, np.nan)
    n_states = beta.shape[1] - channels - int(cfg.input_offset)
    n_used = weight.sum(-1)
    pairs = [(model.param_names.index(wn), model.param_names.index(zeta)) for wn, zeta in model.second_order_pairs]
    for i in range(n_runs):
        J = _projected_exactly(columns[i], jac_z[i])
        if not np.all(np.isfinite(J)) or not np.all(np.isfinite(residual[i])):
            continue
        fitted = int(round(channels * n_used[i]))  # not the padding and burn-in rows
        factor_cr[i], factor[i], undetermined[i] = _physical_covariances(
            J, residual[i], transform[i], pairs=pairs, channels=channels, n_linear=n_linear, n_residuals=fitted)
        by_channel = np.reshape(residual[i], (channels, -1))
        # the output channel's one-step errors, with the whole fit's dof correction
        variance[i] = (by_channel[0] @ by_channel[0] * fitted / max(fitted - J.shape[1] - n_linear, 1)
                       / n_used[i] * data["scale"][i, 0] ** 2)
        used = weight[i] > 0
        y = data["y"][i, 0, used]
        err = simulation_error[i, 0, used]
        vaf[i] = 1.0 - np.var(err) / np.var(y)
        r2[i] = 1.0 - np.sum(err**2) / np.sum(y**2)
        n_noise = cfg.noise[1] + cfg.noise[2]
        per_channel = [_uncertainty.ljung_box(r[used], lags=_uncertainty.whiteness_lags(n_noise), fitted=n_noise)
                       for r in by_channel]
        whiteness_p[i] = min(1.0, channels * np.min(per_channel))  # NaN if any channel has no test
        independence_p[i] = _uncertainty.input_independence(by_channel[0], data["u"][i], used,
                                                            lags=_uncertainty.WHITENESS_LAGS)
        log_likelihood[i] = _uncertainty.gaussian_log_likelihood(by_channel, n_used[i], data["scale"][i])
        if full_jacobian is not None:
            offset_sd_cr[i], offset_sd[i] = _offset_stderr(full_jacobian[i], residual[i], cfg.n_params + n_states,
                                                           channels=channels, n_residuals=fitted)
    # a parameter the data do not fix: inf, where the covariance (conditional on it) has 0
    sd, sd_cr = _parameter_stderr(factor, undetermined), _parameter_stderr(factor_cr, undetermined)
    cov, cov_cr = (np.einsum("rpk,rqk->rpq", f, f) for f in (factor, factor_cr))
    corr = np.stack([_uncertainty.correlation(np.where(np.outer(u, u) & np.eye(P, dtype=bool), np.inf, c))
                     for c, u in zip(cov, undetermined)])
    tau = physical["tau"] if model.delay else np.zeros(n_runs)
    if model.delay:
        t = model.param_names.index("tau")
        others = np.delete(np.abs(corr[:, t, :]), t, axis=1)
        # a correlation with a parameter the data do not fix (infinite variance) is undefined
        # and says nothing of tau; tau's own variance must be finite
        worst = np.max(np.where(np.isnan(others), 0.0, others), axis=1)
        identifiable = (worst <= 0.95) & (sd[:, t] <= 0.5 * tau) & (tau >= 0.1 * runs.dt)
    else:
        identifiable = np.zeros(n_runs, bool)
    n_estimated = z_best.shape[1] + n_linear
    aic, bic = _uncertainty.information_criteria(log_likelihood, n_estimated, channels * n_used)
    simulated = np.where(weight[:, None, :] > 0, data["y"] - simulation_error, np.nan)  # the samples vaf reads
    return OEFit(
        model=model, plant=cfg.plant, params=physical, tau=tau, converged=converged,
        result=tuple(_RESULT_NAMES[c] for c in code_best), n_steps=np.asarray(steps), cost=cost_best,
        start_costs=start_costs, start_converged=start_converged, start_steps=np.asarray(start_steps),
        start_delays=np.asarray(delays),
        residual_variance=variance, vaf=vaf, r2=r2, simulated=simulated, whiteness_p=whiteness_p,
        independence_p=independence_p,
        stderr={n: sd[:, j] for j, n in enumerate(model.param_names)},
        stderr_cramer_rao={n: sd_cr[:, j] for j, n in enumerate(model.param_names)},
        covariance=cov, covariance_cramer_rao=cov_cr, covariance_factor=factor, covariance_factor_cramer_rao=factor_cr,
        correlation=corr, delay_identifiable=identifiable,
        log_likelihood=log_likelihood, n_estimated=int(n_estimated), aic=aic, bic=bic,
        x0=beta[:, :n_states], bias=beta[:, beta.shape[1] - channels:],
        input_offset=beta[:, n_states] if cfg.input_offset else None,
        input_offset_stderr=offset_sd if cfg.input_offset else None,
        input_offset_stderr_cramer_rao=offset_sd_cr if cfg.input_offset else None,
        noise_C=C_D[0], noise_D=C_D[1], names=runs.names, conditions=runs.conditions, settings=settings,
    )
