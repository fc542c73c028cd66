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


def load_vertices(load, gravity, cm_deviation, xp=jnp):
    """(9, 6): the zero wrench and [f; r x f] at the 8 CM-box corners, f = load * g/|g|.

    Duplicates (a zero half-width, or a corner offset along g) are kept so the
    shape is static; `unique_vertices` removes them. xp: the array module, jnp
    (traceable: vmap over loads and boxes) or np (concrete settings: a few
    microseconds where jnp's eager dispatch takes milliseconds).
    """
    g = xp.asarray(gravity, dtype=float)
    force = load * g / xp.linalg.norm(g)
    corners = xp.asarray(CORNERS) * xp.asarray(cm_deviation, dtype=float)
    moments = xp.cross(corners, force)
    loaded = xp.concatenate([xp.broadcast_to(force, moments.shape), moments], axis=1)
    return xp.concatenate([xp.zeros((1, 6)), loaded], axis=0)


def unique_vertices(vertices, atol=1e-12):
    """The distinct rows of a (nv, 6) vertex array, first occurrences in order."""
    vertices = np.asarray(vertices, dtype=float)
    keep = []
    for v in vertices:
        if not any(np.allclose(v, k, rtol=0.0, atol=atol) for k in keep):
            keep.append(v)
    return np.array(keep)

