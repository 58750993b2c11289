"""Model structures against python-control transfer functions written from their definitions.

References: control.tf built by hand from each model's formula (the module docstring, the
seed's Table 1 column 3, rational_model's docstring) times e^{-j omega tau}; numpy's unwrap
of that response on a dense grid (continuous phase); numpy's exp/logaddexp (transforms).
"""

import control
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pvid_jax import models
from pvid_jax.models import MODEL_NAMES, get_model, rational_model

S = control.tf("s")
OMEGA = np.array([0.05, 0.3, 1.0, 2.5, 7.0, 11.0, 30.0])  # rad/s
TAU = 0.17  # s


def quadratic(zeta, omega):
    """[zeta; omega] = s^2 + 2 zeta omega s + omega^2."""
    return S**2 + 2 * zeta * omega * S + omega**2


def named_reference(name, p):
    """control.tf of the named model's rational part, from its published formula."""
    if name == "crossover":
        return p["wc"] / S
    if name == "crossover-nm":
        return p["K"] * p["wn"] ** 2 / (S * quadratic(p["zeta"], p["wn"]))
    if name in ("precision", "precision-k/s"):
        g = p["Kp"] * (p["TL"] * S + 1) / (p["TI"] * S + 1) * p["wn"] ** 2 / quadratic(p["zeta"], p["wn"])
        return g / S if name == "precision-k/s" else g
    entry = int(name.split(":")[1])
    K, a, b = p.get("K"), p.get("a"), p.get("b")
    zeta, omega = p.get("zeta"), p.get("omega")
    return {
        1: lambda: control.tf([K], [1.0]),
        2: lambda: K / S,
        3: lambda: K * a / (S + a),
        4: lambda: K * omega**2 / quadratic(zeta, omega),
        5: lambda: K * (S + a) / quadratic(zeta, omega),
        6: lambda: K * (S + a) / (S + b),
        7: lambda: K * (S + a) / (S * (S + b)),
        8: lambda: K * (S + a) / ((S + b) * quadratic(zeta, omega)),
    }[entry]()


# Values per parameter name (s, rad/s); a second set with over-damping and other time scales.
VALUES = [
    dict(wc=2.1, K=2.0, wn=10.0, zeta=0.2, Kp=1.7, TL=0.1, TI=0.3, a=1.5, b=3.0, omega=8.0, tau=TAU),
    dict(wc=0.7, K=0.4, wn=4.0, zeta=1.6, Kp=5.0, TL=0.8, TI=0.05, a=9.0, b=0.2, omega=15.0, tau=0.04),
]


def params_of(model, values):
    return {n: values[n] for n in model.param_names}


# rational_model variants: (n_zeros, n_poles, integrator, delay) and their parameters.
RATIONAL = [
    ((0, 0, False, True), dict(K=1.3)),
    ((0, 1, False, True), dict(K=1.3, p1=2.0)),
    ((1, 2, True, True), dict(K=0.8, n1=0.4, wn1=6.0, zeta1=0.3)),
    ((2, 2, False, True), dict(K=2.0, n1=-0.3, n2=0.05, wn1=3.0, zeta1=0.7)),  # RHP zeros
    ((2, 3, False, True), dict(K=2.0, n1=0.5, n2=-0.02, wn1=9.0, zeta1=0.15, p1=0.8)),
    ((2, 2, True, False), dict(K=1.1, n1=0.2, n2=0.01, wn1=12.0, zeta1=0.25)),
    ((3, 3, False, True), dict(K=0.9, n1=0.3, n2=0.04, n3=0.002, wn1=5.0, zeta1=0.4, p1=1.5)),
    ((4, 4, True, True), dict(K=1.0, n1=-0.2, n2=0.05, n3=-0.003, n4=1e-4, wn1=4.0, zeta1=0.5,
                              wn2=20.0, zeta2=0.1)),
]


