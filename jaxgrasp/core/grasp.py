"""Grasp matrix G of (4), its pseudo-inverse G+, and the null-space basis E of (7).

Contact wrenches are stacked contact after contact, w_c = col[w_cij], each in
object-frame components: [f] (FPC) or [f; phi] (soft, phi the moment about n).
G_ij = [I; [p x]] (FPC) or [[I, 0], [[p x], n]] (soft), so G w_c is the total
wrench [force; moment about the object frame origin] the fingers apply.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np

from jaxgrasp.core import dense
from jaxgrasp.core.types import Array, ContactModel, pytree_dataclass

# G counts as rank-deficient when sigma_min / sigma_max is below this.
RANK_RTOL = 1e-9


def skew(v):
    """[v x], the matrix of the cross product v x (.)."""
    x, y, z = v[0], v[1], v[2]
    zero = jnp.zeros_like(x)
    return jnp.array([[zero, -z, y], [z, zero, -x], [-y, x, zero]])


def contact_grasp_block(position, normal, model: ContactModel):
    """G_ij (6, r) for one contact."""
    top = jnp.eye(3)
    bottom = skew(position)
    if model is ContactModel.SOFT:
        top = jnp.concatenate([top, jnp.zeros((3, 1))], axis=1)
        bottom = jnp.concatenate([bottom, normal[:, None]], axis=1)
    return jnp.concatenate([top, bottom], axis=0)


def grasp_matrix_numpy(position, normal, model: ContactModel) -> np.ndarray:
    """`grasp_matrix` on the host (numpy), for checks of input data."""
    position, normal = np.asarray(position, float), np.asarray(normal, float)
    nc, r = position.shape[0], model.wrench_dim
    G = np.zeros((6, nc, r))
    G[:3, :, :3] = np.eye(3)[:, None, :]
    x, y, z = position.T
    zero = np.zeros_like(x)
    G[3:, :, :3] = np.transpose([[zero, -z, y], [z, zero, -x], [-y, x, zero]], (0, 2, 1))
    if r == 4:
        G[3:, :, 3] = normal.T
    return G.reshape(6, -1)


def grasp_matrix(position, normal, model: ContactModel):
    """G = row[G_ij] (6, nc r) from positions (nc, 3) and normals (nc, 3)."""
    block = functools.partial(contact_grasp_block, model=model)
    blocks = jax.vmap(block)(position, normal)  # (nc, 6, r)
    return jnp.transpose(blocks, (1, 0, 2)).reshape(6, -1)


@pytree_dataclass
class GraspFactors:
    """G+, E and the rank flag of one G, from one factorisation (`factor`)."""

    pinv: Array  # (nc r, 6) G+ = G^T (G G^T)^-1 (G of full row rank)
    null_basis: Array  # (nc r, nc r - 6) E: G E = 0, E^T E = I
    full_rank: Array  # () sigma_min(G) > RANK_RTOL sigma_max(G)


def factor(G) -> GraspFactors:
    """G+ and E of (7) from one Householder QR of G^T (`dense.householder_qr`).

    G^T = Q [R; 0] with Q = [Q1 Q2]: E = Q2 spans null(G) and G+ = Q1 R^-T is
    the Moore-Penrose pseudo-inverse of a G of full row rank. The singular
    values of G are those of R: the rank flag compares sigma_max(R) with
    sigma_min(R) = 1 / sigma_max(R^-1) (`dense.spectral_norm_bound`: each
    within 0.35 %, so the ratio within 0.7 %, also for an ill-conditioned R).
    For a rank-deficient G (flagged; such a grasp is invalid input) the
    diagonal of R is floored, so that G+ is large but finite.

    Derivatives (custom JVP): dE = -G+ dG E (E moves with null(G) and does
    not rotate within it, E^T dE = 0; rho* depends on E only through its
    span, so any smooth basis gives the same gradient), and for full row rank
    dG+ = E E^T dG^T G+^T G+ - G+ dG G+. The rank flag has no derivative.
    """
    pinv, E, full_rank = _factor(G)
    return GraspFactors(pinv=pinv, null_basis=E, full_rank=full_rank)


@jax.custom_jvp
def _factor(G):
    rows = G.shape[0]
    Q, R = dense.householder_qr(G.T)
    diag = jnp.diagonal(R)
    scale = jnp.max(jnp.abs(diag))
    floor = jnp.finfo(G.dtype).eps * jnp.where(scale > 0, scale, 1.0)
    safe = jnp.where(jnp.abs(diag) > floor, diag, jnp.where(diag >= 0, floor, -floor))
    R = R - jnp.diag(diag) + jnp.diag(safe)
    inverse = dense.upper_triangular_solve(R, jnp.eye(rows, dtype=G.dtype))  # R^-1
    pinv = Q[:, :rows] @ inverse.T  # G = R^T Q1^T, so G+ = Q1 R^-T
    # sigma_max(R) and 1 / sigma_min(R) = sigma_max(R^-1), each to 0.35 %.
    sigma_max, inverse_norm = jax.vmap(dense.spectral_norm_bound)(jnp.stack([R, inverse]))
    # sigma_min / sigma_max > RANK_RTOL, with sigma_min = 1 / ||R^-1||.
    full_rank = jnp.all(jnp.abs(diag) > floor) & (inverse_norm * sigma_max * RANK_RTOL < 1.0)
    return pinv, Q[:, rows:], full_rank


@_factor.defjvp
def _factor_jvp(primals, tangents):
    (G,), (dG,) = primals, tangents
    pinv, E, full_rank = _factor(G)
    dE = -pinv @ (dG @ E)
    dpinv = E @ (E.T @ (dG.T @ (pinv.T @ pinv))) - pinv @ (dG @ pinv)
    return (pinv, E, full_rank), (dpinv, dE, np.zeros((), jax.dtypes.float0))


def block_diagonal(rows):
    """Place per-contact rows (nc, R, r) into stacked-wrench rows (nc, R, nc r)."""
    nc, _, r = rows.shape
    placed = jnp.einsum("cfr,cd->cfdr", rows, jnp.eye(nc, dtype=rows.dtype))
    return placed.reshape(nc, rows.shape[1], nc * r)
