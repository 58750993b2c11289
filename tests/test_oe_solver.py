"""The output-error solver's mechanics: its Jacobian and covariance against finite
differences, geodesic steps, batching, groups and threads, compilation, and its flags."""

import functools
import threading

import jax
import numpy as np
import pytest
from analytic import crossover_runs

from pvid_jax import oe, synthetic
from pvid_jax.models import get_model
from pvid_jax.oe import _physical_batch, _solve_batch, fit_oe
from pvid_jax.runs import Runs


def test_geodesic_step_is_exact_for_a_quadratic_residual():
    # r(z) = A z + b + ½ (zᵀ B_i z)_i has second directional derivative (vᵀ B_i v)_i. The
    # accelerated step is v + a/2, a = -(JᵀJ + lam·D)⁻¹ Jᵀ (vᵀ B_i v)_i (Transtrum & Sethna),
    # built here in NumPy. _geodesic_step takes the curvature from the last step s: exact
    # when s is along v; a last step orthogonal to v (in the scaled metric) gives the plain step.
    import jax

    from pvid_jax.oe import _geodesic_step

    rng = np.random.default_rng(0)
    m, p, lam = 7, 3, 1e-2
    A, b, z = rng.standard_normal((m, p)), rng.standard_normal(m), rng.standard_normal(p)
    B = 0.3 * rng.standard_normal((m, p, p))
    B = B + np.swapaxes(B, 1, 2)
    residual = lambda x: A @ x + b + 0.5 * np.einsum("ipq,p,q->i", B, x, x)
    J = A + np.einsum("ipq,q->ip", B, z)
    r = residual(z)
    H, g = J.T @ J, J.T @ r
    scale = np.diag(H) + 1e-12 * np.max(np.diag(H)) + 1e-300
    damped = H + lam * np.diag(scale) + 1e-14 * np.max(scale) * np.eye(p)
    v = -np.linalg.solve(damped, g)
    a = -np.linalg.solve(damped, J.T @ np.einsum("ipq,p,q->i", B, v, v))
    ratio = np.linalg.norm(np.sqrt(scale) * a) / np.linalg.norm(np.sqrt(scale) * v)
    assert 0.05 < ratio < 0.75  # accepted, and large enough to matter

    def step(last_step, accelerate=True):
        curvature = 2.0 * (residual(z - last_step) - r + J @ last_step)
        with jax.enable_x64(True):
            return np.asarray(_geodesic_step((float(r @ r), H, g), J, lam, last_step, curvature, accelerate))

    np.testing.assert_allclose(step(-0.6 * v), v + 0.5 * a, rtol=1e-8)
    np.testing.assert_allclose(step(-0.6 * v, accelerate=False), v, rtol=1e-8)  # after a rejected step
    across = rng.standard_normal(p)
    across -= v * np.sum(scale * v * across) / np.sum(scale * v * v)
    np.testing.assert_allclose(step(across), v, rtol=1e-8)


