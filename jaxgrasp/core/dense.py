"""Small dense linear algebra for one lane, written as elementwise arithmetic.

Grasp LPs have few variables (n = nc r - 5: 4 to 16), and the IPM and the
polish solve n x n symmetric positive definite systems every iteration, for a
batch of 10^5-10^6 lanes. `jnp.linalg.cholesky` and `cho_solve`, vmapped,
become batched library calls (cuSOLVER/LAPACK) that run one tiny matrix at a
time and cannot fuse with the arithmetic around them. Here the factorisation
and the triangular solves are unrolled over the (static) matrix size into
scalar arithmetic, which vmap turns into elementwise operations on (B,)
vectors: XLA fuses them into a few kernels and the batch, not the matrix,
fills the machine. Products with A are written as multiply-and-reduce for the
same reason. Above `UNROLL_MAX` the library routines are used.

The margins (18), (26) need spectral norms of many 3 x 3 and 4 x 4 matrices;
`spectral_norm` takes them from unrolled Jacobi eigenvalues of the Gram matrix,
in place of a batched SVD (3.4x faster margins on the H100), with a
closed-form derivative (the top singular pair) so that gradients do not run
backwards through the sweeps, and the
pseudo-inverses of the 3 x nq finger Jacobians from one-sided Jacobi
(`pseudo_inverse`). The grasp matrix's factorisation (`grasp.factor`) is an
unrolled Householder QR (`householder_qr`), and the polish's (A_S^T A_S)^+ an
unrolled Jacobi eigendecomposition with vectors (`symmetric_eigen`).
"""

from __future__ import annotations

import contextlib
import contextvars
import functools

import jax
import jax.numpy as jnp

# Largest n factorised by the unrolled code (the traced graph grows as n^3 / 6).
UNROLL_MAX = 16


def matvec(A, x, fused=True):
    """A x for one lane (m x n times n), as a multiply-and-reduce (fused) or a dot."""
    return jnp.sum(A * x[None, :], axis=1) if fused else A @ x


def rmatvec(A, y, fused=True):
    """A^T y for one lane (n x m times m), as a multiply-and-reduce (fused) or a dot."""
    return jnp.sum(A * y[:, None], axis=0) if fused else A.T @ y


# Largest m n^2 for which `weighted_gram` multiplies and reduces elementwise; above
# it the (m, n, n) products are too big to stay fused and a dot is faster.
GRAM_ELEMENTWISE_MAX = 4096


def weighted_gram(A, d, fused=True):
    """A^T diag(d) A (n x n) for one lane: multiply-and-reduce (fused, for small
    m n^2) or a dot."""
    m, n = A.shape
    if not fused or m * n * n > GRAM_ELEMENTWISE_MAX:
        return A.T @ (d[:, None] * A)
    return jnp.sum((A * d[:, None])[:, :, None] * A[:, None, :], axis=0)


def cholesky(M, fused=True):
    """Lower Cholesky factor of a symmetric positive definite n x n M.

    Returns the factor as a list of rows of scalars (L[i][k], k <= i) when
    fused and n <= UNROLL_MAX (`cholesky_entries`), else the array of
    `jnp.linalg.cholesky` (whose result is NaN where M is not positive definite).
    """
    n = M.shape[-1]
    if n > UNROLL_MAX or not fused:
        return jnp.linalg.cholesky(M)
    return cholesky_entries([[M[i, j] for j in range(i + 1)] for i in range(n)],
                            jnp.finfo(M.dtype).tiny)


def cholesky_entries(M, tiny):
    """The Cholesky factor of M given as its lower triangle, a list of rows of
    entries (M[i][j], j <= i): scalars, or arrays of one shape (a block of
    lanes, as in the fused IPM kernel, `lp/fused.py`). Returns L in the same
    form. The pivots are floored at `tiny` so that a singular M gives large,
    finite numbers, never NaN (the callers check their results)."""
    n = len(M)
    L = [[None] * (i + 1) for i in range(n)]
    for j in range(n):
        pivot = M[j][j] - sum((L[j][k] * L[j][k] for k in range(j)), jnp.zeros_like(M[j][j]))
        L[j][j] = jnp.sqrt(jnp.maximum(pivot, tiny))
        for i in range(j + 1, n):
            dot = sum((L[i][k] * L[j][k] for k in range(j)), jnp.zeros_like(M[i][j]))
            L[i][j] = (M[i][j] - dot) / L[j][j]
    return L


