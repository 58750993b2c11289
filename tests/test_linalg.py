"""The plain-XLA expm and SPD solve against scipy / numpy."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

from pvid_jax import _linalg


@pytest.mark.parametrize("function", ["expm", "expm_forward"])
@pytest.mark.parametrize("scale", [1e-6, 0.3, 1.0, 7.0, 300.0])
@pytest.mark.parametrize("n", [1, 5, 14])
def test_expm_equals_scipy(n, scale, function):
    rng = np.random.default_rng(n)
    M = rng.normal(size=(n, n)) * scale / np.sqrt(n)
    with jax.enable_x64(True):
        ours = np.asarray(getattr(_linalg, function)(jnp.asarray(M)))
    reference = scipy.linalg.expm(M)
    assert np.max(np.abs(ours - reference)) <= 1e-12 * max(1.0, np.max(np.abs(reference))) * max(1.0, scale)


@pytest.mark.parametrize("function", ["expm", "expm_forward"])
def test_expm_derivative_equals_finite_difference(function):
    rng = np.random.default_rng(3)
    M, E = rng.normal(size=(6, 6)), rng.normal(size=(6, 6))
    with jax.enable_x64(True):
        _, tangent = jax.jvp(getattr(_linalg, function), (jnp.asarray(M),), (jnp.asarray(E),))
    h = 1e-6
    difference = (scipy.linalg.expm(M + h * E) - scipy.linalg.expm(M - h * E)) / (2 * h)
    np.testing.assert_allclose(np.asarray(tangent), difference, rtol=1e-7, atol=1e-8)


def test_expm_forward_under_vmap_squares_each_matrix_as_it_needs():
    # A batch whose norms need 0 and 9 squarings (a rotation, e^M of size 1): the loop runs
    # for the larger, the smaller must not be squared further (each equals scipy).
    rng = np.random.default_rng(5)
    skew = rng.normal(size=(4, 4))
    M = np.stack([0.1 * rng.normal(size=(4, 4)), 50.0 * (skew - skew.T)])
    with jax.enable_x64(True):
        ours = np.asarray(jax.vmap(_linalg.expm_forward)(jnp.asarray(M)))
    for got, matrix in zip(ours, M):
        reference = scipy.linalg.expm(matrix)
        assert np.max(np.abs(got - reference)) <= 1e-12 * max(1.0, np.max(np.abs(matrix)))


@pytest.mark.parametrize("n", [1, 4, 13])
def test_cholesky_solve_equals_numpy(n):
    rng = np.random.default_rng(n)
    X = rng.normal(size=(3 * n, n))
    A, b = X.T @ X + 1e-3 * np.eye(n), rng.normal(size=n)
    with jax.enable_x64(True):
        ours = np.asarray(_linalg.cholesky_solve(jnp.asarray(A), jnp.asarray(b)))
    np.testing.assert_allclose(ours, np.linalg.solve(A, b), rtol=1e-10, atol=1e-12)
    B = rng.normal(size=(n, 3))  # several right-hand sides, one factorisation
    with jax.enable_x64(True):
        ours = np.asarray(_linalg.cholesky_solve(jnp.asarray(A), jnp.asarray(B)))
    np.testing.assert_allclose(ours, np.linalg.solve(A, B), rtol=1e-10, atol=1e-12)