def rational_reference(orders, p):
    n_zeros, n_poles, integrator, _ = orders
    g = control.tf([1.0], [1.0])
    for j in range(1, n_zeros + 1):
        g = g + p[f"n{j}"] * S**j
    g = p["K"] * g
    if integrator:
        g = g / S
    for i in range(1, n_poles // 2 + 1):
        g = g / (S**2 / p[f"wn{i}"] ** 2 + 2 * p[f"zeta{i}"] * S / p[f"wn{i}"] + 1)
    if n_poles % 2:
        g = g / (S / p["p1"] + 1)
    return g


def cases():
    """(label, model, params, reference tf, tau) for every named model and rational variant."""
    out = []
    for k, values in enumerate(VALUES):
        for name in MODEL_NAMES:
            model = get_model(name)
            p = params_of(model, values)
            out.append((f"{name}-{k}", model, p, named_reference(name, p), p["tau"]))
    for orders, p in RATIONAL:
        model = rational_model(orders[0], orders[1], integrator=orders[2], delay=orders[3])
        if orders[3]:
            p = {**p, "tau": TAU}
        out.append((model.name, model, p, rational_reference(orders, p), p.get("tau", 0.0)))
    return out


CASES = cases()
IDS = [c[0] for c in CASES]


def jax_params(p):
    return {k: jnp.asarray(v) for k, v in p.items()}


def reference_response(reference, tau, omega):
    return np.asarray(reference(1j * omega)).reshape(np.shape(omega)) * np.exp(-1j * omega * tau)


@pytest.mark.parametrize("label, model, p, reference, tau", CASES, ids=IDS)
def test_frequency_response_equals_control_tf(label, model, p, reference, tau):
    with jax.enable_x64(True):
        response = np.asarray(model.frequency_response(jax_params(p), OMEGA))
    np.testing.assert_allclose(response, reference_response(reference, tau, OMEGA), rtol=1e-12)


@pytest.mark.parametrize("label, model, p, reference, tau", CASES, ids=IDS)
def test_state_space_realises_the_transfer_function(label, model, p, reference, tau):
    with jax.enable_x64(True):
        A, B, C, D = (np.asarray(x) for x in model.state_space(jax_params(p)))
        num, den = (np.asarray(x) for x in model.transfer_function(jax_params(p)))
    assert A.shape == (model.n_states, model.n_states)
    sys = control.ss(A, B[:, None], C[None, :], np.atleast_2d(D))
    expected = np.asarray(reference(1j * OMEGA))
    np.testing.assert_allclose(np.asarray(sys(1j * OMEGA)), expected, rtol=1e-11)
    np.testing.assert_allclose(np.asarray(control.tf(num, den)(1j * OMEGA)), expected, rtol=1e-11)
    poles = np.sort_complex(np.asarray(control.poles(reference), complex))
    if poles.size:  # a static gain has one decoupled dummy state instead
        assert model.n_states == poles.size
        np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(A)), poles, rtol=1e-9, atol=1e-9)
    # the realisation passes control's own conversion too (same H up to cancelled factors)
    back = control.ss2tf(sys)
    np.testing.assert_allclose(np.asarray(back(1j * OMEGA)), expected, rtol=1e-9)


@pytest.mark.parametrize("label, model, p, reference, tau", CASES, ids=IDS)
def test_phase_is_the_unwrapped_continuous_phase(label, model, p, reference, tau):
    # dense enough that the delay and the lightest resonance move < 0.1 rad per step
    omega = np.concatenate([np.geomspace(1e-3, 1.0, 300, endpoint=False), np.linspace(1.0, 60.0, 6000)])
    expected = np.unwrap(np.angle(reference_response(reference, tau, omega)))
    with jax.enable_x64(True):
        phase = np.asarray(model.phase(jax_params(p), omega))
        # a sparse grid, one frequency alone, or the frequencies in any order give the same
        # values (numerators of degree 3 and 4 were unwrapped along the frequencies asked for)
        sparse = np.asarray(model.phase(jax_params(p), omega[::700]))
        alone = np.asarray(model.phase(jax_params(p), omega[-1:]))
        shuffled = np.asarray(model.phase(jax_params(p), omega[::-350]))
    np.testing.assert_allclose(phase, expected, atol=1e-9)
    np.testing.assert_allclose(sparse, expected[::700], atol=1e-9)
    np.testing.assert_allclose(alone, expected[-1:], atol=1e-9)
    np.testing.assert_allclose(shuffled, expected[::-350], atol=1e-9)


def test_rational_phase_of_repeated_roots_on_the_imaginary_axis():
    # 1/(s² + 1)²: -360 deg above 1 rad/s, as a double undamped pair (np.roots splits the pair
    # by 6e-12 in real part, and one half counted as right-half-plane gave 0 deg)
    from pvid_jax.analysis import rational_phase

    phase = rational_phase([1.0], np.polymul([1.0, 0.0, 1.0], [1.0, 0.0, 1.0]), np.array([0.5, 2.0]))
    np.testing.assert_allclose(np.degrees(phase), [0.0, -360.0], atol=1e-9)


