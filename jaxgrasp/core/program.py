"""Assembly of LP (29) (and the conventional (6)) in the inequality form min c.x, A x <= b.

Every constraint of (29) is a "wrench row": for the total contact wrench
w = w_c(l) = -G+ w_vl + E gamma of REWS vertex l (7),

    alpha . w + beta . |phi(w)| + rho_coef * rho <= 0,        beta >= 0,

where |phi| is the vector of soft-finger moment magnitudes that n_mu^T w_c of
(18) contains (beta = 0 for FPC and for the conventional LP). The rows are:

- friction (20): a . (w_c - Delta_w_max,c (n_mu^T w_c) [n_c; 0]) >= 0 for each
  row a of V_eq (mu_eq, mu_m,eq of (19)); conventional (6.2): a . w_c >= 0, V.
- normal force (29.5) / (6.3): n_c . f_c >= 0.
- torque (29.2) with (28) [sign fixed as in docs/paper.md]:
  +-tau_k(w) + Delta tau_k(w) <= rho tau_max,k; conventional: +-tau_k <= rho tau_max,k.

The |phi| terms are exact either by sign enumeration (beta . |phi| =
max over s in {+-1}^nc of (beta * s) . phi, so each row becomes 2^nc linear
rows) or by auxiliary variables u >= +-phi (the rows push u down to |phi|).

Collapse (docs/paper.md): substituting (7), a row reads (alpha E) gamma + rho_coef
rho <= -alpha . (-G+ w_vl), the same left side for every vertex l, so the n_rew
copies collapse into one row with right-hand side min over l. `build_program`
returns that collapsed LP (sign enumeration); `per_vertex_lp` builds the
uncollapsed reference forms used by the tests.
"""

import functools
import itertools

import jax
import jax.numpy as jnp
import numpy as np

from jaxgrasp.core import friction, grasp, margins as margins_lib
from jaxgrasp.core.types import (LP, Array, ContactModel, Formulation, GraspProblem,
                                 pytree_dataclass, static_field)


@pytree_dataclass
class WrenchRows:
    """Rows alpha . w + beta . |phi| + rho_coef rho <= 0 (see module docstring).

    alpha (R, nc r), beta (R, nc) or None when no row has |phi| terms,
    rho_coef (R,); the first num_plain rows have beta = 0; active (R,) bool
    or None (all): the rows a grasp family switches off (`types.Switches`),
    which `collapsed_lp` makes 0 <= b_pad so that they never bind.
    """

    alpha: Array
    beta: Array | None
    rho_coef: Array
    active: Array | None = None
    num_plain: int = static_field(default=0)


@pytree_dataclass
class GraspProgram:
    """LP (29) or (6) of one grasp with what is needed to read its solution.

    lp: collapsed LP over x = [gamma; rho]; null_basis E (nc r, nc r - 6);
    external_wrenches (nv, nc, r): -G+ w_vl per REWS vertex; valid: G has
    full rank, P° < 2 rad and the data are finite; friction_feasible: every
    mu_eq > 0 (19).
    """

    lp: LP
    null_basis: Array
    external_wrenches: Array
    margins: margins_lib.Margins
    valid: Array
    friction_feasible: Array
    num_rows: int = static_field(default=0)


def tangents(contacts):
    """(t1, t2) per contact (nc, 3) each: the given tangent, t2 = n x t1."""
    return contacts.tangent, jnp.cross(contacts.normal, contacts.tangent)


def cone_rows(problem: GraspProblem, mu, mu_m):
    """Per-contact linearised cone rows (nc, m or 2m, r) with a . w >= 0 inside
    (m = problem.facets; in a grasp family, rows k mod m >= `Switches.facets`
    are padding: `facet_active`)."""
    contacts = problem.contacts
    t1, t2 = tangents(contacts)
    shape = contacts.curvature.shape
    mu = jnp.broadcast_to(mu, shape)
    count = None if problem.switches is None else problem.switches.facets
    if problem.model is ContactModel.SOFT:
        rows = functools.partial(friction.soft_cone_rows, facets=problem.facets, count=count)
        return jax.vmap(rows)(contacts.normal, t1, t2, mu, jnp.broadcast_to(mu_m, shape))
    rows = functools.partial(friction.fpc_cone_rows, facets=problem.facets, count=count)
    return jax.vmap(rows)(contacts.normal, t1, t2, mu)


def facet_active(problem: GraspProblem, count):
    """(m or 2m,) bool: the cone rows of one contact (`cone_rows`) that are the
    grasp's own, for `count` facets of the problem's `facets` rows."""
    copies = 2 if problem.model is ContactModel.SOFT else 1
    return jnp.tile(jnp.arange(problem.facets) < count, copies)