@pytest.mark.parametrize("setting", ["plain", "arma:1,1", "pade:3", "closed-loop plant"])
def test_solver_gradient_equals_finite_differences_of_the_projected_cost(setting):
    # Variable projection: with x0 and the bias solved for, the gradient of Σr² is 2 Jᵀr for
    # Kaufman's Jacobian. The solver differentiates one simulation from the fitted x0 per
    # channel; the reference is central differences of the cost of _residual, which solves
    # for x0 and the bias itself. "closed-loop plant": two channels (pilot output and error).
    import jax
    import jax.numpy as jnp

    from pvid_jax import oe
    from pvid_jax.models import rational_model

    with_plant = setting == "closed-loop plant"
    runs = synthetic.seed_loop(noise="white", seed=2, output="pilot" if with_plant else "vehicle")
    model = (rational_model(0, 2) if with_plant else get_model("crossover-nm")).sampled_at(runs.dt)
    cfg = oe._Config(model=model, hold="cubic", pade_order=3 if setting == "pade:3" else 0,
                     noise=oe._noise.parse_noise_model("arma:1,1" if setting == "arma:1,1" else None),
                     closed_loop=with_plant, forcing_enters="error",
                     plant=((1.0,), (1.0, 0.0)) if with_plant else None,
                     loop_pade_order=oe.LOOP_PADE_ORDER, dt=runs.dt, ridge=1e-9)
    data = {k: v[0] for k, v in oe._prepare_data(runs, cfg, 12).items()}
    start = dict(zip(model.param_names, (1.7, 9.0, 0.3, 0.17)))
    with jax.enable_x64(True):
        z = np.r_[model.to_unconstrained(start), np.full(cfg.n_params - cfg.n_model, 0.2)]
        once = functools.partial(jax.jit, compiler_options=oe._RUN_ONCE)  # each runs a few times: compile it fast
        linearized = once(lambda x: oe._linearization(x, data, cfg))(z)
        r, J = (np.asarray(v) for v in linearized[:2])
        # the solver sizes its records without tracing the linearisation
        assert [v.shape for v in oe._linearization_shapes(jnp.asarray(z), data, cfg)] == [v.shape for v in linearized]
        system = once(lambda x: oe._system(x, data, cfg)[:2])
        t, Phi = (np.asarray(v) for v in system(z))
        beta = np.asarray(oe._least_squares(jnp.asarray(Phi), cfg.ridge)(jnp.asarray(t)))  # the solver's split
        held = lambda x: (lambda tp: np.asarray(tp[0]) - np.asarray(tp[1]) @ beta)(system(x))
        cost = once(lambda x: jnp.sum(oe._residual(x, data, cfg) ** 2))
        h = 1e-6
        steps = h * np.eye(z.size)
        fd_cost = np.array([(cost(z + e) - cost(z - e)) / (2 * h) for e in steps])
        fd_held = np.stack([(held(z + e) - held(z - e)) / (2 * h) for e in steps], axis=1)
    assert np.max(np.abs(fd_cost)) > 1.0  # away from the optimum
    np.testing.assert_allclose(2 * J.T @ r, fd_cost, rtol=1e-5, atol=1e-6 * np.max(np.abs(fd_cost)))
    # J itself: the errors' derivative at the fitted x0 and bias, off the columns' span (both
    # projected by NumPy's least squares, exact off the span, where the step is decided)
    off_span = lambda M: M - Phi @ np.linalg.lstsq(Phi, M, rcond=1e-12)[0]
    np.testing.assert_allclose(off_span(J), off_span(fd_held), atol=1e-5 * np.max(np.abs(off_span(fd_held))))


@pytest.mark.parametrize("noise_model", [None, "arma:1,1"])
def test_cramer_rao_bound_is_the_joint_information_with_x0_and_bias(noise_model):
    # The reported Cramér-Rao covariance of the model parameters must be the (z, z) block of
    # s² (FᵀF)⁻¹ for the joint residual t(z) - Phi(z)·beta in (z, beta): x0 and the bias are
    # estimated beside z, and their uncertainty widens z's. F by central differences in z at
    # the fitted beta, and -Phi for beta; s² on N - P - n_linear degrees of freedom, N the
    # residuals fitted (weight > 0).
    import jax
    import jax.numpy as jnp

    from pvid_jax import oe

    runs = synthetic.seed_loop(noise="white", seed=2)
    fit = fit_oe(runs, model="crossover-nm", starts=2, noise_model=noise_model)
    model = fit.model
    cfg = oe._Config(model=model, hold="cubic", pade_order=0, noise=oe._noise.parse_noise_model(noise_model),
                     closed_loop=False, forcing_enters="error", plant=None, loop_pade_order=oe.LOOP_PADE_ORDER,
                     dt=runs.dt, ridge=1e-9)
    data = {k: jnp.asarray(v[0]) for k, v in oe._prepare_data(runs, cfg, fit.settings["burn_in_samples"]).items()}
    with jax.enable_x64(True):
        physical = {n: float(fit.params[n][0]) for n in model.param_names}
        z = np.asarray(model.to_unconstrained(physical))
        if noise_model is not None:
            z = np.r_[z, oe._noise.step_down(fit.noise_D[0]), oe._noise.step_down(fit.noise_C[0])]
        system = jax.jit(lambda x: oe._system(x, data, cfg)[:2])
        t, Phi = (np.asarray(v) for v in system(jnp.asarray(z)))
        beta = np.linalg.lstsq(Phi, t, rcond=None)[0]
        joint = lambda x: (lambda tp: np.asarray(tp[0]) - np.asarray(tp[1]) @ beta)(system(jnp.asarray(x)))
        h = 1e-6
        D = np.stack([(joint(z + h * e) - joint(z - h * e)) / (2 * h) for e in np.eye(z.size)], axis=1)
        transform = np.asarray(_physical_batch(z[None], model=model, noise=cfg.noise)[1][0])
    residual = t - Phi @ beta
    F = np.concatenate([D, -Phi], axis=1)
    fitted = int(np.count_nonzero(np.asarray(data["weight"])))  # burn-in and look-ahead rows are not residuals
    s2 = residual @ residual / (fitted - z.size - Phi.shape[1])
    block = (s2 * np.linalg.inv(F.T @ F))[: model.n_params, : model.n_params]
    reference = transform @ block @ transform.T
    np.testing.assert_allclose(fit.covariance_cramer_rao[0], reference, rtol=1e-4,
                               atol=1e-6 * np.max(np.abs(np.diag(reference))))


