"""Classical grasp quality metrics: the baselines a score of (29) is compared with.

Every metric reads the contacts only (positions, inward unit normals, friction):
no joint, torque limit or external wrench. Wrenches are [f; tau / L], forces
in N and torques about the object frame's origin divided by a length L
(`torque_length`, default the largest contact distance from the origin), so
that both halves are in N and the metrics do not depend on the length unit.

- `contact_wrenches`: the primitive wrenches of the linearised friction cones
  at a unit normal force: the pyramid's m edges n + mu (cos a_k t1 + sin a_k
  t2) (`friction.edge_directions`, the same cone as the LPs (29) and (6)),
  and for the soft finger also the pure normal force with a torsion of
  +-mu_m about the normal (the vertices of |f_t| / mu + |phi| / mu_m <= f_n).
- Ferrari-Canny epsilon: the radius of the largest origin-centred ball in the
  grasp wrench space, the hull of the union of the primitive wrenches (L1:
  the contact normal forces sum to at most 1) or the Minkowski sum of each
  contact's hull of its primitive wrenches and 0 (L-infinity: each contact's
  normal force is at most 1); 0 where the origin
  is not inside (no force closure). Exact from the hull's facets by Qhull
  (`epsilon_hull`, scipy, one grasp on the CPU: the reference), and batched
  in JAX (`epsilon`): epsilon is the minimum over unit directions u of the
  support function h(u) = max_{w in GWS} u . w; from sampled directions and
  projected gradient steps on a smoothed maximum, an LP per direction (the
  polar polytope's vertex furthest along it) gives an exact facet and its
  distance, and the smallest distance found is returned: an upper bound on
  epsilon, equal to Qhull's on the tests' random grasps.
- `wrench_space_volume`: the L1 hull's 6-volume (Qhull).
- `min_singular_value`: the smallest singular value of G (its torque rows
  divided by L), the simplest baseline.
- `robust_epsilon`: Dex-Net-style robust epsilon: epsilon averaged over
  Monte-Carlo draws of the contact positions (up to P_max from the plan, along
  the surface tangents), the centre of mass (the torque reference point, in a
  box) and the friction coefficient (a range).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from jaxgrasp.core import friction
from jaxgrasp.core.frames import default_tangent, second_tangent
from jaxgrasp.core.grasp import grasp_matrix, skew
from jaxgrasp.core.types import LP, ContactModel
from jaxgrasp.lp import IPM, LPStatus

VARIANTS = ("l1", "linf")


def default_torque_length(position):
    """L: the largest distance of a contact from the origin (positions (nc, 3))."""
    return jnp.max(jnp.linalg.norm(position, axis=-1))


def contact_wrenches(position, normal, mu, facets: int = 8, model=ContactModel.FPC,
                     mu_m=None, torque_length=None, tangent=None):
    """Primitive wrenches (nc, g, 6) at unit normal force (module docstring).

    position, normal: (nc, 3), normals pointing into the object; mu: friction
    coefficient (a number or (nc,)); facets: the pyramid's edges m; model:
    FPC (g = m) or SOFT (g = m + 2, with mu_m [m], the torsional coefficient);
    torque_length: L (default `default_torque_length`); tangent: (nc, 3) the
    contacts' first tangents t1, which orient the pyramid as in the LPs
    (default `frames.default_tangent`)."""
    position, normal = jnp.asarray(position), jnp.asarray(normal)
    nc = position.shape[0]
    mu = jnp.broadcast_to(jnp.asarray(mu, position.dtype), (nc,))
    length = default_torque_length(position) if torque_length is None else torque_length

    tangents = jax.vmap(default_tangent)(normal) if tangent is None else jnp.asarray(tangent)

    def one(p, n, mu_i, t1):
        t2 = second_tangent(n, t1)
        forces = friction.edge_directions(n, t1, t2, mu_i, facets)  # (m, 3)
        torques = forces @ skew(p).T
        if model is ContactModel.SOFT:
            if mu_m is None:
                raise ValueError("contact_wrenches: the soft finger needs mu_m (torsion, m)")
            forces = jnp.concatenate([forces, jnp.stack([n, n])])
            torques = jnp.concatenate([torques, jnp.stack([jnp.cross(p, n) + mu_m * n,
                                                           jnp.cross(p, n) - mu_m * n])])
        return jnp.concatenate([forces, torques / length], axis=1)

    return jax.vmap(one)(position, normal, mu, tangents)


def _check_variant(variant: str):
    if variant not in VARIANTS:
        raise ValueError(f"variant: expected one of {VARIANTS}, got {variant!r}")


def wrench_space_points(wrenches, variant: str) -> np.ndarray:
    """The points whose hull is the grasp wrench space (host, numpy): the union
    of the primitive wrenches (l1), or every sum of one point per contact,
    each a primitive wrench or 0 (linf: (g + 1)^nc points)."""
    _check_variant(variant)
    W = np.asarray(wrenches, float)
    if variant == "l1":
        return W.reshape(-1, 6)
    W = np.concatenate([W, np.zeros((W.shape[0], 1, 6))], axis=1)  # a contact may push 0
    points = W[0]
    for contact in W[1:]:
        points = (points[:, None, :] + contact[None, :, :]).reshape(-1, 6)
    return points


def epsilon_hull(wrenches, variant: str = "l1") -> float:
    """Exact epsilon of one grasp by Qhull (scipy; the reference): the smallest
    facet distance when the origin is inside the hull; minus the origin's
    distance from the hull otherwise (0 on its boundary, or for a hull of
    lower dimension than 6)."""
    from scipy.optimize import nnls
    from scipy.spatial import ConvexHull, QhullError

    points = wrench_space_points(wrenches, variant)
    try:
        hull = ConvexHull(points)
    except QhullError:  # flat: no 6-D interior
        return 0.0
    offsets = -hull.equations[:, -1]  # n . x <= offset inside, |n| = 1
    if np.all(offsets > 0):
        return float(np.min(offsets))
    # Outside: the nearest hull point, min |P^T lam| over the simplex (a
    # nonnegative least-squares problem with sum(lam) = 1 as a heavy row).
    vertices = points[hull.vertices]
    weight = 1e3 * (1.0 + np.abs(vertices).max())
    A = np.vstack([vertices.T, weight * np.ones(len(vertices))])
    lam, _ = nnls(A, np.concatenate([np.zeros(6), [weight]]))
    return -float(np.linalg.norm(vertices.T @ (lam / lam.sum())))


def wrench_space_volume(wrenches, variant: str = "l1") -> float:
    """The 6-volume of the grasp wrench space's hull (Qhull; 0 when flat)."""
    from scipy.spatial import ConvexHull, QhullError

    try:
        return float(ConvexHull(wrench_space_points(wrenches, variant)).volume)
    except QhullError:
        return 0.0


