"""Tests of pvid_jax.delay against independent references.

References: scipy.signal.cont2discrete + a whole-sample shift (whole delays), a fine-grid
scipy.signal.lsim of the interpolated, delayed input (fractional delays), float64 central
finite differences (gradients in tau), python-control's pade (Padé coefficients), the exact
phase -ω·tau of the delay, and invariants (continuity, the zoh direct-term jump, batching).
"""

import control
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.interpolate
import scipy.signal

from pvid_jax import delay

DT = 1 / 12  # s, the seed's sample time
N_SAMPLES = 80
FINE = 200  # fine-grid points per sample in the lsim reference


def _state_space(num, den):
    A, B, C, D = scipy.signal.tf2ss(num, den)
    return A, B[:, 0], C[0], float(D[0, 0])


# The seed's simulated open loop K·ωn²/(s(s² + 2ζωn s + ωn²)) (K = 2, ωn = 10 rad/s,
# ζ = 0.2: a lightly damped mode near the Nyquist band) and a model with D != 0.
MODELS = {
    "crossover-nm": _state_space([200.0], [1.0, 4.0, 100.0, 0.0]),
    "lead-lag D!=0": _state_space([1.0, 2.0], [1.0, 5.0]),
}


def _random_run(n_states, seed=0):
    rng = np.random.default_rng(seed)
    return rng.standard_normal(N_SAMPLES), 0.5 * rng.standard_normal(n_states)


def _simulate(model, tau, u, x0, method, **options):
    A, B, C, D = model
    disc = delay.discretize(A, B, C, D, tau, dt=DT, method=method)
    return np.asarray(delay.simulate(disc, u, x0, **options))


