"""Contact frames: inward normal n, first tangent t1, second tangent t2 = n x t1.

The default t1 is normalize(n x up) with up = +y, or +x when n is (near) +-y
(docs/paper.md: with this choice one edge of the Table II friction pyramids points
along gravity, which is what the paper's conventional C3 force shows).
"""

import jax.numpy as jnp
import numpy as np

UP = np.array([0.0, 1.0, 0.0])
UP_FALLBACK = np.array([1.0, 0.0, 0.0])
# |n x up| below this counts as "n near +-y" (about 0.06 degrees).
PARALLEL_TOL = 1e-3


def default_tangent(normal, xp=jnp):
    """t1 = normalize(n x up), up = +y, or +x when n is near +-y. n: (3,).
    xp: jax.numpy, or numpy for host data (case files)."""
    cross_up = xp.cross(normal, UP)
    near_up = xp.linalg.norm(cross_up) < PARALLEL_TOL
    cross = xp.where(near_up, xp.cross(normal, UP_FALLBACK), cross_up)
    return cross / xp.linalg.norm(cross)


def second_tangent(normal, tangent):
    """t2 = n x t1, completing the right-handed frame (t1, t2, n)."""
    return jnp.cross(normal, tangent)
