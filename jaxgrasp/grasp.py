"""Grasp matrix G of (4), its pseudo-inverse G+, and the null-space basis E of (7).

Contact wrenches are stacked contact after contact, w_c = col[w_cij], each in
object-frame components: [f] (FPC) or [f; phi] (soft, phi the moment about n).
G_ij = [I; [p x]] (FPC) or [[I, 0], [[p x], n]] (soft), so G w_c is the total
wrench [force; moment about the object frame origin] the fingers apply.
"""

import functools

import jax
import jax.numpy as jnp

from .types import ContactModel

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


def grasp_matrix(position, normal, model: ContactModel):
    """G = row[G_ij] (6, nc r) from positions (nc, 3) and normals (nc, 3)."""
    block = functools.partial(contact_grasp_block, model=model)
    blocks = jax.vmap(block)(position, normal)  # (nc, 6, r)
    return jnp.transpose(blocks, (1, 0, 2)).reshape(6, -1)


def null_space(G):
    """Orthonormal basis E (nc r, nc r - 6) of null(G), with G E = 0, E^T E = I.

    Also returns whether G has full row rank 6 (else the contact set cannot
    balance every external wrench and is reported as invalid input).
    """
    s = jnp.linalg.svd(jax.lax.stop_gradient(G), compute_uv=False)
    return null_basis(G), s[-1] > RANK_RTOL * s[0]


@jax.custom_jvp
def null_basis(G):
    """E from the SVD of G. Its derivative is dE = -G+ dG E: the basis moves
    with null(G) and does not rotate within it (E^T dE = 0), which keeps
    G E = 0 and E^T E = I to first order. (Any smooth basis gives the same
    rho*, which depends on E only through its span.)"""
    _, _, vt = jnp.linalg.svd(G, full_matrices=True)
    return vt[G.shape[0]:].T


@null_basis.defjvp
def _null_basis_jvp(primals, tangents):
    (G,), (dG,) = primals, tangents
    E = null_basis(G)
    return E, -jnp.linalg.pinv(G) @ (dG @ E)


def pseudo_inverse(G):
    """Moore-Penrose pseudo-inverse G+ (nc r, 6)."""
    return jnp.linalg.pinv(G)


def block_diagonal(rows):
    """Place per-contact rows (nc, R, r) into stacked-wrench rows (nc, R, nc r)."""
    nc, _, r = rows.shape
    placed = jnp.einsum("cfr,cd->cfdr", rows, jnp.eye(nc, dtype=rows.dtype))
    return placed.reshape(nc, rows.shape[1], nc * r)
