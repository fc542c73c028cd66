"""Linearised friction cones (5) and the equivalent friction coefficients (19).

Rows are returned as vectors `a` with `a . w >= 0` inside the cone, where w is
one contact wrench in object-frame components ([f] for FPC, [f; phi] soft).
Every row is scaled so that a . [n; 0] = 1, which keeps the shifted rows of
(20) readable: a . w - Delta_w_max (n_mu^T w_c) >= 0.

Pyramid (FPC): m edges at t1 rotated by 2 pi k / m toward t2, on the circular
cone |f_t| <= mu f_n (inscribed, so conservative). Its facets lie midway
between edges, at directions d_k (angle (2k + 1) pi / m) and distance
mu cos(pi / m) f_n from the axis: row a_k = n - d_k / (mu cos(pi/m)).

Soft finger, linear model |f_t| / mu_s + |phi| / mu_m <= f_n, linearised with
the same polygon: (d_k . f_t) / (mu_s cos(pi/m)) + s phi / mu_m <= f_n for
s = +-1 (2m rows). mu_m is a length [m].
"""

import jax.numpy as jnp


def facet_directions(t1, t2, facets: int, count=None):
    """Unit tangential directions d_k (m, 3) normal to the pyramid's facets.

    count: the pyramid's number of facets where it is traced data (a grasp
    family, `types.Switches.facets`); then `facets` rows are returned, and
    those from `count` on are padding, which the LP switches off."""
    count = facets if count is None else count
    angles = (2.0 * jnp.arange(facets) + 1.0) * jnp.pi / count
    return jnp.cos(angles)[:, None] * t1 + jnp.sin(angles)[:, None] * t2


def edge_directions(normal, t1, t2, mu, facets: int):
    """Edges n + mu (cos a_k t1 + sin a_k t2), a_k = 2 pi k / m (m, 3)."""
    angles = 2.0 * jnp.arange(facets) * jnp.pi / facets
    tangential = jnp.cos(angles)[:, None] * t1 + jnp.sin(angles)[:, None] * t2
    return normal + mu * tangential


def fpc_cone_rows(normal, t1, t2, mu, facets: int, count=None):
    """H-representation of the inscribed m-sided pyramid: (m, 3), a . f >= 0
    (count: `facet_directions`)."""
    d = facet_directions(t1, t2, facets, count)
    return normal - d / (mu * jnp.cos(jnp.pi / (facets if count is None else count)))


def soft_cone_rows(normal, t1, t2, mu, mu_m, facets: int, count=None):
    """Soft finger linear model: (2m, 4) rows [n - d_k/(mu cos(pi/m)), -s/mu_m].

    Rows 0..m-1 have s = +1, rows m..2m-1 have s = -1 (count: `facet_directions`).
    """
    force_rows = fpc_cone_rows(normal, t1, t2, mu, facets, count)
    force_rows = jnp.concatenate([force_rows, force_rows], axis=0)
    signs = jnp.concatenate([jnp.ones(facets), -jnp.ones(facets)])
    return jnp.concatenate([force_rows, (-signs / mu_m)[:, None]], axis=1)


def equivalent_friction(mu_s, mu_m, theta_max):
    """(19): mu_eq = tan(atan mu_s - theta_max), mu_m,eq = cos(theta_max) mu_m.

    mu_eq <= 0 means no internal force is robust to that normal uncertainty:
    the half-angle atan mu_s - theta_max is not positive. theta_max (9) goes up
    to pi, so the angle can fall below -pi/2, where the tangent wraps round to
    positive values; mu_eq is 0 there, so the test mu_eq > 0 is that of the
    angle for every theta_max.
    """
    angle = jnp.arctan(mu_s) - theta_max
    mu_eq = jnp.where(angle > -0.5 * jnp.pi, jnp.tan(angle), 0.0)
    return mu_eq, jnp.cos(theta_max) * mu_m