def test_plain_output_error_alone_equals_in_a_batch():
    # Plain output error (noise_model=None) takes geodesic-accelerated steps; each lane's steps
    # must still be its own: run 1 alone and among three agree, at the truth.
    runs = crossover_runs(2.0, 0.2083, seeds=[1, 2, 3])
    batch = fit_oe(runs, model="crossover", starts=2, noise_model=None)
    alone = fit_oe(runs.select([1]), model="crossover", starts=2, noise_model=None)
    assert np.all(batch.converged) and alone.converged[0]
    np.testing.assert_allclose(batch.tau, 0.2083, atol=1e-4)
    np.testing.assert_allclose(batch.params["wc"], 2.0, rtol=1e-4)
    np.testing.assert_allclose(alone.tau[0], batch.tau[1], rtol=1e-9)
    np.testing.assert_allclose(alone.params["wc"][0], batch.params["wc"][1], rtol=1e-9)
    # every start's own steps and end (both starts reach the same minimum here, so which one
    # is kept, and with it n_steps, is a tie decided by rounding)
    np.testing.assert_array_equal(alone.start_steps[0], batch.start_steps[1])
    np.testing.assert_allclose(alone.start_costs[0], batch.start_costs[1], rtol=1e-9)
    np.testing.assert_allclose(alone.bic[0], batch.bic[1], rtol=1e-9)


def test_noise_polynomials_recover_a_known_arma_output_noise():
    # Open loop (the input does not see the noise), so the noise model is identifiable alone:
    # ARMA(1,1) noise made by scipy's lfilter, H(q) = (1 + 0.5 q^-1)/(1 - 0.8 q^-1), on 4 runs.
    from scipy import signal

    runs = crossover_runs(2.0, 0.2083, seeds=[5, 6, 7, 8], n_samples=2400)
    rng = np.random.default_rng(3)
    for i in range(runs.n_runs):
        runs.output[i] += 0.05 * signal.lfilter([1.0, 0.5], [1.0, -0.8], rng.standard_normal(runs.n_samples))
    fit = fit_oe(runs, model="crossover", starts=2, noise_model="arma:1,1")
    assert np.all(fit.converged)
    np.testing.assert_allclose(fit.noise_C, np.tile([1.0, 0.5], (4, 1)), atol=0.06)  # s.e. ~0.02 at N = 2400
    np.testing.assert_allclose(fit.noise_D, np.tile([1.0, -0.8], (4, 1)), atol=0.04)
    np.testing.assert_allclose(fit.params["wc"], 2.0, rtol=2e-2)