def support(wrenches, u, variant: str = "l1"):
    """h(u) = max over the grasp wrench space of u . w (wrenches (nc, g, 6), u (6,))."""
    projections = wrenches @ u  # (nc, g)
    if variant == "l1":
        return jnp.max(projections)
    return jnp.sum(jnp.maximum(jnp.max(projections, axis=1), 0.0))  # each contact may push 0


@functools.lru_cache(maxsize=None)
def sphere_directions(count: int, seed: int = 0) -> np.ndarray:
    """`count` fixed unit directions in R^6 (normalised Gaussian draws, the
    +-coordinate axes first)."""
    axes = np.concatenate([np.eye(6), -np.eye(6)])
    draws = np.random.default_rng(seed).normal(size=(max(count - 12, 0), 6))
    points = np.concatenate([axes, draws / np.linalg.norm(draws, axis=1, keepdims=True)])
    return points[:count]


def _smooth_support(wrenches, u, variant, temperature):
    projections = wrenches @ u
    if variant == "l1":
        return temperature * jax.nn.logsumexp(projections.reshape(-1) / temperature)
    padded = jnp.concatenate([projections, jnp.zeros_like(projections[:, :1])], axis=1)
    return jnp.sum(temperature * jax.nn.logsumexp(padded / temperature, axis=1))


@functools.partial(jax.jit, static_argnames=("variant", "directions", "starts", "steps",
                                             "facet_starts"))
