"""Required external wrench sets (REWS) of (3): the vertices w_vl = [f; m].

A load W along a gravity direction g, with the CM anywhere in the box
|r_i| <= cm_deviation_i around the estimated CM (the object-frame origin),
gives the external wrenches [W g; r x W g]. The REWS is the convex hull of the
zero wrench and those of the 8 box corners (Sec. V-A uses the 5 distinct ones
for g = -y: the zero wrench and W[0, -1, 0, +-P_CM, 0, +-P_CM]).
"""

import itertools

import jax.numpy as jnp
import numpy as np

CORNERS = np.array(list(itertools.product((1.0, -1.0), repeat=3)))  # (8, 3)


def load_vertices(load, gravity, cm_deviation):
    """(9, 6): the zero wrench and [f; r x f] at the 8 CM-box corners, f = load * g/|g|.

    Duplicates (a zero half-width, or a corner offset along g) are kept so the
    shape is static; `unique_vertices` removes them.
    """
    g = jnp.asarray(gravity)
    force = load * g / jnp.linalg.norm(g)
    corners = jnp.asarray(CORNERS) * jnp.asarray(cm_deviation)
    moments = jnp.cross(corners, force)
    loaded = jnp.concatenate([jnp.broadcast_to(force, moments.shape), moments], axis=1)
    return jnp.concatenate([jnp.zeros((1, 6)), loaded], axis=0)


def unique_vertices(vertices, atol=1e-12):
    """The distinct rows of a (nv, 6) vertex array, first occurrences in order."""
    vertices = np.asarray(vertices, dtype=float)
    keep = []
    for v in vertices:
        if not any(np.allclose(v, k, rtol=0.0, atol=atol) for k in keep):
            keep.append(v)
    return np.array(keep)