def test_runs_in_groups_and_threads_equal_one_call_and_report_progress():
    # Plain output error: the whole batch and the one-run calls reuse the programs of
    # test_plain_output_error_alone_equals_in_a_batch (same shapes, same worker).
    runs = crossover_runs(2.0, 0.2083, seeds=[1, 2, 3])
    kw = dict(model="crossover", starts=2, noise_model=None)
    whole = fit_oe(runs, threads=1, **kw)
    calls = []
    grouped = fit_oe(runs, runs_per_call=2, threads=2, progress=lambda *a: calls.append(a), **kw)
    assert calls == [(2, 3), (3, 3)]  # in order, whichever group finishes first
    one_each = fit_oe(runs, threads=3, **kw)
    for fit in (grouped, one_each):
        np.testing.assert_allclose(fit.tau, whole.tau, rtol=1e-9)
        np.testing.assert_allclose(fit.params["wc"], whole.params["wc"], rtol=1e-9)
        # every start's own steps and cost (the starts tie at one minimum, so which is kept,
        # and with it n_steps, is decided by rounding)
        np.testing.assert_array_equal(fit.start_steps, whole.start_steps)
        np.testing.assert_allclose(fit.start_costs, whole.start_costs, rtol=1e-9)


@pytest.mark.parametrize("keyword, value", [("threads", 0), ("threads", 1.5), ("runs_per_call", 0), ("starts", None),
                                            ("max_steps", -3), ("loop_pade_order", 0)])
def test_bad_group_settings_are_refused(keyword, value):
    with pytest.raises(ValueError, match=f"{keyword} must be a whole number >= 1; got {value}"):
        fit_oe(crossover_runs(2.0, 0.2, seeds=[1]), model="crossover", **{keyword: value})


@pytest.mark.parametrize("keywords, message", [
    # each was an IndexError, an OverflowError, a fit against the wrong plant or a blamed parameter
    (dict(plant=((1.0,), (0.0, 1.0, 0.0))), None),  # leading zeros: the same plant as 1/s
    (dict(plant=((0.0, 0.0, 1.0), (1.0, 0.0))), None),
    (dict(plant="1/s"), "plant must be .num, den."),
    (dict(plant=((np.nan,), (1.0, 0.0))), "plant numerator must be finite"),
    (dict(plant=((), (1.0, 0.0))), "plant numerator must be finite coefficients, not all zero"),
    (dict(plant=((1.0,), (0.0, 0.0))), "plant denominator must be finite coefficients, not all zero"),
    (dict(plant=([[1.0]], [[1.0, 0.0]])), "plant numerator must be a flat sequence of coefficients"),
    (dict(delay_range=(0.1,)), "delay_range must be"),
    (dict(delay_range=(0.1, np.inf)), "delay_range must be"),
    (dict(burn_in=np.nan), "burn_in must be a finite"),
    (dict(burn_in=-1.0), "burn_in must be a finite"),
    (dict(burn_in="1"), "burn_in must be a finite"),  # these two were TypeErrors from the comparison
    (dict(cost_tol="1e-3"), "cost_tol must be a number > 0; got '1e-3'"),
    (dict(rtol=0.0), "rtol must be a number > 0"),
    (dict(init={"wc": np.nan, "tau": 0.2}), r"init\['wc'\] must be finite"),
    # ignored before: the loop's delay is loop_pade_order's approximant whatever delay= said
    (dict(closed_loop=True, delay="pade:4"), r"delay='pade:4' with closed_loop=True: .* pass loop_pade_order"),
])
def test_bad_fit_settings_are_refused_or_normalised(keywords, message):
    if message is None:  # the plant's leading zeros are trimmed before anything uses it
        assert oe._plant_key(keywords["plant"]) == ((1.0,), (1.0, 0.0))
        return
    with pytest.raises(ValueError, match=message):
        fit_oe(crossover_runs(2.0, 0.2, seeds=[1]), model="crossover", **keywords)


def test_other_solvers_run_from_one_thread():
    # Their linear solves are LAPACK calls, and two programs running batched LAPACK calls at
    # once deadlock jaxlib 0.10's CPU thread pool (dogleg on 5 runs from two threads: every
    # thread idle, the fit never returned); the pool ("lm") uses none.
    assert oe._solver_threads(None, None, 5, "dogleg") == 1
    assert oe._solver_threads(2, None, 5, "lm") == 2
    with pytest.raises(ValueError, match="threads=2 with solver='dogleg'"):
        fit_oe(crossover_runs(2.0, 0.2, seeds=[1, 2]), model="crossover", solver="dogleg", threads=2)