def normal_directions(problem: GraspProblem):
    """[n_c; 0] (nc, r): the normal force direction in contact-wrench space."""
    normal = problem.contacts.normal
    if problem.model is ContactModel.SOFT:
        normal = jnp.concatenate([normal, jnp.zeros_like(normal[:, :1])], axis=1)
    return normal


def stacked_jacobian(contacts):
    """J^T as rows: (nq, nc r), so tau = stacked_jacobian @ w."""
    jac = contacts.jacobian  # (nc, r, nq)
    return jnp.transpose(jac, (2, 0, 1)).reshape(jac.shape[2], -1)


def nmu_linear(problem: GraspProblem, margins):
    """Linear part of n_mu^T w_c (18) as a vector on w (nc r,)."""
    return (margins.nmu_normal[:, None] * normal_directions(problem)).reshape(-1)


def uncertain_rows(problem: GraspProblem, margins) -> WrenchRows:
    """The rows of (29): friction (20), normal (29.5), torque (29.2) + (28)."""
    contacts = problem.contacts
    nc, nq = contacts.num_contacts, contacts.num_joints
    nbar = normal_directions(problem)
    nmu_lin = nmu_linear(problem, margins)
    soft = problem.model is ContactModel.SOFT
    switches = problem.switches

    mu = margins.mu_eq
    if switches is not None:  # (6) in the shape of (29): mu_s in the cones
        mu = jnp.where(switches.conventional, problem.mu_s, mu)
    V = cone_rows(problem, mu, margins.mu_m_eq)  # (nc, f, r)
    shift = margins.wrench_max[:, None] * jnp.einsum("cfr,cr->cf", V, nbar)  # (nc, f)
    friction_alpha = -grasp.block_diagonal(V) + shift[..., None] * nmu_lin
    friction_alpha = friction_alpha.reshape(-1, nc * nbar.shape[1])
    friction_beta = (shift[..., None] * margins.nmu_moment).reshape(-1, nc)

    normal_alpha = -grasp.block_diagonal(nbar[:, None, :])[:, 0, :]

    jac = stacked_jacobian(contacts)
    column_norm = margins_lib.column_norms(contacts)
    nmu_coef = jnp.einsum("ck,c->k", column_norm, margins.wrench_max)  # (nq,)
    normal_coef = jnp.sqrt(1.0 + margins.mu_max**2) * margins.jacobian_max  # (nc, nq)
    jacobian_term = jnp.einsum("ck,cr->kcr", normal_coef, nbar).reshape(nq, -1)
    bound_alpha = jacobian_term + nmu_coef[:, None] * nmu_lin
    torque_alpha = jnp.concatenate([jac + bound_alpha, -jac + bound_alpha])
    torque_beta = jnp.tile(nmu_coef[:, None] * margins.nmu_moment, (2, 1))
    tau_max = jnp.broadcast_to(problem.tau_max, (nq,))

    alpha = jnp.concatenate([normal_alpha, friction_alpha, torque_alpha])
    rho_coef = jnp.concatenate([jnp.zeros(nc + friction_alpha.shape[0]), -tau_max, -tau_max])
    beta = None
    if soft:
        beta = jnp.concatenate([jnp.zeros((nc, nc)), friction_beta, torque_beta])
    active = None
    if switches is not None:  # padding facets and joints: their rows never bind
        joints = jnp.asarray(switches.joints, bool)
        facets = jnp.tile(facet_active(problem, switches.facets), nc)
        active = jnp.concatenate([jnp.ones(nc, bool), facets, joints, joints])
    return WrenchRows(alpha=alpha, beta=beta, rho_coef=rho_coef, active=active, num_plain=nc)


def conventional_rows(problem: GraspProblem) -> WrenchRows:
    """The rows of (6) with objective rho: -V w <= 0, n^T f >= 0, |J^T w| <= rho tau_max."""
    contacts = problem.contacts
    nc, nq = contacts.num_contacts, contacts.num_joints
    mu_m = problem.mu_m if problem.model is ContactModel.SOFT else None
    V = cone_rows(problem, problem.mu_s, mu_m)
    friction_alpha = -grasp.block_diagonal(V).reshape(nc * V.shape[1], -1)
    normal_alpha = -grasp.block_diagonal(normal_directions(problem)[:, None, :])[:, 0, :]
    jac = stacked_jacobian(contacts)
    tau_max = jnp.broadcast_to(problem.tau_max, (nq,))
    alpha = jnp.concatenate([normal_alpha, friction_alpha, jac, -jac])
    rho_coef = jnp.concatenate([jnp.zeros(nc + friction_alpha.shape[0]), -tau_max, -tau_max])
    return WrenchRows(alpha=alpha, beta=None, rho_coef=rho_coef, num_plain=alpha.shape[0])