def _held_input(u, steps, per_sample, method):
    """The reference hold ũ(t) of the edge-extended samples, built independently (numpy/scipy).

    ``steps``: integer times t / (DT/per_sample), so the knots fall on the grid exactly.
    """
    pad = 8 + int(max(0, -steps.min()) // per_sample)
    extended = np.pad(u, (pad, pad), mode="edge")
    index = np.floor_divide(steps, per_sample) + pad  # integer arithmetic: exact at knots
    r = np.mod(steps, per_sample) / per_sample
    if method == "zoh":
        return extended[index]
    if method == "foh":
        return extended[index] * (1 - r) + extended[index + 1] * r
    knots = (np.arange(extended.size) - pad) * DT
    slopes = np.gradient(extended, DT)  # Catmull-Rom: (u_{j+1} - u_{j-1}) / (2 dt) inside
    spline = scipy.interpolate.CubicHermiteSpline(knots[1:-1], extended[1:-1], slopes[1:-1])
    return spline(steps * (DT / per_sample))


def _fine_reference(model, delay_steps, u, x0, method, per_sample):
    """Sampled output of the continuous model driven by the held input delayed by
    delay_steps·DT/FINE, simulated by lsim on a grid of DT/per_sample.

    lsim integrates a piecewise constant (zoh) or linear (foh) input exactly, and the held
    input is exactly that for zoh and foh; for cubic the caller removes the O(h^2) error of
    lsim's linear interpolation by Richardson extrapolation.
    """
    A, B, C, D = model
    steps = np.arange((N_SAMPLES - 1) * per_sample + 1)
    held = _held_input(u, steps - delay_steps * (per_sample // FINE), per_sample, method)
    system = (A, B[:, None], C[None, :], np.array([[D]]))
    _, y, _ = scipy.signal.lsim(
        system, held, steps * (DT / per_sample), X0=x0, interp=(method != "zoh")
    )
    return y[::per_sample]


def _relative_error(y, reference):
    return np.max(np.abs(y - reference)) / np.max(np.abs(reference))


@pytest.mark.parametrize("propagation", ["scan", "associative", "blocked"])
@pytest.mark.parametrize("whole_samples", [0, 2, 5])
@pytest.mark.parametrize("method", ["zoh", "foh"])
@pytest.mark.parametrize("name", list(MODELS))
def test_whole_sample_delay_equals_cont2discrete_and_shift(name, method, whole_samples, propagation):
    model = MODELS[name]
    A, B, C, D = model
    u, x0 = _random_run(A.shape[0])
    if method == "foh":
        # scipy's foh state is x_k - Γ2 u_k; start from rest (x0 = 0, u_0 = 0) so both agree.
        u[0] = 0.0
        x0 = np.zeros_like(x0)
    with jax.enable_x64(True):
        y = _simulate(model, whole_samples * DT, u, x0, method, propagation=propagation)
    discrete = scipy.signal.cont2discrete(
        (A, B[:, None], C[None, :], np.array([[D]])), DT, method=method
    )
    shifted = np.concatenate([np.full(whole_samples, u[0]), u[: N_SAMPLES - whole_samples]])
    _, reference, _ = scipy.signal.dlsim(discrete, shifted, x0=x0)
    # measured: <= 4e-15 relative
    assert _relative_error(y, reference[:, 0]) < 1e-12


@pytest.mark.parametrize("fraction_steps", [74, 1, 199])  # φ = 0.37, 0.005, 0.995
@pytest.mark.parametrize("whole_samples", [0, 3])
@pytest.mark.parametrize("method", ["zoh", "foh", "cubic"])
@pytest.mark.parametrize("name", list(MODELS))
def test_fractional_delay_equals_fine_grid_simulation(name, method, whole_samples, fraction_steps):
    model = MODELS[name]
    u, x0 = _random_run(model[0].shape[0], seed=1)
    delay_steps = whole_samples * FINE + fraction_steps  # in units of DT/FINE
    tau = delay_steps * DT / FINE
    with jax.enable_x64(True):
        y = _simulate(model, tau, u, x0, method)
    reference = _fine_reference(model, delay_steps, u, x0, method, FINE)
    if method == "cubic":
        finer = _fine_reference(model, delay_steps, u, x0, method, 2 * FINE)
        reference = (4 * finer - reference) / 3  # Richardson: the h^2 term cancels
    # measured: zoh/foh <= 3e-14 (the reference is exact), cubic <= 3e-10 relative
    tolerance = 1e-8 if method == "cubic" else 1e-11
    assert _relative_error(y, reference) < tolerance


@pytest.mark.parametrize("method", ["zoh", "foh", "cubic"])
@pytest.mark.parametrize("name", list(MODELS))
def test_continuous_across_whole_samples(name, method):
    model = MODELS[name]
    u, x0 = _random_run(model[0].shape[0], seed=2)
    boundary = 3 * DT
    with jax.enable_x64(True):
        before = _simulate(model, boundary - 1e-9, u, x0, method)
        after = _simulate(model, boundary + 1e-9, u, x0, method)
    D = model[3]
    if method == "zoh" and D != 0:
        # Invariant: the held input jumps, so y jumps by exactly D·(u_{k-4} - u_{k-3}).
        shifted = np.pad(u, (5, 0), mode="edge")
        jump = D * (shifted[1 : N_SAMPLES + 1] - shifted[2 : N_SAMPLES + 2])
        assert np.max(np.abs(after - before - jump)) < 1e-7
    else:
        # |dy/dtau| <= ~30 here, so a 2e-9 s step moves y by <= 6e-8; measured <= 4e-8.
        assert np.max(np.abs(after - before)) < 1e-7


def _tau_jacobian_and_differences(model, tau, u, x0, method, step=1e-6):
    A, B, C, D = model

    def output(delay_s, forward_only=False):
        disc = delay.discretize(A, B, C, D, delay_s, dt=DT, method=method, forward_only=forward_only)
        return delay.simulate(disc, u, x0)

    with jax.enable_x64(True):
        forward = np.asarray(jax.jacfwd(output)(tau))
        forward_only = np.asarray(jax.jacfwd(lambda d: output(d, forward_only=True))(tau))
        reverse = np.asarray(jax.grad(lambda d: jnp.sum(output(d)))(tau))
        differences = (np.asarray(output(tau + step)) - np.asarray(output(tau - step))) / (2 * step)
    return forward, forward_only, reverse, differences


# Gradients in tau. y = C x is C^2 in tau for cubic, C^1 for foh (its second derivative
# jumps at whole samples) and C^0 for zoh (the derivative itself jumps there). With a
# direct term D != 0, y follows ũ(k dt - tau) directly: foh then has a kink at whole
# samples, so the crossing check is cubic-only for that model.
GRADIENT_CASES = [
    # (model, method, where, relative tolerance); measured errors in the comments
    ("crossover-nm", "cubic", "left", 1e-7),  # 5e-10
    ("crossover-nm", "cubic", "right", 1e-7),  # 5e-10
    ("crossover-nm", "cubic", "across", 1e-7),  # 1e-9
    ("crossover-nm", "foh", "left", 1e-7),  # 2e-10
    ("crossover-nm", "foh", "right", 1e-7),  # 2e-10
    ("crossover-nm", "foh", "across", 1e-4),  # 4e-6: O(step · jump of y'')
    ("crossover-nm", "zoh", "left", 1e-7),
    ("crossover-nm", "zoh", "right", 1e-7),
    ("lead-lag D!=0", "cubic", "left", 1e-7),
    ("lead-lag D!=0", "cubic", "right", 1e-7),
    ("lead-lag D!=0", "cubic", "across", 1e-4),  # D·ũ(k dt - tau) is only C^1
    ("lead-lag D!=0", "foh", "left", 1e-7),
    ("lead-lag D!=0", "foh", "right", 1e-7),
]


@pytest.mark.parametrize(("name", "method", "where", "tolerance"), GRADIENT_CASES)
def test_tau_gradient_matches_finite_differences(name, method, where, tolerance):
    model = MODELS[name]
    u, x0 = _random_run(model[0].shape[0], seed=3)
    boundary = 2 * DT
    tau = {"left": boundary - 1e-3, "right": boundary + 1e-3, "across": boundary}[where]
    forward, forward_only, reverse, differences = _tau_jacobian_and_differences(model, tau, u, x0, method)
    scale = np.max(np.abs(differences))
    assert np.max(np.abs(forward - differences)) / scale < tolerance
    assert np.max(np.abs(forward_only - differences)) / scale < tolerance  # discretize(forward_only=True)
    # Reverse mode (jax.grad of the sum) agrees with forward mode.
    assert abs(reverse - differences.sum()) / np.abs(differences).sum() < tolerance


@pytest.mark.parametrize("method", ["foh", "cubic"])
def test_tau_gradient_continuous_across_whole_samples(method):
    # Invariant: the derivative has no jump at a whole sample for foh and cubic (D = 0).
    model = MODELS["crossover-nm"]
    u, x0 = _random_run(model[0].shape[0], seed=4)
    left, _, _, _ = _tau_jacobian_and_differences(model, 2 * DT - 1e-9, u, x0, method)
    right, _, _, _ = _tau_jacobian_and_differences(model, 2 * DT + 1e-9, u, x0, method)
    # measured: <= 2e-6 of max |dy/dtau| (the second derivative times 2e-9 s)
    assert np.max(np.abs(left - right)) / np.max(np.abs(left)) < 1e-5


def test_tau_gradient_finite_at_zero_delay():
    model = MODELS["crossover-nm"]
    u, x0 = _random_run(model[0].shape[0], seed=5)
    forward, _, reverse, _ = _tau_jacobian_and_differences(model, 0.0, u, x0, "cubic")
    with jax.enable_x64(True):
        one_sided = (
            _simulate(model, 1e-6, u, x0, "cubic") - _simulate(model, 0.0, u, x0, "cubic")
        ) / 1e-6
    assert np.all(np.isfinite(forward)) and np.isfinite(reverse)
    assert np.max(np.abs(forward - one_sided)) / np.max(np.abs(one_sided)) < 1e-4


def test_free_response_equals_zoh_initial_state_response():
    A, B, C, D = MODELS["crossover-nm"]
    discrete = scipy.signal.cont2discrete((A, B[:, None], C[None, :], np.array([[D]])), DT)
    with jax.enable_x64(True):
        disc = delay.discretize(A, B, C, D, 0.21, dt=DT, method="cubic")
        basis = np.asarray(delay.free_response(disc, N_SAMPLES))
    for i in range(A.shape[0]):
        _, reference, _ = scipy.signal.dlsim(discrete, np.zeros(N_SAMPLES), x0=np.eye(A.shape[0])[i])
        assert np.max(np.abs(basis[:, i] - reference[:, 0])) < 1e-10 * np.max(np.abs(reference))


def test_forced_plus_free_response_is_simulate():
    # Invariant: simulate is linear in x0 (what the estimator's variable projection uses).
    A, B, C, D = MODELS["lead-lag D!=0"]
    u, x0 = _random_run(A.shape[0], seed=6)
    with jax.enable_x64(True):
        disc = delay.discretize(A, B, C, D, 0.3, dt=DT, method="cubic")
        combined = delay.forced_response(disc, u) + delay.free_response(disc, N_SAMPLES) @ x0
        assert np.max(np.abs(np.asarray(combined - delay.simulate(disc, u, x0)))) < 1e-13


def test_vmap_over_runs_equals_loop_and_does_not_recompile():
    A, B, C, D = MODELS["crossover-nm"]
    rng = np.random.default_rng(7)
    inputs = rng.standard_normal((5, N_SAMPLES))
    states = rng.standard_normal((5, A.shape[0]))
    traces = []

    def one_run(tau, u, x0):
        traces.append(None)
        disc = delay.discretize(A, B, C, D, tau, dt=DT, method="cubic")
        return delay.simulate(disc, u, x0)

    with jax.enable_x64(True):
        batched = jax.jit(jax.vmap(one_run))
        delays = jnp.array([0.0, 0.05, DT, 0.2, 0.4])
        y = np.asarray(batched(delays, inputs, states))
        looped = np.stack([_simulate((A, B, C, D), float(t), u, x0, "cubic")
                           for t, u, x0 in zip(delays, inputs, states)])
        count = len(traces)
        batched(delays + 0.013, inputs[::-1], states).block_until_ready()
        assert len(traces) == count  # new values, same shapes: no retrace
    assert np.max(np.abs(y - looped)) < 1e-13


@pytest.mark.parametrize("tau", [0.15, 1.0])
@pytest.mark.parametrize("order", [1, 2, 3])
def test_pade_coefficients_equal_python_control(order, tau):
    with jax.enable_x64(True):
        num, den = (np.asarray(c) for c in delay.pade(tau, order))
    reference_num, reference_den = control.pade(tau, order)
    assert den[-1] == 1.0
    # python-control's form is monic in s.
    np.testing.assert_allclose(num / den[0], reference_num, rtol=1e-13)
    np.testing.assert_allclose(den / den[0], reference_den, rtol=1e-13)


def test_pade_phase_error_falls_with_order():
    tau = 0.15
    omega = 1.0 / tau  # ω·tau = 1 rad
    errors = []
    with jax.enable_x64(True):
        for order in range(1, 5):
            num, den = (np.asarray(c) for c in jax.jit(delay.pade, static_argnums=1)(tau, order))
            response = np.polyval(num, 1j * omega) / np.polyval(den, 1j * omega)
            assert abs(abs(response) - 1.0) < 1e-14  # all-pass
            errors.append(abs(np.angle(response) - (-omega * tau)))
    # Closed form for order 1: -2·atan(ω tau / 2). Measured: 7.3e-2, 1.3e-3, 1.0e-5, 4.4e-8 rad.
    assert errors[0] == pytest.approx(1.0 - 2.0 * np.arctan(0.5), rel=1e-12)
    assert all(later < earlier / 50 for earlier, later in zip(errors, errors[1:]))
    assert errors[2] < 2e-5


def test_configuration_errors_name_the_value():
    A, B, C, D = MODELS["crossover-nm"]
    with pytest.raises(ValueError, match="'tustin'.*zoh"):
        delay.discretize(A, B, C, D, 0.1, dt=DT, method="tustin")
    with pytest.raises(ValueError, match=r"B must have shape"):
        delay.discretize(A, B[:2], C, D, 0.1, dt=DT, method="cubic")
    for dt in (0.0, np.inf):  # inf gave Phi = [[nan]]
        with pytest.raises(ValueError, match="dt must be a finite number of seconds > 0"):
            delay.discretize(A, B, C, D, 0.1, dt=dt, method="cubic")
    for tau in (np.nan, np.inf):  # an all-NaN output before
        with pytest.raises(ValueError, match="tau must be a finite delay"):
            delay.discretize(A, B, C, D, tau, dt=DT, method="cubic")
    with pytest.raises(ValueError, match="order"):
        delay.pade(0.1, -1)
    with jax.enable_x64(False):  # float32 lost ~1e-5 of a near-integrator's output, silently
        with pytest.raises(TypeError, match="discretize computes in float32: pvid_jax.delay needs float64, and JAX's x64 is off"):
            delay.discretize(np.asarray(A, np.float32), B, C, D, 0.1, dt=DT)
        with pytest.raises(TypeError, match="pade computes in float32"):
            delay.pade(0.1, 2)
    with jax.enable_x64(True):
        with pytest.raises(TypeError, match="pade computes in float32: .* its arguments are float32"):
            delay.pade(np.float32(0.1), 2)
        disc = delay.discretize(A, B, C, D, 0.1, dt=DT)
        with pytest.raises(ValueError, match="propagation 'fft' for simulate"):  # it listed 'fft' as allowed
            delay.simulate(disc, np.ones(10), np.zeros(3), propagation="fft")
        with pytest.raises(ValueError, match="at least one sample"):  # a gather-size TypeError before
            delay.simulate(disc, np.ones(0), np.zeros(3))
        # these gave ZeroDivisionError, 2 rows for 2.7, or (fft) a silently wrong output
        for count in (0, -3, 2.7):
            with pytest.raises(ValueError, match="n_samples must be a whole number >= 1"):
                delay.free_response(disc, count)
        with pytest.raises(ValueError, match="free has 10 rows, fewer than the 50 samples of u"):
            delay.forced_response(disc, np.ones(50), propagation="fft", free=delay.free_response(disc, 10))
        u = np.sin(np.arange(10.0))  # a record shorter than one block: its own free response is enough
        np.testing.assert_allclose(delay.forced_response(disc, u, propagation="blocked", free=delay.free_response(disc, 10)),
                                   delay.forced_response(disc, u, propagation="scan"), atol=1e-12)
    for dt in ("0.1", True):  # parsed as 0.1 s and run as 1 s
        with pytest.raises(TypeError, match="dt must be a static Python float"):
            delay.discretize(A, B, C, D, 0.1, dt=dt, method="cubic")


@pytest.mark.parametrize("method", ["zoh", "foh", "cubic"])
@pytest.mark.parametrize("propagation", ["fft", "blocked"])
@pytest.mark.parametrize("n_samples", [None, 5, 97])
@pytest.mark.parametrize("name", ["crossover-nm", "lead-lag D!=0"])
def test_convolution_propagations_equal_scan(method, propagation, n_samples, name):
    # Invariant: the convolution and blocked forms of the same recursion give the same output
    # (97 samples: a partial last block; 5: shorter than one block; D != 0: the direct term's
    # taps at a fractional delay).
    A, B, C, D = MODELS[name]
    u, _ = _random_run(A.shape[0], seed=7)
    u = u if n_samples is None else u[:n_samples]
    with jax.enable_x64(True):
        disc = delay.discretize(A, B, C, D, 0.23, dt=DT, method=method)
        scan = np.asarray(delay.forced_response(disc, u, propagation="scan"))
        other = np.asarray(delay.forced_response(disc, u, propagation=propagation))
    assert np.max(np.abs(other - scan)) < 1e-11 * np.max(np.abs(scan))