def test_a_first_fit_compiles_its_programs_once_and_ahead():
    # The solver and the parameter conversion are compiled in a background thread while the
    # start fit runs (oe._compiling_ahead). A call whose signature differs from the one compiled
    # ahead would compile its program a second time, in the caller's thread. The solver keeps
    # each run's best start with its linearisation, so the diagnosis has no program of its own.
    # The linear-parameter columns (for the exact projection of the Jacobian) and the
    # simulation's own initial state and bias (the default noise model's fit) are compiled
    # ahead too. The solver's shapes (517 samples) are this test's own.
    compiled = []

    def listener(event, duration, **kwargs):
        if event == "/jax/core/compile/backend_compile_duration":
            compiled.append((kwargs.get("fun_name"), threading.current_thread().name.rsplit("_", 1)[0]))

    jax.monitoring.register_event_duration_secs_listener(listener)
    try:
        fit = fit_oe(crossover_runs(2.0, 0.2, seeds=[8, 9, 10], n_samples=517), model="crossover", starts=3)
    finally:
        jax.monitoring.unregister_event_duration_listener(listener)
    threads = lambda name: [thread for fun, thread in compiled if fun == name]
    assert threads("jit(_solve_lanes)") == ["pvid_jax-compile"], compiled
    assert threads("jit(_diagnose_batch)") == [], compiled
    assert threads("jit(_final_batch)") == ["pvid_jax-compile"], compiled
    assert threads("jit(_physical_batch)") in ([], ["pvid_jax-compile"]), compiled  # its shapes do not involve the samples
    np.testing.assert_allclose(fit.params["wc"], 2.0, rtol=1e-3)


def test_the_diagnosis_follows_the_start_the_selection_rule_keeps(monkeypatch):
    # The solver keeps each run's lowest-cost start with its linearisation. Where the Pade range
    # check rejects that start, fit_oe recomputes the diagnosis at the start it keeps instead;
    # the residual variance is then that start's cost over the same degrees of freedom, so
    # residual_variance / cost is the same as in the unpatched fit. Two steps per start leave
    # the starts at clearly different costs.
    runs = crossover_runs(2.0, 0.2, seeds=[1, 2])
    kw = dict(model="crossover", starts=3, max_steps=2)
    plain = fit_oe(runs, **kw)
    lowest = np.argmin(plain.start_costs, axis=1)
    monkeypatch.setattr(oe, "_delay_represented",
                        lambda cfg, z: np.arange(z.shape[1])[None, :] != lowest[:, None])
    patched = fit_oe(runs, **kw)
    second = np.sort(plain.start_costs, axis=1)[:, 1]
    np.testing.assert_allclose(patched.cost, second, rtol=1e-12)
    assert np.all(patched.cost > 1.5 * plain.cost)
    np.testing.assert_allclose(patched.residual_variance / patched.cost, plain.residual_variance / plain.cost,
                               rtol=1e-9)


def test_new_data_of_the_same_shape_does_not_recompile():
    first = crossover_runs(1.5, 0.15, seeds=[4, 5])
    second = crossover_runs(2.5, 0.25, seeds=[6, 7])
    fit_oe(first, model="crossover", starts=2)
    compiled = _solve_batch._cache_size()
    fit = fit_oe(second, model="crossover", starts=2)
    assert _solve_batch._cache_size() == compiled
    # the default noise model whitens the cubic hold's tiny interpolation error: 2e-4 measured
    np.testing.assert_allclose(fit.params["wc"], 2.5, rtol=1e-3)