def moment_indices(problem: GraspProblem):
    """Indices of the phi components in the stacked wrench (nc,) (soft only)."""
    r = problem.model.wrench_dim
    return np.arange(problem.contacts.num_contacts) * r + 3


def sign_patterns(num_contacts: int):
    """All s in {+-1}^nc as a (2^nc, nc) array."""
    return np.array(list(itertools.product((1.0, -1.0), repeat=num_contacts)))


def enumerate_signs(problem: GraspProblem, rows: WrenchRows) -> WrenchRows:
    """Exact linear form of the |phi| terms: one copy of each row per sign pattern.

    The leading `num_plain` rows have beta = 0 and are kept once. In a grasp
    family, a grasp that asks for (6) (beta = 0 on every row) keeps only the
    first copy active: the others are the same rows again.
    """
    if rows.beta is None:
        return rows
    k = rows.num_plain
    phi = moment_indices(problem)
    signs = jnp.asarray(sign_patterns(problem.contacts.num_contacts))  # (S, nc)
    extra = jnp.einsum("rc,sc->src", rows.beta[k:], signs)  # (S, R - k, nc)
    copies = jnp.broadcast_to(rows.alpha[k:], (signs.shape[0],) + rows.alpha[k:].shape)
    copies = copies.at[:, :, phi].add(extra).reshape(-1, rows.alpha.shape[1])
    active = None
    if rows.active is not None:
        first = jnp.arange(signs.shape[0]) == 0
        keep = first | ~jnp.asarray(problem.switches.conventional, bool)  # (S,)
        copies_active = (keep[:, None] & rows.active[None, k:]).reshape(-1)
        active = jnp.concatenate([rows.active[:k], copies_active])
    return WrenchRows(
        alpha=jnp.concatenate([rows.alpha[:k], copies]),
        beta=None,
        rho_coef=jnp.concatenate([rows.rho_coef[:k], jnp.tile(rows.rho_coef[k:], signs.shape[0])]),
        active=active,
    )


def program_rows(problem: GraspProblem, margins) -> WrenchRows:
    """The wrench rows of the LP the problem asks for ((29) or (6)).

    A grasp-family member (`types.Switches`) always gets the rows of (29):
    with its switch on (6), `margins.compute_margins` zeroes the margins and
    `uncertain_rows` puts mu_s in the cones, which makes them the rows of (6).
    """
    if problem.switches is None and problem.formulation is Formulation.CONVENTIONAL:
        return conventional_rows(problem)
    return uncertain_rows(problem, margins)


def external_part(problem: GraspProblem, G_pinv):
    """-G+ w_vl for every REWS vertex: (nv, nc r), the first term of (7)."""
    return -problem.rews @ G_pinv.T


def objective(num_gamma: int, num_extra: int = 0):
    """c of min rho over x = [gamma; rho; extra]."""
    return jnp.zeros(num_gamma + 1 + num_extra).at[num_gamma].set(1.0)


def collapsed_lp(rows: WrenchRows, E, external) -> LP:
    """Substitute (7) and collapse over REWS vertices: b = min_l -alpha . w_ext,l.

    Rows switched off (`WrenchRows.active`) become 0 <= b_pad with b_pad the
    largest |b| of the active rows (1 if that is 0): they never bind, and
    max |b|, which scales the solvers' and phase 1's tolerances, is unchanged.
    """
    A = jnp.concatenate([rows.alpha @ E, rows.rho_coef[:, None]], axis=1)
    b = -jnp.max(rows.alpha @ external.T, axis=1)
    if rows.active is not None:
        largest = jnp.max(jnp.where(rows.active, jnp.abs(b), 0.0))
        A = jnp.where(rows.active[:, None], A, 0.0)
        b = jnp.where(rows.active, b, jnp.where(largest > 0, largest, 1.0))
    return LP(c=objective(E.shape[1]), A=A, b=b)