def cho_solve(L, rhs):
    """Solve (L L^T) x = rhs for a factor from `cholesky`."""
    if not isinstance(L, list):
        return jax.scipy.linalg.cho_solve((L, True), rhs)
    return jnp.stack(cho_solve_entries(L, [rhs[i] for i in range(len(L))]))


def cho_solve_entries(L, rhs):
    """Solve (L L^T) x = rhs for L from `cholesky_entries` and rhs a list of n
    entries (scalars or arrays of one shape); returns x as such a list."""
    n = len(L)
    z = [None] * n
    for i in range(n):  # L z = rhs
        z[i] = (rhs[i] - sum((L[i][k] * z[k] for k in range(i)), jnp.zeros_like(rhs[i]))) / L[i][i]
    x = [None] * n
    for i in reversed(range(n)):  # L^T x = z
        x[i] = (z[i] - sum((L[k][i] * x[k] for k in range(i + 1, n)), jnp.zeros_like(z[i]))) / L[i][i]
    return x


def spd_solve(M, rhs, fused=True):
    """Solve M x = rhs for a symmetric positive definite M (one lane)."""
    return cho_solve(cholesky(M, fused), rhs)


def jacobi_sweeps(n: int) -> int:
    """Sweeps that reach float64 precision for n x n (measured on 20,000 random
    and degenerate matrices: 4 for n <= 3, 5 for n = 4)."""
    return 4 if n <= 3 else 5


# Largest n the unrolled scalar Jacobi sweep serves. The margins need n <= 4 (the
# 3 x 3 and 3 x 4 Gram matrices of (20)-(27)), the polish's n x n Gram matrix has
# n = 4 for three FPC contacts. (Tried for the polish up to n = 8, where n + 3
# sweeps reach float64 also with repeated eigenvalues: at n = 7 the polish was
# 6.5x slower than the library's eigh on this CPU, bench_pipeline_cpu_s17.)
JACOBI_MAX = 4


def jacobi_rotation(apq, app, aqq):
    """(c, s) of the plane rotation that zeroes apq of [[app, apq], [apq, aqq]]:
    columns p' = c p - s q, q' = s p + c q. t = tan(angle) in its smooth form
    2 a_pq sgn(d) / (|d| + sqrt(d^2 + 4 a_pq^2)) (d = a_qq - a_pp): 0 where
    a_pq = 0, also for d = 0."""
    d = aqq - app
    sign = jnp.where(d >= 0, 1.0, -1.0)
    tiny = jnp.finfo(jnp.result_type(apq)).tiny
    t = 2.0 * apq * sign / (jnp.abs(d) + jnp.sqrt(d * d + 4.0 * apq * apq + tiny))
    c = 1.0 / jnp.sqrt(1.0 + t * t)
    return c, t * c


def jacobi_sweep_entries(A, V=None):
    """One cyclic Jacobi sweep of a symmetric n x n matrix given as a list of
    rows of entries (scalars, or arrays of one shape: a block of lanes, as in
    the fused IPM kernel, `lp/fused.py`): every off-diagonal entry rotated to
    zero once (`jacobi_rotation`). V: the eigenvector rows accumulated so far,
    or None. Returns (A, V) in the same form."""
    n = len(A)
    A = [list(row) for row in A]
    V = [list(row) for row in V] if V is not None else None
    for p in range(n - 1):
        for q in range(p + 1, n):
            c, s = jacobi_rotation(A[p][q], A[p][p], A[q][q])
            # A <- R^T A R (and V <- V R) with the rotation R in the (p, q) plane.
            for k in range(n):
                akp, akq = A[k][p], A[k][q]
                A[k][p], A[k][q] = c * akp - s * akq, s * akp + c * akq
            for k in range(n):
                apk, aqk = A[p][k], A[q][k]
                A[p][k], A[q][k] = c * apk - s * aqk, s * apk + c * aqk
            if V is not None:
                for k in range(n):
                    vkp, vkq = V[k][p], V[k][q]
                    V[k][p], V[k][q] = c * vkp - s * vkq, s * vkp + c * vkq
    return A, V