def test_batches_of_nearby_sizes_share_one_solver_program():
    # 3 runs are solved as a call of 4, the padding run never started: the 4-run fit's program,
    # and each run's steps and end its own.
    runs = crossover_runs(2.0, 0.2083, seeds=[1, 2, 3, 4])
    four = fit_oe(runs, model="crossover", starts=2, threads=1)
    compiled = _solve_batch._cache_size()
    three = fit_oe(runs.select([0, 1, 2]), model="crossover", starts=2, threads=1)
    assert _solve_batch._cache_size() == compiled
    np.testing.assert_array_equal(three.start_steps, four.start_steps[:3])
    np.testing.assert_allclose(three.start_costs, four.start_costs[:3], rtol=1e-9)
    np.testing.assert_allclose(three.tau, four.tau[:3], rtol=1e-9)


@pytest.mark.parametrize("count, shards", [(1, 1), (3, 1), (43, 1), (43, 2), (5, 4), (70, 2)])
def test_solver_calls_are_padded_per_shard_and_keep_every_run_once(count, shards):
    # Invariants: every run fills exactly one live row; each shard holds an equal share (to one
    # run), live rows before its padding, its runs interleaved with the other shards'.
    call_runs = oe._call_runs(count, count, "lm", shards)
    rows, live = oe._call_rows(count, call_runs, shards)
    assert call_runs % shards == 0 and call_runs >= count
    np.testing.assert_array_equal(np.sort(rows[live]), np.arange(count))
    per_shard = live.reshape(shards, -1)
    for shard_rows, shard_live in zip(rows.reshape(shards, -1), per_shard):
        assert np.all(np.diff(shard_rows[shard_live]) == shards)
    assert per_shard.sum(axis=1).max() - per_shard.sum(axis=1).min() <= 1
    assert all(np.all(np.diff(shard.astype(int)) <= 0) for shard in per_shard)  # live ones first
    assert oe._call_runs(count, count, "dogleg", shards) == count  # the other solvers: not padded


def test_a_start_that_cannot_be_simulated_is_replaced_by_the_default_start(monkeypatch):
    # If the frequency-domain start fit leaves a start the data cannot simulate (here run 0's
    # only start, gain e^800 = inf), the solver restarts that lane from the model's default
    # start instead of giving up: the run still converges to the truth.
    from pvid_jax import oe

    fitted = oe._freq_fit_batch

    def absurd_first_start(*args, **kwargs):
        return fitted(*args, **kwargs).at[0, 0, 0].set(800.0)

    monkeypatch.setattr(oe, "_freq_fit_batch", absurd_first_start)
    runs = crossover_runs(2.0, 0.2083, seeds=[1, 2])
    fit = fit_oe(runs, model="crossover", starts=1)
    assert np.all(fit.converged)
    np.testing.assert_allclose(fit.params["wc"], 2.0, rtol=1e-4)
    np.testing.assert_allclose(fit.tau, 0.2083, atol=1e-4)


def test_starts_cut_off_at_max_steps_are_flagged():
    # With 10 steps the lowest-cost start of each run is still moving (measured: 15 of 16
    # starts cut off): it is kept, and flagged; with 200 steps every start converges (two go to
    # aliases at tau 1.3-1.5 s, so the burn-in is raised above them: beyond it they would be
    # flagged as delay_beyond_burn_in). The step limit is data to the solver's program: the
    # second fit compiles nothing new.
    runs = crossover_runs(2.0, 0.2083, seeds=[1, 2])
    short = fit_oe(runs, model="crossover", starts=8, max_steps=10)
    best = np.argmin(short.start_costs, axis=1)
    np.testing.assert_array_equal(short.converged, short.start_converged[np.arange(2), best])
    assert not short.converged.any() and np.all(short.n_steps == 10)
    assert set(short.result) == {"nonlinear_max_steps_reached"}
    compiled = _solve_batch._cache_size()
    full = fit_oe(runs, model="crossover", starts=8, burn_in=2.0, cost_tol=2e-3, rtol=1e-7, atol=1e-9)
    assert full.start_converged.all() and np.max(full.start_steps) > 10  # this call's limit, not the last one's
    assert _solve_batch._cache_size() == compiled


