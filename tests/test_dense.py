"""dense.py: the unrolled small linear algebra against numpy (float64) and
finite differences."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxgrasp.core import dense


def spd(rng, batch, n):
    X = rng.normal(size=(batch, n, n + 2))
    return X @ np.swapaxes(X, 1, 2) + 1e-3 * np.eye(n)


@pytest.mark.parametrize("n", [1, 4, 7, dense.UNROLL_MAX + 1])
def test_cholesky_solve_matches_numpy(n):
    rng = np.random.default_rng(n)
    M, rhs = spd(rng, 64, n), rng.normal(size=(64, n))
    got = jax.vmap(dense.spd_solve)(jnp.asarray(M), jnp.asarray(rhs))
    np.testing.assert_allclose(got, np.linalg.solve(M, rhs[..., None])[..., 0], rtol=1e-9,
                               atol=1e-12)
    L = dense.cholesky(jnp.asarray(M[0]))
    if n <= dense.UNROLL_MAX:
        L = np.array([[float(L[i][k]) if k <= i else 0.0 for k in range(n)] for i in range(n)])
    np.testing.assert_allclose(L, np.linalg.cholesky(M[0]), rtol=1e-10, atol=1e-12)


def test_products_match_dots():
    rng = np.random.default_rng(0)
    for m, n in [(51, 4), (600, 7)]:  # elementwise and dot paths of weighted_gram
        A, x, y, d = (rng.normal(size=(m, n)), rng.normal(size=n), rng.normal(size=m),
                      rng.uniform(size=m))
        np.testing.assert_allclose(dense.matvec(jnp.asarray(A), jnp.asarray(x)), A @ x, rtol=1e-12)
        np.testing.assert_allclose(dense.rmatvec(jnp.asarray(A), jnp.asarray(y)), A.T @ y,
                                   rtol=1e-12)
        np.testing.assert_allclose(dense.weighted_gram(jnp.asarray(A), jnp.asarray(d)),
                                   A.T @ (d[:, None] * A), rtol=1e-12)


@pytest.mark.parametrize("n", [2, 3, 4])
def test_symmetric_eigenvalues_match_eigvalsh(n):
    rng = np.random.default_rng(n)
    S = rng.normal(size=(2000, n, n))
    S = S + np.swapaxes(S, 1, 2)
    S[:500] = np.round(S[:500])  # repeated eigenvalues are common among small integer matrices
    got = np.sort(np.asarray(jax.vmap(dense.symmetric_eigenvalues)(jnp.asarray(S))), axis=-1)
    ref = np.linalg.eigvalsh(S)
    scale = np.maximum(np.max(np.abs(ref), axis=-1, keepdims=True), 1.0)
    assert np.max(np.abs(got - ref) / scale) < 1e-13


def test_symmetric_eigenvalues_refuses_matrices_above_jacobi_max():
    with pytest.raises(ValueError, match="expected n <= 4, got a 5 x 5"):
        dense.symmetric_eigenvalues(jnp.eye(dense.JACOBI_MAX + 1))


@pytest.mark.parametrize("n", [2, 3, 4])
def test_symmetric_eigen_vectors_diagonalise_also_with_repeated_eigenvalues(n):
    """S = V diag(w) V^T with V orthogonal, w equal to numpy's eigenvalues, for
    random S and for S with clusters of equal eigenvalues (integers 0-3 in a
    random basis: rank-deficient, the slow case of cyclic Jacobi)."""
    rng = np.random.default_rng(10 + n)
    X = rng.normal(size=(1000, n, n))
    Q = np.linalg.qr(rng.normal(size=(1000, n, n)))[0]
    d = np.round(rng.uniform(0.0, 3.0, size=(1000, n)))
    for S in (X @ np.swapaxes(X, 1, 2), Q @ (d[:, :, None] * np.swapaxes(Q, 1, 2))):
        w, V = (np.asarray(a) for a in jax.vmap(dense.symmetric_eigen)(jnp.asarray(S)))
        ref = np.linalg.eigvalsh(S)
        scale = np.maximum(np.max(np.abs(ref), axis=-1), 1e-300)
        assert np.max(np.abs(np.sort(w, axis=-1) - ref).max(axis=-1) / scale) < 1e-13
        rebuilt = V @ (w[:, :, None] * np.swapaxes(V, 1, 2))
        assert np.max(np.abs(rebuilt - S).max(axis=(1, 2)) / scale) < 1e-13
        assert np.max(np.abs(np.swapaxes(V, 1, 2) @ V - np.eye(n))) < 1e-13


@pytest.mark.parametrize("n, fused", [(4, True), (4, False), (7, True)])
def test_eigh_diagonalises_by_jacobi_or_the_library(n, fused):
    """dense.eigh: Jacobi up to JACOBI_MAX when fused, the library otherwise."""
    rng = np.random.default_rng(n)
    X = rng.normal(size=(64, n, n))
    S = X @ np.swapaxes(X, 1, 2)
    w, V = (np.asarray(a) for a in jax.vmap(lambda a: dense.eigh(a, fused))(jnp.asarray(S)))
    np.testing.assert_allclose(np.sort(w, axis=-1), np.linalg.eigvalsh(S), rtol=0,
                               atol=1e-12 * np.abs(S).max())
    np.testing.assert_allclose(V @ (w[:, :, None] * np.swapaxes(V, 1, 2)), S, rtol=0,
                               atol=1e-12 * np.abs(S).max())


@pytest.mark.parametrize("shape", [(3, 3), (4, 3), (3, 4), (4, 4)])
def test_spectral_norm_matches_numpy_also_for_degenerate_matrices(shape):
    rng = np.random.default_rng(sum(shape))
    X = rng.normal(size=(3000,) + shape)
    U, s, Vt = np.linalg.svd(X[:1000], full_matrices=False)
    s[:, 1] = s[:, 0]  # equal top singular values
    X[:1000] = (U * s[:, None, :]) @ Vt
    X[1000:1500, :, 0] = 0.0  # rank-deficient
    X[1500:2000] *= 1e-7
    got = np.asarray(jax.vmap(dense.spectral_norm)(jnp.asarray(X)))
    ref = np.linalg.norm(X, 2, axis=(-2, -1))
    assert np.max(np.abs(got - ref) / ref) < 1e-13


def test_spectral_norm_gradient():
    rng = np.random.default_rng(5)
    X = rng.normal(size=(3, 3))
    U, _, Vt = np.linalg.svd(X)
    np.testing.assert_allclose(jax.grad(dense.spectral_norm)(jnp.asarray(X)),
                               np.outer(U[:, 0], Vt[0]), atol=1e-10)
    eps, E = 1e-6, rng.normal(size=(3, 3))
    fd = (np.linalg.norm(X + eps * E, 2) - np.linalg.norm(X - eps * E, 2)) / (2 * eps)
    assert float(jnp.sum(jax.grad(dense.spectral_norm)(jnp.asarray(X)) * E)) == pytest.approx(
        fd, rel=1e-7)
    # At repeated singular values: JAX's subgradient; at 0: the subgradient 0 (no NaN).
    Y = jnp.diag(jnp.array([1.0, 1.0, 0.0]))
    np.testing.assert_allclose(jax.grad(dense.spectral_norm)(Y),
                               jax.grad(lambda Z: jnp.linalg.norm(Z, 2))(Y), atol=1e-12)
    np.testing.assert_array_equal(jax.grad(dense.spectral_norm)(jnp.zeros((3, 3))), 0.0)


@pytest.mark.parametrize("shape", [(3, 3), (4, 3), (3, 4), (4, 4)])
def test_spectral_norm_closed_form_derivative(shape):
    """The custom JVP (top singular pair) against central differences of numpy's
    norm, and against autodiff through the Jacobi sweeps (`spectral_norm_plain`)."""
    rng = np.random.default_rng(10 + sum(shape))
    X = rng.normal(size=(200,) + shape)
    X[100:] *= 1e-6  # small scale: d sigma must not lose precision
    E = rng.normal(size=X.shape)
    eps = 1e-6 * np.abs(X).max(axis=(1, 2))
    fd = np.array([(np.linalg.norm(x + h * e, 2) - np.linalg.norm(x - h * e, 2)) / (2 * h)
                   for x, e, h in zip(X, E, eps)])
    grad = np.asarray(jax.vmap(jax.grad(dense.spectral_norm))(jnp.asarray(X)))
    np.testing.assert_allclose(np.sum(grad * E, axis=(1, 2)), fd, rtol=1e-6, atol=1e-8)
    U, _, Vt = np.linalg.svd(X)
    np.testing.assert_allclose(grad, U[:, :, :1] * Vt[:, :1, :], atol=1e-10)
    plain = np.asarray(jax.vmap(jax.grad(dense.spectral_norm_plain))(jnp.asarray(X)))
    np.testing.assert_allclose(grad, plain, atol=1e-10)
    tangent = jax.jvp(jax.vmap(dense.spectral_norm), (jnp.asarray(X),), (jnp.asarray(E),))[1]
    np.testing.assert_allclose(tangent, np.sum(grad * E, axis=(1, 2)), rtol=1e-12, atol=1e-15)


def test_derivatives_through_sweeps_trace_the_plain_norm():
    """Within dense.derivatives_through_sweeps, spectral_norm's derivative is
    autodiff through the sweeps (a different program from the closed form,
    the same value to rounding), and outside it is the closed form again."""
    X = jnp.asarray(np.random.default_rng(3).normal(size=(4, 3)))

    def program(f):
        return str(jax.make_jaxpr(jax.grad(f))(X))

    with dense.derivatives_through_sweeps():
        inside = program(dense.spectral_norm)
        grad_inside = jax.grad(dense.spectral_norm)(X)
    assert inside == program(dense.spectral_norm_plain)
    assert program(dense.spectral_norm) == program(dense.spectral_norm_closed_form) != inside
    np.testing.assert_allclose(grad_inside, jax.grad(dense.spectral_norm)(X), atol=1e-12)


@pytest.mark.parametrize("shape", [(3, 3), (3, 2), (2, 4)])
def test_norms_of_a_matrix_with_a_nan_are_nan(shape):
    """A NaN entry gives a NaN norm and derivative, never the 0 of a zero matrix
    (a `top > 0` guard alone reads NaN as 0, which would hide a NaN in a
    Jacobian's derivative from margin (26)); the zero matrix still gives 0."""
    rng = np.random.default_rng(sum(shape))
    X = rng.normal(size=shape)
    X[0, 1] = np.nan
    for norm in (dense.spectral_norm, dense.spectral_norm_plain, dense.spectral_norm_bound):
        assert np.isnan(float(norm(jnp.asarray(X))))
        assert float(norm(jnp.zeros(shape))) == 0.0
    _, tangent = jax.jvp(dense.spectral_norm, (jnp.asarray(X),), (jnp.ones(shape),))
    assert np.isnan(float(tangent))
    assert np.all(np.isnan(np.asarray(jax.grad(dense.spectral_norm)(jnp.asarray(X)))))


@pytest.mark.parametrize("m,n", [(6, 6), (9, 6), (12, 6), (20, 6)])
def test_householder_qr_matches_numpy(m, n):
    rng = np.random.default_rng(m)
    A = rng.normal(size=(32, m, n))
    A[0, :, 2] = 0.0  # a zero column: the identity reflection
    A[1, :, 3] = A[1, :, 1]  # a repeated column
    Q, R = jax.vmap(dense.householder_qr)(jnp.asarray(A))
    Q, R = np.asarray(Q), np.asarray(R)
    np.testing.assert_allclose(Q @ np.swapaxes(Q, 1, 2), np.broadcast_to(np.eye(m), Q.shape),
                               atol=1e-14)
    np.testing.assert_allclose(Q[:, :, :n] @ R, A, atol=1e-13)
    np.testing.assert_allclose(np.tril(R, -1), 0.0, atol=0)
    np.testing.assert_allclose(np.swapaxes(Q[:, :, n:], 1, 2) @ A, 0.0, atol=1e-13)
    # R is unique up to the signs of its rows (full column rank lanes).
    R_np = np.linalg.qr(A[2:], mode="r")
    np.testing.assert_allclose(np.abs(R[2:]), np.abs(R_np), rtol=1e-10, atol=1e-12)


def test_upper_triangular_solve_matches_numpy():
    rng = np.random.default_rng(3)
    R = np.triu(rng.normal(size=(16, 6, 6))) + 3.0 * np.eye(6)
    rhs = rng.normal(size=(16, 6, 9))
    got = jax.vmap(dense.upper_triangular_solve)(jnp.asarray(R), jnp.asarray(rhs))
    np.testing.assert_allclose(got, np.linalg.solve(R, rhs), rtol=1e-11, atol=1e-12)


def test_spectral_norm_bound_brackets_the_norm():
    rng = np.random.default_rng(5)
    X = rng.normal(size=(1000, 6, 6))
    X[:200] = np.round(X[:200])  # repeated singular values
    X[200:300, :, 5] *= 1e-12  # nearly rank-deficient
    X[300:310] = 0.0
    X[310:320] *= 1e150  # no overflow
    got = np.asarray(jax.vmap(dense.spectral_norm_bound)(jnp.asarray(X)))
    ref = np.linalg.norm(X, 2, axis=(1, 2))
    nonzero = ref > 0
    ratio = got[nonzero] / ref[nonzero]
    assert np.all(ratio >= 1.0 - 1e-12) and np.all(ratio <= 6.0 ** (1 / 512) + 1e-12)
    np.testing.assert_array_equal(got[~nonzero], 0.0)


def _orthonormal(rng, rows, cols):
    q, _ = np.linalg.qr(rng.normal(size=(rows, cols)))
    return q


@pytest.mark.parametrize("m,n", [(3, 3), (3, 4), (3, 12), (2, 5)])
def test_pseudo_inverse_matches_numpy_also_for_rank_deficient_matrices(m, n):
    """Random, finger-masked (zero columns), rank-deficient and zero matrices
    against numpy's pinv with the library's cutoff."""
    rng = np.random.default_rng(10 * m + n)
    M = rng.normal(size=(1200, m, n))
    M[:300, :, n // 2:] = 0.0  # the joints of other fingers
    M[300:600, -1] = 0.3 * M[300:600, 0] - M[300:600, 1 % m]  # row rank m - 1
    M[600:610] = 0.0
    got = np.asarray(jax.vmap(dense.pseudo_inverse)(jnp.asarray(M)))
    ref = np.linalg.pinv(M, rcond=dense.pinv_rtol(m, n, np.float64))
    scale = np.maximum(np.max(np.abs(ref), axis=(1, 2)), 1.0)
    assert np.max(np.max(np.abs(got - ref), axis=(1, 2)) / scale) < 1e-13


def test_pseudo_inverse_of_graded_matrices_from_their_construction():
    """M = U diag(s) V^T with s = (1, 1e-4, 1e-9): M+ = V diag(1 / s) U^T. The
    rounding of M alone moves M+ by about cond^2 eps / cond = 1e-7 of its size."""
    rng = np.random.default_rng(3)
    s = np.array([1.0, 1e-4, 1e-9])
    worst = 0.0
    for _ in range(50):
        U, V = _orthonormal(rng, 3, 3), _orthonormal(rng, 12, 3)
        M = (U * s) @ V.T
        exact = (V / s) @ U.T
        got = np.asarray(dense.pseudo_inverse(jnp.asarray(M)))
        worst = max(worst, np.max(np.abs(got - exact)) / np.max(np.abs(exact)))
    assert worst < 1e-6


def test_pseudo_inverse_rejects_more_rows_than_columns():
    with pytest.raises(ValueError, match="expected rows <= columns, got shape"):
        dense.pseudo_inverse(jnp.ones((4, 3)))


def test_pseudo_inverse_jvp_matches_central_differences():
    rng = np.random.default_rng(4)
    M = jnp.asarray(rng.normal(size=(3, 7)))
    dM = jnp.asarray(rng.normal(size=(3, 7)))
    _, tangent = jax.jvp(dense.pseudo_inverse, (M,), (dM,))
    step = 1e-6
    central = (dense.pseudo_inverse(M + step * dM) - dense.pseudo_inverse(M - step * dM)) / (2 * step)
    np.testing.assert_allclose(tangent, central, rtol=1e-7, atol=1e-8)
    # Rank deficient (constant rank along dM): the Golub-Pereyra form still holds.
    R = M.at[2].set(M[0] + M[1])
    dR = dM.at[2].set(dM[0] + dM[1])
    _, tangent = jax.jvp(dense.pseudo_inverse, (R,), (dR,))
    central = (dense.pseudo_inverse(R + step * dR) - dense.pseudo_inverse(R - step * dR)) / (2 * step)
    np.testing.assert_allclose(tangent, central, rtol=1e-6, atol=1e-7)