def symmetric_eigen(S, sweeps=None, vectors=True):
    """Eigenvalues w (n,) and eigenvectors V (n, n) (columns; S = V diag(w) V^T)
    of a small symmetric S by cyclic Jacobi rotations, unrolled (V is None
    without `vectors`).

    Each sweep rotates every off-diagonal entry to zero once (`jacobi_rotation`,
    finite derivatives where a_pq = 0), on scalars, so that vmap makes it
    elementwise work on the batch in place of a batched library eigh;
    convergence is quadratic (sweeps: default `jacobi_sweeps(n)`). The
    eigenvalues are not sorted.
    """
    n = S.shape[-1]
    if n > JACOBI_MAX:
        raise ValueError(f"symmetric_eigen: expected n <= {JACOBI_MAX}, got a {n} x {n} "
                         "matrix (the unrolled sweep's graph grows as n^3)")
    sweeps = jacobi_sweeps(n) if sweeps is None else sweeps

    def sweep(_, state):  # entries as scalars
        M, Vm = state
        A = [[M[i, j] for j in range(n)] for i in range(n)]
        V = [[Vm[i, j] for j in range(n)] for i in range(n)] if vectors else None
        A, V = jacobi_sweep_entries(A, V)
        return _stack_rows(A), (_stack_rows(V) if vectors else Vm)

    # One sweep unrolled, the sweeps looped: a small graph to compile and to differentiate.
    start = jnp.eye(n, dtype=S.dtype) if vectors else jnp.zeros((), S.dtype)
    M, V = jax.lax.fori_loop(0, sweeps, sweep, (S, start))
    return jnp.diagonal(M), (V if vectors else None)


def _stack_rows(rows):
    """The n x n array of a list of rows of scalars."""
    return jnp.stack([jnp.stack(row) for row in rows])


def eigh(S, fused=True):
    """(w, V) of a small symmetric S: Jacobi's (`symmetric_eigen`, unsorted) when
    fused and n <= JACOBI_MAX, else `jnp.linalg.eigh` (as `cholesky` falls back
    above UNROLL_MAX)."""
    if fused and S.shape[-1] <= JACOBI_MAX:
        return symmetric_eigen(S)
    return jnp.linalg.eigh(S)


def symmetric_eigenvalues(S, sweeps=None):
    """Eigenvalues (n,) of a small symmetric S (`symmetric_eigen` without vectors)."""
    return symmetric_eigen(S, sweeps, vectors=False)[0]


def gram(X):
    """The smaller Gram matrix of X (p x q): X^T X (q x q) if q <= p, else X X^T."""
    return X.T @ X if X.shape[-1] <= X.shape[-2] else X @ X.T


def _zero_unless_nan(a):
    """0 where a is a number, NaN where it is NaN: the value of a norm at
    a <= 0, so that a NaN input is never read as a zero norm."""
    return jnp.where(jnp.isnan(a), a, 0.0)


def _norm_from_top(top):
    """sqrt(top) for top > 0; 0 (with a finite derivative) at top = 0; NaN for NaN."""
    positive = top > 0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, top, 1.0)), _zero_unless_nan(top))


def spectral_norm_plain(X, sweeps=None):
    """`spectral_norm` without its custom derivative: autodiff runs through the
    Jacobi sweeps (reverse mode through the whole LP build was 4-5x slower with
    it; kept for the benchmark's "before" and as the tests' reference)."""
    return _norm_from_top(jnp.max(symmetric_eigenvalues(gram(X), sweeps)))


_THROUGH_SWEEPS = contextvars.ContextVar("jaxgrasp_norms_through_sweeps", default=False)


@contextlib.contextmanager
def derivatives_through_sweeps():
    """Within this context, `spectral_norm` is `spectral_norm_plain`: its
    derivative is autodiff through the Jacobi sweeps instead of the closed
    form. The slower variant, for benchmarks that race the two and as a
    reference. It is read when a function is traced: a jitted function traced
    outside the context keeps the closed form."""
    token = _THROUGH_SWEEPS.set(True)
    try:
        yield
    finally:
        _THROUGH_SWEEPS.reset(token)


def spectral_norm(X, sweeps=None):
    """Largest singular value of a small matrix X (p x q), with the closed-form
    derivative of `spectral_norm_closed_form` (or, within
    `derivatives_through_sweeps`, `spectral_norm_plain`)."""
    if _THROUGH_SWEEPS.get():
        return spectral_norm_plain(X, sweeps)
    return spectral_norm_closed_form(X, sweeps)