@pytest.mark.parametrize("n", [3, 8, 10])
def test_grouped_map_equals_one_vmap(n):
    # Invariant: padding to whole groups (no remainder group) changes nothing but the compile.
    import jax
    import jax.numpy as jnp

    from pvid_jax.oe import _chunked_map

    xs = (jnp.arange(n * 3.0).reshape(n, 3), jnp.arange(n) - 2.0)
    f = lambda x: (jnp.sum(x[0] ** 2) * x[1], x[0][::-1])
    grouped = _chunked_map(f, xs, 4)
    for got, want in zip(grouped, jax.vmap(f)(xs)):
        assert got.shape == want.shape
        np.testing.assert_array_equal(got, want)


def test_threads_with_devices_are_refused():
    # sharded calls (and, across processes, their collectives) must come in one order
    with pytest.raises(ValueError, match="threads=2 with devices"):
        fit_oe(crossover_runs(2.0, 0.2, seeds=[1]), model="crossover", devices=1, threads=2)


def test_a_failing_progress_callback_stops_the_fit():
    # the error reaches the caller after the first group; the groups still waiting are dropped
    calls = []

    def progress(done, total):
        calls.append(done)
        raise RuntimeError("stop here")

    with pytest.raises(RuntimeError, match="stop here"):
        fit_oe(crossover_runs(2.0, 0.2, seeds=[1, 2, 3, 4]), model="crossover", starts=2, runs_per_call=1,
               threads=1, progress=progress)
    assert calls == [1]



def test_a_new_process_finds_every_program_in_jax_persistent_cache(tmp_path):
    # README, "Compilation": with JAX's persistent cache (environment variables, read by JAX
    # itself), a second process compiles nothing new: every program's cache key is the same
    # from process to process, and the results are the same bit for bit.
    import json
    import os
    import subprocess
    import sys

    script = ("import json; from analytic import crossover_runs; from pvid_jax import fit_oe; "
              "fit = fit_oe(crossover_runs(2.0, 0.2, seeds=[1, 2]), model='crossover', starts=2, noise_model=None); "
              "print(json.dumps({'wc': fit.params['wc'].tolist(), 'tau': fit.tau.tolist()}))")
    env = dict(os.environ, JAX_COMPILATION_CACHE_DIR=str(tmp_path), JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0",
               PYTHONPATH=os.pathsep.join(filter(None, [os.path.dirname(__file__), os.environ.get("PYTHONPATH")])))
    run = lambda: subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, check=True)
    first = run().stdout
    entries = sorted(p.name for p in tmp_path.iterdir())
    assert len(entries) >= 5  # ARX, the start fit, the solver and the conversion among them
    assert run().stdout == first
    assert sorted(p.name for p in tmp_path.iterdir()) == entries
    np.testing.assert_allclose(json.loads(first)["wc"], 2.0, rtol=1e-3)


def test_a_runs_scale_is_the_same_alone_and_in_any_batch_layout():
    # A review's 20 runs of 3000 samples, given column-major: NumPy summed each run's output
    # rms along a strided axis in an order set by the batch, 1e-16 to 3e-15 off the run alone,
    # and along a flat valley that took run 14 to another minimum (24 residual variances apart).
    from pvid_jax import oe

    rng = np.random.default_rng(3)
    u, y = (np.asfortranarray(rng.normal(size=(20, 3000)).cumsum(axis=1)) for _ in range(2))
    runs = Runs(input=u, output=y, dt=0.02, names=tuple(f"r{i}" for i in range(20)), conditions=("",) * 20,
                mask=np.asfortranarray(np.ones(u.shape, bool)))
    assert all(v.flags.c_contiguous for v in (runs.input, runs.output, runs.mask)) and not np.shares_memory(runs.input, u)
    cfg = oe._Config(model=get_model("crossover").sampled_at(0.02), hold="cubic", pade_order=0,
                     noise=oe._noise.parse_noise_model(None), closed_loop=False, forcing_enters="error", plant=None,
                     loop_pade_order=oe.LOOP_PADE_ORDER, dt=0.02, ridge=1e-9)
    batch = oe._prepare_data(runs, cfg, 12)["scale"][:, 0]
    for layout in (np.ascontiguousarray, np.asfortranarray):
        strided = Runs(input=u, output=y, dt=0.02, names=runs.names, conditions=runs.conditions)
        object.__setattr__(strided, "output", layout(y))  # the layout Runs no longer keeps
        np.testing.assert_array_equal(oe._prepare_data(strided, cfg, 12)["scale"][:, 0], batch)
    for i in (0, 7, 14, 19):
        np.testing.assert_array_equal(oe._prepare_data(runs.select([i]), cfg, 12)["scale"][0, 0], batch[i])
        assert batch[i] == pytest.approx(np.std(y[i, 12:-2]), rel=1e-13)  # the rms about the mean


