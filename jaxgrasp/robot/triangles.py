"""Point-triangle geometry in JAX: distances to many triangles, the closest point on one.

Kernels for one query point, vmapped outside; the arrays are laid out xyz-first
so that the products are elementwise and XLA fuses them. Used by the mesh
queries (`objects`) and by the nearest-face grid's pre-computation and walk
(`mesh_grid`).
"""

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

Array = Any


def _dot(u, w):
    """Dot products over the leading (xyz) axis: elementwise, so XLA fuses them."""
    return u[0] * w[0] + u[1] * w[1] + u[2] * w[2]


def _cross(u, w):
    """Cross products over the leading (xyz) axis."""
    return jnp.stack([u[1] * w[2] - u[2] * w[1], u[2] * w[0] - u[0] * w[2],
                      u[0] * w[1] - u[1] * w[0]])


class TriangleParts(NamedTuple):
    """Triangles (F of them) seen from a point p; xyz-leading layouts, edge k
    from corner k to corner k+1:
      corners, edges (3, 3, F) [xyz, k, face]; normal (3, F) (b - a) x (c - a);
      inside (F,): p's projection onto the plane falls in the triangle;
      offset (F,): p - projection = offset * normal;
      t (3, F): parameter of the closest point on edge k (0 at corner k);
      edge_sq (3, F): squared distance from p to that point."""

    corners: Array
    edges: Array
    normal: Array
    inside: Array
    offset: Array
    t: Array
    edge_sq: Array


def parts(p, triangles) -> TriangleParts:
    """The quantities of `TriangleParts` for triangles (F, 3, 3) [face, corner, xyz]."""
    corners = jnp.transpose(triangles, (2, 1, 0))
    edges = jnp.roll(corners, -1, axis=1) - corners
    normal = _cross(edges[:, 0], -edges[:, 2])
    to_p = p[:, None, None] - corners
    inward = _cross(normal[:, None], edges)  # in-plane, into the triangle
    inside = jnp.all(_dot(to_p, inward) >= 0.0, axis=0)
    along, length_sq = _dot(to_p, edges), _dot(edges, edges)
    t = jnp.clip(along / length_sq, 0.0, 1.0)
    edge_sq = _dot(to_p, to_p) - 2.0 * t * along + t * t * length_sq
    offset = _dot(to_p[:, 0], normal) / _dot(normal, normal)
    return TriangleParts(corners, edges, normal, inside, offset, t, edge_sq)


def distances_sq(p, triangles):
    """Squared distances (F,) from p to each triangle (F, 3, 3)."""
    found = parts(p, triangles)
    plane_sq = found.offset ** 2 * _dot(found.normal, found.normal)
    return jnp.where(found.inside, plane_sq, jnp.min(found.edge_sq, axis=0))


def closest_on_triangle(p, triangle):
    """Closest point of one triangle (3, 3) to p, and the feature it lies on:
    0 interior, 1 + k edge k (corners k, k+1), 4 + k corner k."""
    found = jax.tree_util.tree_map(lambda x: x[..., 0], parts(p, triangle[None]))
    k = jnp.argmin(found.edge_sq)
    t = found.t[k]
    on_edge = found.corners[:, k] + t * found.edges[:, k]
    edge_feature = jnp.where(t == 0.0, 4 + k, jnp.where(t == 1.0, 4 + (k + 1) % 3, 1 + k))
    return (jnp.where(found.inside, p - found.offset * found.normal, on_edge),
            jnp.where(found.inside, 0, edge_feature))