def epsilon(wrenches, variant: str = "l1", directions: int = 2048, starts: int = 16,
            steps: int = 200, facet_starts: int = 48):
    """Epsilon of one grasp in JAX (jit/vmap-able; module docstring): h over
    `directions` sampled unit directions; from the `starts` best ones `steps`
    projected gradient steps on the sphere of a smoothed maximum whose
    temperature falls from 5 % to 1e-6 of the wrenches' scale; then the exact
    facet towards each refined direction and each of the `facet_starts` best
    sampled ones (`_facet_towards`). Returns (epsilon, the nearest facet's
    unit normal); epsilon 0 where any LP is unbounded (the origin not inside
    the hull); where no LP converged, the smallest support value found (an
    upper bound)."""
    _check_variant(variant)
    wrenches = jnp.asarray(wrenches)
    dirs = jnp.asarray(sphere_directions(directions), wrenches.dtype)
    h = jax.vmap(lambda u: support(wrenches, u, variant))(dirs)
    start = dirs[jnp.argsort(h)[:starts]]
    scale = jnp.max(jnp.abs(wrenches)) * (1.0 if variant == "l1" else wrenches.shape[0])
    temperatures = scale * jnp.geomspace(5e-2, 1e-6, steps)
    rates = jnp.geomspace(0.2, 1e-3, steps)

    def refine(u):
        def step(u, schedule):
            temperature, rate = schedule
            g = jax.grad(_smooth_support, argnums=1)(wrenches, u, variant, temperature)
            g = g - (g @ u) * u  # tangent to the sphere
            u = u - rate * g / scale  # |g| is about the wrenches' scale
            return u / jnp.linalg.norm(u), None

        u, _ = jax.lax.scan(step, u, (temperatures, rates))
        return u

    refined = jax.vmap(refine)(start)
    order = jnp.argsort(h)
    towards = jnp.concatenate([refined, dirs[order[:facet_starts]]])
    facets, distances = jax.vmap(lambda u: _facet_towards(wrenches, u, variant))(towards)
    # One unbounded LP: the polar set is unbounded, the origin not inside.
    inside = ~jnp.any(distances == jnp.inf)
    best = jnp.argmin(jnp.where(jnp.isnan(distances), jnp.inf, distances))
    found = jnp.isfinite(distances[best])
    support_values = jax.vmap(lambda u: support(wrenches, u, variant))(towards)
    value = jnp.where(found, distances[best], jnp.min(support_values))
    direction = jnp.where(found, facets[best], towards[jnp.argmin(support_values)])
    return jnp.where(inside, value, 0.0), direction


def _facet_towards(wrenches, u, variant):
    """The facet of the grasp wrench space hit in direction u, exactly: the
    vertex v of the polar polytope {v : h(v) <= 1} that maximises u . v, an
    LP (IPM, polished to the vertex), is a facet's normal over its distance
    (v / |v|^2 on the facet), so 1 / |v| is that facet's distance: an upper
    bound on epsilon, equal to it when u points to the nearest facet. Returns
    (unit normal, distance); distance inf where the LP has no optimum (the
    origin outside the hull: the polar set unbounded)."""
    nc, g, _ = wrenches.shape
    dtype = wrenches.dtype
    if variant == "l1":  # W v <= 1
        A, b, c = wrenches.reshape(-1, 6), jnp.ones(nc * g, dtype), -u
    else:  # w_ij . v <= t_i, 0 <= t_i, sum t_i <= 1: variables (v, t)
        pick = jnp.repeat(jnp.eye(nc, dtype=dtype), g, axis=0)
        A = jnp.concatenate([jnp.concatenate([wrenches.reshape(-1, 6), -pick], axis=1),
                             jnp.concatenate([jnp.zeros((nc, 6), dtype),
                                              -jnp.eye(nc, dtype=dtype)], axis=1),
                             jnp.concatenate([jnp.zeros((1, 6), dtype),
                                              jnp.ones((1, nc), dtype)], axis=1)])
        b = jnp.concatenate([jnp.zeros(nc * g + nc, dtype), jnp.ones(1, dtype)])
        c = jnp.concatenate([-u, jnp.zeros(nc, dtype)])
    out = IPM().solve_lane(LP(c=c, A=A, b=b))
    v = out.x[:6]
    norm = jnp.linalg.norm(v)
    ok = (out.status == int(LPStatus.OPTIMAL)) & (norm > 0)
    unbounded = out.status == int(LPStatus.DUAL_INFEASIBLE)
    distance = jnp.where(ok, 1.0 / jnp.where(ok, norm, 1.0), jnp.where(unbounded, jnp.inf, jnp.nan))
    return v / jnp.where(ok, norm, 1.0), distance


def min_singular_value(G, torque_length=1.0):
    """The smallest singular value of the grasp matrix G (6, nc r), its
    torque rows divided by torque_length (L of the module docstring, so that
    it does not depend on the length unit; 1: G as it is)."""
    scale = jnp.concatenate([jnp.ones(3, G.dtype), jnp.full(3, 1.0, G.dtype) / torque_length])
    return jnp.linalg.svd(G * scale[:, None], compute_uv=False)[..., -1]