def test_a_campaign_run_alone_equals_it_in_a_batch():
    # Before: one run alone ran one-row programs, whose ARX start was 1e-14 off the batch's,
    # which the precision model's flat valleys carried to 7 % in campaign run 6's crossover.
    runs = synthetic.campaign().select([5, 6])  # two rows: the program one run now takes too
    batch = fit_oe(runs, model="precision-k/s")
    alone = fit_oe(runs.select([1]), model="precision-k/s")
    np.testing.assert_allclose(alone.crossover()["wc"][0], batch.crossover()["wc"][1], rtol=1e-9)
    np.testing.assert_allclose(alone.tau[0], batch.tau[1], rtol=1e-9)


def test_a_run_alone_is_the_same_bits_as_in_a_batch_of_another_size():
    # Invariant: a run's results do not depend on its batch. A review (2026-12-22) found them
    # 1 ulp apart on these runs: XLA compiled the start fit's batch of 2 rows (one run, padded)
    # and of 8 (five runs) differently, and the crossover's programs for 1 row and for 5. Every
    # per-run program now runs a fixed number of rows (ROW_CHUNK, or a whole group of lanes).
    from pvid_jax import fit_arx

    runs = synthetic.seed_loop(noise="white", n_runs=5, seed=2)
    batch, alone = fit_oe(runs, model="crossover"), fit_oe(runs.select([1]), model="crossover")
    for name in ("tau", "cost", "start_costs", "start_steps", "vaf", "simulated", "covariance_factor", "whiteness_p"):
        np.testing.assert_array_equal(getattr(alone, name)[0], getattr(batch, name)[1], err_msg=name)
    crossover = batch.crossover()
    for key, value in alone.crossover().items():
        np.testing.assert_array_equal(value[0], crossover[key][1], err_msg=key)
    omega = np.array([0.5, 2.0, 8.0])
    bode_alone, bode_batch = alone.bode(omega), batch.bode(omega)
    for key in ("magnitude_db", "phase_deg_stderr"):
        np.testing.assert_array_equal(bode_alone[key][0], bode_batch[key][1], err_msg=key)
    arx_batch, arx_alone = fit_arx(runs, entry=8), fit_arx(runs.select([1]), entry=8)
    np.testing.assert_array_equal(arx_alone.a[0], arx_batch.a[1])
    np.testing.assert_array_equal(arx_alone.b[0], arx_batch.b[1])


def test_a_short_run_alone_equals_it_padded_in_a_batch():
    # Before: a short run padded in a batch took its start grid from the padding (its lowest
    # frequency from the batch's length) and its residual variance on the padded rows' dof.
    runs = crossover_runs(2.0, 0.2083, seeds=[1, 2, 3])  # the shapes of the plain batch test above
    mask = np.ones(runs.input.shape, bool)
    mask[1, 450:] = False
    mixed = Runs(input=runs.input, output=runs.output, dt=runs.dt, names=runs.names, conditions=runs.conditions,
                 mask=mask)
    batch = fit_oe(mixed, model="crossover", starts=2, noise_model=None)
    alone = fit_oe(mixed.select([1]), model="crossover", starts=2, noise_model=None)  # 450 samples, unpadded
    for got, expected in ((alone.params["wc"], batch.params["wc"]), (alone.tau, batch.tau),
                          (alone.residual_variance, batch.residual_variance),
                          (alone.stderr_cramer_rao["tau"], batch.stderr_cramer_rao["tau"]),
                          (alone.stderr["tau"], batch.stderr["tau"])):
        np.testing.assert_allclose(got[0], expected[1], rtol=1e-9)
