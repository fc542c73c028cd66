"""Active-set polish of an approximate LP solution (one lane, jit/vmap-able).

For min c.x s.t. A x <= b, l <= x <= u, the bounds are treated as extra rows
(none when lower and upper are None: x free, as in the grasp LP (29)).
A row is taken as active when its (row-normalised) dual exceeds a multiple
of its (row-normalised) slack (several multiples are tried). x is projected onto the active rows' equalities
(least-norm correction, which is the vertex when they determine x), and y is
the least-norm correction of the dual with A_S^T y_S = -c. The point is
accepted when it is primal feasible, dual feasible and has zero gap, each
within `tol` relative; then it is an exact optimal solution with exact duals.
"""

import jax.numpy as jnp

from jaxgrasp.core import dense
from jaxgrasp.core.types import filled_bounds, is_free


def _gram_pinv(M, rcond, fused=True):
    """(M^T M)^+ (n x n) by an eigendecomposition of the small Gram matrix.

    Cheaper than an SVD of the tall M; eigenvalues below rcond^2 max are cut.
    fused: the eigendecomposition is Jacobi's, unrolled (`dense.eigh`:
    elementwise work on a vmapped batch, where a library eigh is one batched
    call), up to `dense.JACOBI_MAX`; else, and above it, the library's.
    """
    w, V = dense.eigh(M.T @ M, fused)
    keep = w > (rcond**2) * jnp.max(w)
    w_inv = jnp.where(keep, 1.0 / jnp.where(keep, w, 1.0), 0.0)
    return (V * w_inv) @ V.T


# Thresholds on (normalised dual) / (normalised slack) that define the active
# set; each is tried and the first accepted point is kept. Near a strictly
# complementary point the ratio is huge on active rows and tiny elsewhere;
# degenerate near-active rows sit in between and need the stricter thresholds.
RATIOS = (1.0, 1e2, 1e4, 1e6)


def polish(lp, x, y, lower, upper, tol, ratios=RATIOS, fused=True):
    """(x, y, accepted) from an approximate primal-dual point (unscaled LP);
    lower, upper: bounds on x, or both None (free: no bound rows);
    fused: Jacobi's eigendecomposition (`_gram_pinv`)."""
    best = None
    for ratio in ratios:
        cand = polish_once(lp, x, y, lower, upper, tol, ratio, fused)
        if best is None:
            best = cand
        else:
            take = cand[2] & ~best[2]
            best = tuple(jnp.where(take, c, b) for c, b in zip(cand, best))
    return best


def polish_once(lp, x, y, lower, upper, tol, ratio, fused=True):
    """One polish attempt with active rows: dual > ratio * slack (normalised)."""
    A, b, c = lp.A, lp.b, lp.c
    m, n = A.shape
    dtype = A.dtype
    bounded = not is_free(lower, upper)  # static: else no bound rows
    if bounded:
        lower, upper = filled_bounds(lower, upper, (n,), dtype)
        eye = jnp.eye(n, dtype=dtype)
        has_lower, has_upper = jnp.isfinite(lower), jnp.isfinite(upper)
        A_ext = jnp.concatenate([A, -eye, eye])
        b_ext = jnp.concatenate([b, jnp.where(has_lower, -lower, 0.0),
                                 jnp.where(has_upper, upper, 0.0)])
        enabled = jnp.concatenate([jnp.ones(m, bool), has_lower, has_upper])
        lam = c + A.T @ y
        y_ext = jnp.concatenate([y, jnp.where(has_lower, jnp.maximum(lam, 0.0), 0.0),
                                 jnp.where(has_upper, jnp.maximum(-lam, 0.0), 0.0)])
    else:
        A_ext, b_ext, enabled, y_ext = A, b, jnp.ones(m, bool), y
    row_norm = jnp.linalg.norm(A_ext, axis=1)
    safe_norm = jnp.where(row_norm > 0, row_norm, 1.0)
    slack = (b_ext - A_ext @ x) / safe_norm
    active = enabled & (row_norm > 0) & (y_ext * safe_norm > ratio * slack)

    M = A_ext * active[:, None]
    rcond = 1e-7 if dtype == jnp.float64 else 1e-3
    gram_pinv = _gram_pinv(M, rcond, fused)
    residual = M @ x - b_ext * active
    x_p = x - gram_pinv @ (M.T @ residual)  # least-norm move onto the active rows
    y_s = y_ext * active
    dual_residual = c + M.T @ y_s
    y_p = y_s - M @ (gram_pinv @ dual_residual)  # least-norm fix of A_S^T y = -c

    scale_b = 1.0 + jnp.max(jnp.abs(b))
    scale_c = 1.0 + jnp.max(jnp.abs(c))
    primal_ok = jnp.max(A @ x_p - b) <= tol * scale_b
    if bounded:
        primal_ok = primal_ok & jnp.all(
            jnp.where(has_lower, x_p >= lower - tol * (1 + jnp.abs(lower)), True)) & jnp.all(
            jnp.where(has_upper, x_p <= upper + tol * (1 + jnp.abs(upper)), True))
    dual_ok = (jnp.min(y_p) >= -tol * (1.0 + jnp.max(jnp.abs(y_p))))
    y_p = jnp.maximum(y_p, 0.0)
    stationary = jnp.max(jnp.abs(c + A_ext.T @ y_p)) <= tol * scale_c
    pobj = c @ x_p
    gap_ok = jnp.abs(pobj + jnp.where(enabled, b_ext, 0.0) @ y_p) <= tol * (1.0 + jnp.abs(pobj))
    ok = primal_ok & dual_ok & stationary & gap_ok & jnp.all(jnp.isfinite(x_p))
    if bounded:
        x_p = jnp.clip(x_p, lower, upper)
    return x_p, y_p[:m], ok