@functools.partial(jax.custom_jvp, nondiff_argnums=(1,))
def spectral_norm_closed_form(X, sweeps=None):
    """Largest singular value of a small matrix X (p x q): the square root of the
    largest eigenvalue of its smaller Gram matrix (`symmetric_eigenvalues`).

    Its derivative is the closed form d sigma = d lambda_max / (2 sigma),
    d lambda_i = v_i^T d(Gram) v_i (= u^T dX v for the top singular pair),
    from the Jacobi eigenvectors v_i of the Gram matrix, in place of
    differentiating the sweeps. Where the largest eigenvalue is repeated, the
    tied d lambda_i are averaged (as `jnp.max` splits a tie; a subgradient of
    the convex norm, as `jnp.linalg.norm(X, 2)` gives); at X = 0 it is 0, never NaN.
    Where X has a NaN, value and derivative are NaN.
    """
    return spectral_norm_plain(X, sweeps)


@spectral_norm_closed_form.defjvp
def _spectral_norm_jvp(sweeps, primals, tangents):
    (X,), (dX,) = primals, tangents
    w, V = symmetric_eigen(gram(X), sweeps)
    top = jnp.max(w)
    sigma = _norm_from_top(top)
    tall = X.shape[-1] <= X.shape[-2]
    # d lambda_i = 2 (X v_i) . (dX v_i) (tall), 2 (X^T v_i) . (dX^T v_i) (wide).
    image, d_image = (X @ V, dX @ V) if tall else (X.T @ V, dX.T @ V)
    d_eigen = 2.0 * jnp.sum(image * d_image, axis=0)
    tied = (w == top).astype(X.dtype)
    d_top = jnp.sum(tied * d_eigen) / jnp.sum(tied)
    positive = top > 0
    return sigma, jnp.where(positive, d_top / (2.0 * jnp.where(positive, sigma, 1.0)),
                            _zero_unless_nan(top))


def pinv_rtol(m: int, n: int, dtype) -> float:
    """The singular-value cutoff of `jnp.linalg.pinv` (relative to the largest):
    10 max(m, n) eps."""
    return 10.0 * max(m, n) * float(jnp.finfo(dtype).eps)


# One-sided Jacobi sweeps of `pseudo_inverse` (3 x n: 4 reached 1e-15 on random
# and graded matrices; one more for margin).
PSEUDO_INVERSE_SWEEPS = 5


@jax.custom_jvp
def pseudo_inverse(M):
    """Moore-Penrose pseudo-inverse M+ (n, m) of a small m x n M with m <= n
    (the margins' 3 x nq finger Jacobians, (26)), by one-sided Jacobi.

    Plane rotations of M's rows (Hestenes) make them orthogonal: W M = A with
    W orthogonal and the rows a_i of A orthogonal, so that M = W^T A,
    sigma_i = |a_i| and M+ = sum_i a_i w_i^T / sigma_i^2 over the sigma_i above
    `pinv_rtol` sigma_max, as `jnp.linalg.pinv` cuts them. The rotations act on
    whole rows, so that vmap makes this elementwise work on the batch, in
    place of a batched library SVD; no Gram matrix is formed, so small singular
    values keep their precision. `PSEUDO_INVERSE_SWEEPS` reach float64 (tested
    against numpy, also for rank-deficient and zero M). The derivative is that
    of a pseudo-inverse of constant rank (Golub and Pereyra 1973), as the
    library's.
    """
    m, n = M.shape
    if m > n:
        raise ValueError(f"pseudo_inverse: expected rows <= columns, got shape {M.shape}")

    def sweep(_, rows):
        A, W = [rows[0][i] for i in range(m)], [rows[1][i] for i in range(m)]
        for p in range(m - 1):
            for q in range(p + 1, m):
                c, s = jacobi_rotation(A[p] @ A[q], A[p] @ A[p], A[q] @ A[q])
                A[p], A[q] = c * A[p] - s * A[q], s * A[p] + c * A[q]
                W[p], W[q] = c * W[p] - s * W[q], s * W[p] + c * W[q]
        return jnp.stack(A), jnp.stack(W)

    A, W = jax.lax.fori_loop(0, PSEUDO_INVERSE_SWEEPS, sweep, (M, jnp.eye(m, dtype=M.dtype)))
    sigma_sq = jnp.sum(A * A, axis=1)
    cutoff = pinv_rtol(m, n, M.dtype) ** 2 * jnp.max(sigma_sq)
    kept = sigma_sq > cutoff
    inverse_sq = jnp.where(kept, 1.0 / jnp.where(kept, sigma_sq, 1.0), 0.0)
    return A.T @ (inverse_sq[:, None] * W)