@pytest.mark.parametrize("plant", [((-1.0, 2.0), (1.0, 3.0, 2.0)), ((1.0, -2.0), (-1.0, -3.0, -2.0)),
                                   ((1.0, -1.0, 4.0), (1.0, 2.0, 3.0))])
def test_crossover_with_a_non_minimum_phase_plant_is_on_the_branch_from_low_frequency(plant):
    # Yc with a right-half-plane zero (written either way, or a complex pair): the phase margin
    # came out 360 deg off (364.4 instead of 4.4 deg; tau_e -6.09 s instead of 1.90 s).
    # Reference: control.tf's response unwrapped on a dense grid from 1e-4 rad/s, where the loop
    # wc/s e^{-tau s} Yc has its low-frequency phase (-90 deg), and |L| = 1 by scipy's brentq.
    import scipy.optimize
    from pvid_jax.oe import FittedModel

    wc, tau = 1.0, 0.1
    loop = lambda w: (wc / S * control.tf(*plant))(1j * np.asarray(w)) * np.exp(-1j * np.asarray(w) * tau)
    grid = np.geomspace(1e-4, 1e2, 200_000)
    magnitude = np.abs(loop(grid))
    k = np.flatnonzero(np.diff(np.sign(np.log(magnitude))))[0]
    w_c = scipy.optimize.brentq(lambda w: np.log(np.abs(loop(w))), grid[k], grid[k + 1], xtol=1e-14)
    phase = np.interp(w_c, grid, np.unwrap(np.angle(loop(grid))))
    expected_pm = 180.0 + np.degrees(phase)
    result = FittedModel(model=get_model("crossover"), params={"wc": wc, "tau": tau}, plant=plant).crossover()
    assert result["wc"] == pytest.approx(w_c, rel=1e-9)
    assert result["phase_margin_deg"] == pytest.approx(expected_pm, abs=1e-5)
    assert result["tau_e"] == pytest.approx(np.radians(90.0 - expected_pm) / w_c, rel=1e-6)


def test_fitted_model_crossover_takes_a_plant_as_lists_and_a_fast_loop():
    # FittedModel.crossover failed on a plant of lists ("Non-hashable static arguments"), which
    # fit_oe takes; and a crossover above 1e3 rad/s, in band at dt = 1e-4 s, came out NaN.
    # References: wc/s e^{-tau s} crosses at wc with PM = 90 deg - wc tau; with Yc = 1/s the
    # loop wc/s² e^{-tau s} crosses at sqrt(wc) with PM = -sqrt(wc) tau
    from pvid_jax.oe import FittedModel

    fast = FittedModel(model=get_model("crossover").sampled_at(1e-4), params={"wc": 2000.0, "tau": 1e-5}).crossover()
    assert fast["wc"] == pytest.approx(2000.0, rel=1e-9) and fast["in_band"]
    assert fast["phase_margin_deg"] == pytest.approx(90.0 - np.degrees(2000.0 * 1e-5), abs=1e-6)
    for plant in (([1.0], [1.0, 0.0]), (np.array([1.0]), np.array([1.0, 0.0]))):
        looped = FittedModel(model=get_model("crossover"), params={"wc": 4.0, "tau": 0.1}, plant=plant).crossover()
        assert looped["wc"] == pytest.approx(2.0, rel=1e-9)
        assert looped["phase_margin_deg"] == pytest.approx(-np.degrees(0.2), abs=1e-6)


def test_frequency_response_in_float32():
    model = get_model("precision-k/s")
    p = params_of(model, VALUES[0])
    response = np.asarray(model.frequency_response(jax_params(p), OMEGA))
    np.testing.assert_allclose(response, reference_response(named_reference("precision-k/s", p), TAU, OMEGA),
                               rtol=2e-5)


@pytest.mark.parametrize("label, model, p, reference, tau", CASES, ids=IDS)
def test_round_trip_and_default_params(label, model, p, reference, tau):
    with jax.enable_x64(True):
        z = model.to_unconstrained(p)
        back = {k: float(v) for k, v in model.to_physical(jnp.asarray(z)).items()}
        assert back.keys() == p.keys()
        np.testing.assert_allclose([back[k] for k in p], [p[k] for k in p], rtol=1e-13)
        z_back = model.to_unconstrained(back)
        np.testing.assert_allclose(z_back, z, rtol=1e-12, atol=1e-12)
        # default start values put |H(j wc)| at the requested magnitude
        start = model.default_params(crossover=1.6, magnitude=0.8)
        gain = np.abs(np.asarray(model.frequency_response(jax_params(start), 1.6)))
    np.testing.assert_allclose(gain, 0.8, rtol=1e-12)