def validity(problem: GraspProblem, full_rank):
    """Inputs the LP can be built from: full-rank G with internal forces, P° < 2 rad,
    finite data, positive torque limits, and P°max, P^F_max, mu_s >= 0, and for
    the soft finger mu_m >= 0 (a negative P_max or friction coefficient is not
    data of (29); mu_s = 0 is, and is friction-infeasible by (19); an FPC LP
    does not read mu_m)."""
    contacts = problem.contacts
    if contacts.num_contacts * problem.model.wrench_dim <= 6:  # no internal forces
        return jnp.zeros((), bool)
    scalars = (problem.p_max_object, problem.p_max_finger, problem.mu_s) + (
        (problem.mu_m,) if problem.model is ContactModel.SOFT else ())
    finite = jnp.all(jnp.array([jnp.all(jnp.isfinite(leaf)) for leaf in (
        contacts.position, contacts.normal, contacts.tangent, contacts.curvature,
        contacts.jacobian, contacts.jacobian_dq, problem.rews, problem.tau_max) + scalars]))
    nonnegative = jnp.all(jnp.array([jnp.all(value >= 0) for value in scalars]))
    radius_ok = jnp.all(problem.p_max_object * contacts.curvature < 2.0)
    return full_rank & finite & nonnegative & radius_ok & jnp.all(problem.tau_max > 0)


def finite(lp: LP):
    """Whether the LP's data are finite: finite inputs can still overflow float64
    on the way (a huge margin), and such an LP is reported as invalid input,
    not solved (unless it is friction-infeasible, mu_eq <= 0, and not solved
    anyway: its cone rows hold 1 / mu_eq)."""
    return jnp.all(jnp.isfinite(lp.A)) & jnp.all(jnp.isfinite(lp.b))


def grasp_terms(problem: GraspProblem):
    """G+, E and the rank flag of the problem's contacts (one factorisation of G)."""
    G = grasp.grasp_matrix(problem.contacts.position, problem.contacts.normal, problem.model)
    factors = grasp.factor(G)
    return factors.pinv, factors.null_basis, factors.full_rank


def build_program(problem: GraspProblem) -> GraspProgram:
    """LP (29) (or (6)) of one grasp, collapsed over the REWS; jit/vmap-able."""
    G_pinv, E, full_rank = grasp_terms(problem)
    margins = margins_lib.compute_margins(problem, G_pinv)
    rows = enumerate_signs(problem, program_rows(problem, margins))
    external = external_part(problem, G_pinv)
    lp = collapsed_lp(rows, E, external)
    nc, r = problem.contacts.num_contacts, problem.model.wrench_dim
    return GraspProgram(
        lp=lp,
        null_basis=E,
        external_wrenches=external.reshape(-1, nc, r),
        margins=margins,
        valid=validity(problem, full_rank) & (finite(lp) | ~margins.friction_feasible),
        friction_feasible=margins.friction_feasible,
        num_rows=lp.A.shape[0],
    )


def per_vertex_lp(problem: GraspProblem, abs_phi: str = "signs") -> LP:
    """Uncollapsed reference LP: one copy of every row per REWS vertex.

    abs_phi="signs": |phi| by sign enumeration (x = [gamma; rho]);
    abs_phi="aux": auxiliary variables u_l >= +-phi(l) per vertex and contact
    (x = [gamma; rho; u_1; ...; u_nv]), soft finger only.
    """
    G_pinv, E, _ = grasp_terms(problem)
    margins = margins_lib.compute_margins(problem, G_pinv)
    rows = program_rows(problem, margins)
    external = external_part(problem, G_pinv)
    nv, ng = external.shape[0], E.shape[1]
    if abs_phi == "signs" or rows.beta is None:
        rows = enumerate_signs(problem, rows)
        A = jnp.concatenate([rows.alpha @ E, rows.rho_coef[:, None]], axis=1)
        return LP(c=objective(ng), A=jnp.tile(A, (nv, 1)),
                  b=(-(rows.alpha @ external.T)).T.reshape(-1))
    if abs_phi != "aux":
        raise ValueError(f"abs_phi: expected 'signs' or 'aux', got {abs_phi!r}")
    nc = problem.contacts.num_contacts
    phi = moment_indices(problem)
    E_phi = E[phi]  # (nc, ng)
    blocks, rhs = [], []
    for vertex in range(nv):
        u_coef = jnp.zeros((rows.alpha.shape[0], nv * nc))
        u_coef = u_coef.at[:, vertex * nc:(vertex + 1) * nc].set(rows.beta)
        blocks.append(jnp.concatenate([rows.alpha @ E, rows.rho_coef[:, None], u_coef], 1))
        rhs.append(-rows.alpha @ external[vertex])
        for sign in (1.0, -1.0):  # sign * phi_c(l) - u_lc <= 0
            u_rows = jnp.zeros((nc, nv * nc)).at[:, vertex * nc:(vertex + 1) * nc].set(
                -jnp.eye(nc))
            blocks.append(jnp.concatenate([sign * E_phi, jnp.zeros((nc, 1)), u_rows], 1))
            rhs.append(-sign * external[vertex, phi])
    return LP(c=objective(ng, nv * nc), A=jnp.concatenate(blocks), b=jnp.concatenate(rhs))