@pseudo_inverse.defjvp
def _pseudo_inverse_jvp(primals, tangents):
    (M,), (dM,) = primals, tangents
    P = pseudo_inverse(M)  # n x m
    # dP = -P dM P + P P^T dM^T (I - M P) + (I - P M) dM^T P^T P
    row_part = (P @ P.T) @ dM.T
    column_part = dM.T @ (P.T @ P)
    dP = -P @ (dM @ P) + row_part - row_part @ (M @ P) + column_part - P @ (M @ column_part)
    return P, dP


def householder_qr(A):
    """Full QR of a small m x n A (m >= n) by Householder reflections.

    Returns Q (m, m) orthogonal and R (n, n) upper triangular with
    A = Q[:, :n] R; the last m - n columns of Q span the orthogonal complement
    of A's columns. Each reflection H = I - beta v v^T takes the column below
    the diagonal to alpha e_1 with alpha = -sgn(x_1) ||x|| (no cancellation,
    sgn(0) = 1); a zero column gives beta = 0 (H = I). The loop over the n
    reflections is unrolled, each a rank-1 update of a static block, so vmap
    makes the factorisation a chain of elementwise operations on the batch
    (no library call); a graph in whole rows, not scalars, compiles fast.
    """
    m, n = A.shape
    if m < n:
        raise ValueError(f"householder_qr: expected rows >= columns, got shape {A.shape}")
    reflectors = []
    for k in range(n):
        x = A[k:, k]
        norm_sq = jnp.sum(x * x)
        nonzero = norm_sq > 0
        norm = jnp.sqrt(jnp.where(nonzero, norm_sq, 1.0))
        alpha = jnp.where(nonzero, -jnp.where(x[0] >= 0, 1.0, -1.0) * norm, 0.0)
        v = x.at[0].add(-alpha)
        beta = jnp.where(nonzero, 2.0 / jnp.where(nonzero, jnp.sum(v * v), 1.0), 0.0)
        reflectors.append((v, beta))
        block = A[k:, k:]
        A = A.at[k:, k:].set(block - beta * v[:, None] * jnp.sum(v[:, None] * block, axis=0))
    # Q = H_1 ... H_n I, applied from the last reflection back (rows and columns
    # below k of the partial product are those of I).
    Q = jnp.eye(m, dtype=A.dtype)
    for k in reversed(range(n)):
        v, beta = reflectors[k]
        block = Q[k:, k:]
        Q = Q.at[k:, k:].set(block - beta * v[:, None] * jnp.sum(v[:, None] * block, axis=0))
    return Q, jnp.triu(A[:n])


def upper_triangular_solve(R, rhs):
    """Solve R X = rhs for an upper triangular n x n R and rhs (n, k), unrolled
    back substitution."""
    n = R.shape[0]
    X = [None] * n
    for i in reversed(range(n)):
        acc = rhs[i]
        for k in range(i + 1, n):
            acc = acc - R[i, k] * X[k]
        X[i] = acc / R[i, i]
    return jnp.stack(X)


def spectral_norm_bound(X, squarings=8):
    """An upper bound on the largest singular value of a small matrix X, tight
    to a factor n^(1 / 2^(squarings + 1)) (n: the smaller dimension; 1.0035 for
    n = 6 and 8 squarings), by repeated squaring of the Gram matrix S:
    lambda_max(S)^(2^k) <= trace(S^(2^k)) <= n lambda_max(S)^(2^k).

    Each square is taken of S / trace(S), so nothing overflows, and no start
    vector can miss the top eigenvector (as power iteration's can). For
    decisions (a rank test), not for values that need full precision: there
    `spectral_norm` is exact. NaN where X has a NaN.
    """
    gram = X.T @ X if X.shape[-1] <= X.shape[-2] else X @ X.T
    k = squarings
    log_lambda = jnp.zeros((), X.dtype)
    for i in range(k):
        trace = jnp.trace(gram)
        trace = jnp.where(trace > 0, trace, 1.0)
        log_lambda = log_lambda + jnp.log(trace) / 2.0 ** i  # the scale taken out, per power
        gram = gram / trace
        gram = gram @ gram
    top = jnp.trace(gram)
    log_lambda = log_lambda + jnp.log(jnp.where(top > 0, top, 1.0)) / 2.0 ** k
    return jnp.where(top > 0, jnp.exp(0.5 * log_lambda), _zero_unless_nan(top))