def robust_epsilon(key, position, normal, mu, *, p_max: float, cm_box=(0.0, 0.0, 0.0),
                   mu_range: float = 0.0, samples: int = 64, facets: int = 8,
                   model=ContactModel.FPC, mu_m=None, variant: str = "l1",
                   directions: int = 1024, tangent=None):
    """Dex-Net-style robust epsilon of one grasp: the mean (and the 5 %
    quantile) of `epsilon` over `samples` draws, each contact moved by up to
    p_max along its tangent plane (uniform in the disc), the torque reference
    point (the centre of mass) uniform in the box +-cm_box/2, and mu scaled
    by a factor uniform in [1 - mu_range, 1 + mu_range]. Returns (mean, 5 %
    quantile, standard deviation) over the draws."""
    position, normal = jnp.asarray(position), jnp.asarray(normal)
    nc = position.shape[0]
    length = default_torque_length(position)
    t1 = jax.vmap(default_tangent)(normal) if tangent is None else tangent
    t2 = jax.vmap(second_tangent)(normal, t1)

    def draw(k):
        k_r, k_a, k_cm, k_mu = jax.random.split(k, 4)
        radius = p_max * jnp.sqrt(jax.random.uniform(k_r, (nc,)))
        angle = 2 * jnp.pi * jax.random.uniform(k_a, (nc,))
        moved = position + (radius * jnp.cos(angle))[:, None] * t1 + (
            radius * jnp.sin(angle))[:, None] * t2
        cm = (jax.random.uniform(k_cm, (3,)) - 0.5) * jnp.asarray(cm_box, position.dtype)
        scale = 1.0 + mu_range * (2 * jax.random.uniform(k_mu, ()) - 1.0)
        W = contact_wrenches(moved - cm, normal, mu * scale, facets, model, mu_m, length, t1)
        return epsilon(W, variant, directions)[0]

    values = jax.lax.map(draw, jax.random.split(key, samples), batch_size=min(samples, 64))
    return jnp.mean(values), jnp.quantile(values, 0.05), jnp.std(values)


# The metrics `grasp_metrics` computes, by the names records carry.
METRICS = ("epsilon_l1", "epsilon_linf", "robust_epsilon", "wrench_space_volume",
           "min_singular_value")


def grasp_metrics(position, normal, mu, names=METRICS, *, model=ContactModel.FPC, mu_m=None,
                  facets: int = 8, p_max=0.0, cm_box=(0.0, 0.0, 0.0), mu_range: float = 0.2,
                  samples: int = 32, seed: int = 0, directions: int = 1024,
                  tangent=None) -> dict:
    """Every metric in `names` for a batch of grasps: position, normal (B, nc,
    3) in the object frame (origin at the estimated centre of mass), tangent
    (B, nc, 3) their first tangents (default `frames.default_tangent`), mu
    (B,), mu_m (B,) for the soft finger; p_max (B,) or a number, the contact
    position bound the robust epsilon draws within; cm_box, mu_range: its CM
    box and friction range. Returns {name: (B,) numpy array}. epsilon and the
    robust epsilon are batched in JAX; the volume is Qhull's on the host."""
    unknown = sorted(set(names) - set(METRICS))
    if unknown:
        raise ValueError(f"metrics: expected names among {', '.join(METRICS)}, got "
                         f"{', '.join(unknown)}")
    position, normal = jnp.asarray(position), jnp.asarray(normal)
    batch = position.shape[0]
    mu = jnp.broadcast_to(jnp.asarray(mu, position.dtype), (batch,))
    if model is ContactModel.SOFT and mu_m is None:
        raise ValueError("grasp_metrics: the soft finger needs mu_m (torsion, m)")
    mu_m = (jnp.zeros(batch, position.dtype) if mu_m is None
            else jnp.broadcast_to(jnp.asarray(mu_m, position.dtype), (batch,)))
    tangent = (jax.vmap(jax.vmap(default_tangent))(normal) if tangent is None
               else jnp.asarray(tangent))
    wrench = jax.vmap(lambda p, n, f, t, t1: contact_wrenches(p, n, f, facets, model, t,
                                                              tangent=t1))
    W = wrench(position, normal, mu, mu_m, tangent)
    out = {}
    for variant in VARIANTS:
        if f"epsilon_{variant}" in names:
            out[f"epsilon_{variant}"] = np.asarray(
                jax.vmap(lambda w, v=variant: epsilon(w, v)[0])(W))
    if "robust_epsilon" in names:
        keys = jax.random.split(jax.random.PRNGKey(seed), batch)
        p_max = jnp.broadcast_to(jnp.asarray(p_max, position.dtype), (batch,))
        robust = jax.vmap(lambda k, p, n, f, t, r, t1: robust_epsilon(
            k, p, n, f, p_max=r, cm_box=cm_box, mu_range=mu_range, samples=samples,
            facets=facets, model=model, mu_m=t, directions=directions, tangent=t1)[0])
        out["robust_epsilon"] = np.asarray(robust(keys, position, normal, mu, mu_m, p_max,
                                                  tangent))
    if "wrench_space_volume" in names:
        out["wrench_space_volume"] = np.array([wrench_space_volume(w) for w in np.asarray(W)])
    if "min_singular_value" in names:
        G = jax.vmap(lambda p, n: grasp_matrix(p, n, model))(position, normal)
        lengths = jax.vmap(default_torque_length)(position)
        out["min_singular_value"] = np.asarray(jax.vmap(min_singular_value)(G, lengths))
    return out