def test_round_trip_batched():
    model = get_model("crossover-nm")
    p = {"K": np.array([0.5, 2.0, 9.0]), "wn": np.array([3.0, 10.0, 30.0]),
         "zeta": np.array([0.05, 0.7, 3.0]), "tau": np.array([1e-6, 0.15, 10.0])}
    with jax.enable_x64(True):
        z = model.to_unconstrained(p)
        assert z.shape == (3, 4)
        back = model.to_physical(jnp.asarray(z))
        for k in p:
            np.testing.assert_allclose(np.asarray(back[k]), p[k], rtol=1e-10)


def test_transforms_match_their_formulas_and_stay_positive():
    model = rational_model(2, 3, integrator=True)
    kinds = dict(zip(model.param_names, model.transforms))
    assert kinds == {"K": "positive", "n1": "real", "n2": "real", "wn1": "positive", "zeta1": "positive",
                     "p1": "positive", "tau": "delay"}
    z = np.random.default_rng(0).uniform(-40.0, 40.0, (200, model.n_params))
    with jax.enable_x64(True):
        p = {k: np.asarray(v) for k, v in model.to_physical(jnp.asarray(z)).items()}
    for i, name in enumerate(model.param_names):
        if kinds[name] == "positive":
            np.testing.assert_allclose(p[name], np.exp(z[:, i]), rtol=1e-14)
            assert np.all(p[name] > 0)
        elif kinds[name] == "delay":
            np.testing.assert_allclose(p[name], 0.1 * np.logaddexp(0.0, z[:, i]), rtol=1e-14)
            assert np.all(p[name] > 0)
        else:
            np.testing.assert_array_equal(p[name], z[:, i])
    # in float32 too, over the same range (exp(-40) is a normal float32)
    p32 = model.to_physical(jnp.asarray(z, jnp.float32))
    assert all(bool(jnp.all(p32[n] > 0)) for n in model.param_names if kinds[n] != "real")
    # z = 0 gives tau = 0.1 ln 2 s; tau = 0.15 s comes from z = ln(e^1.5 - 1)
    with jax.enable_x64(True):
        assert float(model.to_physical(jnp.zeros(model.n_params))["tau"]) == pytest.approx(0.1 * np.log(2.0), rel=1e-15)
    tau_z = model.to_unconstrained({**{n: 1.0 for n in model.param_names}, "tau": 0.15})[-1]
    assert tau_z == pytest.approx(np.log(np.expm1(1.5)), rel=1e-14)


def test_state_counts_follow_the_structures():
    # degree of each published denominator
    expected = {"crossover": 1, "crossover-nm": 3, "precision": 3, "precision-k/s": 4, "table1:1": 1,
                "table1:2": 1, "table1:3": 1, "table1:4": 2, "table1:5": 2, "table1:6": 1, "table1:7": 2,
                "table1:8": 3}
    assert {n: get_model(n).n_states for n in MODEL_NAMES} == expected
    assert rational_model(1, 5, integrator=True).n_states == 6


def test_models_are_hashable_structures():
    assert get_model("precision") == get_model("precision")
    assert hash(get_model("table1:8")) == hash(get_model("table1:8"))
    assert get_model("precision") != get_model("precision-k/s")
    m = rational_model(1, 2)
    assert get_model(m) is m


@pytest.mark.parametrize("name", ["foo", "table1:9", "table1:0", "table1:x", "crossover-NM", "", "table1:8 ", "table1:+8"])
def test_get_model_rejects_unknown_names(name):
    with pytest.raises(ValueError, match="Unknown model"):
        get_model(name)


def test_get_model_rejects_other_types():
    with pytest.raises(TypeError):
        get_model(3)


def test_rational_model_rejects_bad_orders():
    with pytest.raises(ValueError, match="improper"):
        rational_model(2, 1)
    rational_model(2, 1, integrator=True)  # 2 zeros over 1 pole plus the integrator is proper
    for bad in [(-1, 2), (1.5, 2), (0, -1), (None, 2), (float("nan"), 2), (True, 1), (1, "2")]:
        with pytest.raises(ValueError, match="whole numbers"):
            rational_model(*bad)


def test_to_unconstrained_rejects_out_of_range_values():
    model = get_model("crossover-nm")
    good = {"K": 2.0, "wn": 10.0, "zeta": 0.2, "tau": 0.15}
    with pytest.raises(ValueError, match="missing"):
        model.to_unconstrained({k: v for k, v in good.items() if k != "zeta"})
    with pytest.raises(ValueError, match="positive"):
        model.to_unconstrained({**good, "zeta": -0.1})
    with pytest.raises(ValueError, match="tau"):
        model.to_unconstrained({**good, "tau": 0.0})
    with pytest.raises(ValueError, match="positive"):
        model.to_unconstrained({**good, "K": np.nan})


def test_delay_of():
    with jax.enable_x64(True):
        assert float(get_model("crossover").delay_of({"wc": 1.0, "tau": 0.2})) == 0.2
        assert float(rational_model(0, 1, delay=False).delay_of({"K": 1.0, "p1": 2.0})) == 0.0
    assert models.DELAY_SCALE == 0.1


DT = 1.0 / 12.0  # s: the seed's sampling; Nyquist pi/DT = 37.7 rad/s


@pytest.mark.parametrize("model", [get_model("precision-k/s"), get_model("table1:8"),
                                   rational_model(1, 4, integrator=True)], ids=lambda m: m.name)
def test_sampled_model_keeps_every_mode_in_the_primary_strip(model):
    # any unconstrained z gives poles with |Im s| < pi/dt (numpy's roots of each section's
    # s² + 2 zeta wn s + wn²), real part -exp(z_zeta); the other parameters keep their transforms
    sampled = model.sampled_at(DT)
    assert sampled.nyquist == pytest.approx(np.pi / DT, rel=1e-15) and model.nyquist is None
    z = np.random.default_rng(1).uniform(-30.0, 30.0, (300, model.n_params))
    with jax.enable_x64(True):
        p = {k: np.asarray(v) for k, v in sampled.to_physical(jnp.asarray(z)).items()}
        plain = {k: np.asarray(v) for k, v in model.to_physical(jnp.asarray(z)).items()}
    pairs = sampled.second_order_pairs
    assert len(pairs) == {"precision-k/s": 1, "table1:8": 1}.get(model.name, 2)
    for wn, zeta in pairs:
        assert np.all(p[wn] > 0) and np.all(p[zeta] > 0) and np.all(np.isfinite(p[wn] * p[zeta]))
        roots = np.array([np.roots([1.0, 2 * c * w, w * w]) for w, c in zip(p[wn], p[zeta])])
        assert np.max(np.abs(roots.imag)) < sampled.nyquist * (1 + 1e-9)
        np.testing.assert_allclose(p[wn] * p[zeta], np.exp(z[:, sampled.param_names.index(zeta)]), rtol=1e-12)
    assert np.max(plain["wn" if "wn" in plain else pairs[0][0]]) > 1e10  # unsampled: unbounded
    for name in set(model.param_names) - {n for pair in pairs for n in pair}:
        np.testing.assert_array_equal(p[name], plain[name])


def test_sampled_model_round_trip_and_out_of_strip_values():
    model = get_model("crossover-nm")
    sampled = model.sampled_at(DT)
    # light, heavy and over-damped modes, below and above the Nyquist frequency
    p = {"K": np.full(5, 2.0), "wn": np.array([0.5, 10.0, 37.0, 74.6, 1e4]),
         "zeta": np.array([0.01, 0.2, 0.01, 0.9, 3.0]), "tau": np.full(5, 0.15)}
    with jax.enable_x64(True):
        back = sampled.to_physical(jnp.asarray(sampled.to_unconstrained(p)))
    for k in p:
        np.testing.assert_allclose(np.asarray(back[k]), p[k], rtol=1e-11)
    # 74.6 rad/s with zeta 0.001 oscillates at 74.6 rad/s, aliased to 0.8 rad/s at 12 Hz
    alias = {"K": 2.0, "wn": 74.6, "zeta": 1e-3, "tau": 0.15}
    model.to_unconstrained(alias)
    with pytest.raises(ValueError, match="Nyquist frequency 37.69"):
        sampled.to_unconstrained(alias)
    for dt in (0.0, np.inf, "0.1", True):  # inf gave a Nyquist frequency of 0, forcing every zeta >= 1
        with pytest.raises(ValueError, match="dt must be a positive number of seconds"):
            model.sampled_at(dt)
