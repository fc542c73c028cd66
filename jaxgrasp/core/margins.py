"""The uncertainty margins of Sec. IV, read as docs/paper.md says: (9), (10), (18), (19), (26), (28).

All quantities are per contact (ij -> one index c, its finger known from the
joint mask). P° = p_max_object, P^F = p_max_finger.

- (9)  theta_max = 2 asin(P° / (2 rad)); flat face (curvature 0): 0.
- (10) n_max = sqrt(2 - 2 cos theta_max) = P° / rad, so n_max / P° = 1 / rad.
- (19) mu_eq = tan(atan mu_s - theta_max), mu_m,eq = cos(theta_max) mu_m.
- (18) Delta_w_max = ||Xi G+ [0; I]||_2 P° (soft: the [0 0; I n] block), and
       n_mu^T w_c = sum_c nu_c n_c.f_c + kappa_c |phi_c| with
       nu = sqrt(1 + mu^2) (FPC) or 1 + mu (soft), kappa = |n_max / P° - mu / mu_m|
       (soft; used with both signs, whatever its own sign), mu = mu_eq
       (`equivalent`) or mu_s (`original`), mu_m the original one.
- (26) pJ_max[c, k] = ||(d[J_c^T]_k / dq) J_c+||_2 P° + P^F.
- (28) |Delta tau_k| <= sum_{c on k's chain} sqrt(1 + mu_MAX^2) pJ_max[c, k] n_w,c
       + ||[J_c^T]_k|| Delta_w_max,c n_mu^T w_c, mu_MAX = max(mu_s, mu_m).
"""

import jax
import jax.numpy as jnp

from jaxgrasp.core import friction
from jaxgrasp.core import dense
from jaxgrasp.core.types import (Array, ContactModel, Formulation, GraspProblem, NmuFriction,
                                 pytree_dataclass)


@pytree_dataclass
class Margins:
    """Per-contact margin terms of (9)-(28) for one grasp (nc contacts, nq joints)."""

    theta_max: Array  # (nc,) [rad] (9)
    n_max: Array  # (nc,) (10)
    mu_eq: Array  # (nc,) (19)
    mu_m_eq: Array  # (nc,) [m] (19), 0 for FPC
    wrench_max: Array  # (nc,) Delta_p w_cij,max of (18), per unit of n_mu^T w_c
    nmu_normal: Array  # (nc,) nu_c: coefficient of n_c . f_c in n_mu^T w_c
    nmu_moment: Array  # (nc,) kappa_c >= 0: coefficient of |phi_c| (soft), 0 FPC
    jacobian_max: Array  # (nc, nq) pJ_max of (26), 0 off the contact's chain
    mu_max: Array  # () mu_MAX of (27)-(28)

    @property
    def friction_feasible(self):
        """False when some mu_eq <= 0 (no grasp is robust to that uncertainty)."""
        return jnp.all(self.mu_eq > 0)


def normal_uncertainty(curvature, p_max_object):
    """(9), (10): theta_max and n_max from the curvature 1/rad and P°."""
    theta_max = 2.0 * jnp.arcsin(0.5 * p_max_object * curvature)
    return theta_max, p_max_object * curvature


def wrench_uncertainty(G_pinv, normal, p_max_object, model: ContactModel):
    """(18): Delta_p w_cij,max = ||Xi_ij G+ B_ij||_2 P° for every contact (nc,).

    B = [0; I] (6 x 3) for FPC and [[0, 0], [I, n_ij]] (6 x 4) for soft.
    """
    nc = normal.shape[0]
    r = model.wrench_dim
    moment_part = G_pinv[:, 3:].reshape(nc, r, 3)  # Xi_c G+ [0; I]
    if model is ContactModel.SOFT:
        phi_part = jnp.einsum("cra,ca->cr", moment_part, normal)[..., None]
        moment_part = jnp.concatenate([moment_part, phi_part], axis=-1)
    return jax.vmap(dense.spectral_norm)(moment_part) * p_max_object


def jacobian_uncertainty(jacobian, jacobian_dq, joint_mask, chain, p_max_object, p_max_finger):
    """(26): pJ_max (nc, nq); the position rows of J and their q-derivative.

    Computed on each contact's chain (`Contacts.chain`, K joints): J_c and
    d[J_c^T]_k / dq vanish off it, so J_c+ has zero rows there and the product
    is that of the K-column blocks, exactly; K x K instead of nq x nq blocks
    and K norms per contact instead of nq (the stand-in: 3 of 12).
    """
    on_chain = chain >= 0
    index = jnp.where(on_chain, chain, 0)
    keep = on_chain.astype(jacobian.dtype)
    position_rows = jnp.take_along_axis(jacobian[:, :3, :], index[:, None, :], axis=2)
    position_rows = position_rows * keep[:, None, :]  # (nc, 3, K); padding columns 0
    # (nc, 3, K, K). Padding needs no mask here: its l meet the zero rows of J_c+,
    # its k are dropped by `keep` below.
    dq = jnp.take_along_axis(jacobian_dq, index[:, None, :, None], axis=2)
    dq = jnp.take_along_axis(dq, index[:, None, None, :], axis=3)
    pinv = jax.vmap(dense.pseudo_inverse)(position_rows)  # (nc, K, 3), one-sided Jacobi
    # d[J_c^T]_k / dq is (3, K): [a, l] = dJ_c[a, k] / dq_l.
    products = jnp.einsum("cakl,clb->ckab", dq, pinv)
    bound = jax.vmap(jax.vmap(dense.spectral_norm))(products) * p_max_object
    rows = jnp.arange(chain.shape[0])[:, None]
    full = jnp.zeros(joint_mask.shape, bound.dtype).at[rows, index].add(
        (bound + p_max_finger) * keep)
    return full * joint_mask


def conventional(problem: GraspProblem):
    """Whether the problem asks for (6): its static formulation, or, in a grasp
    family, its traced switch (a () bool array then)."""
    if problem.switches is not None:
        return problem.switches.conventional
    return problem.formulation is Formulation.CONVENTIONAL


def nmu_original(problem: GraspProblem):
    """Whether n_mu of (18) uses mu_s (`NmuFriction.ORIGINAL`) or mu_eq; static,
    or traced in a grasp family."""
    if problem.switches is not None:
        return problem.switches.nmu_original
    return problem.nmu_friction is NmuFriction.ORIGINAL


def compute_margins(problem: GraspProblem, G_pinv) -> Margins:
    """All margin terms of (29) for one grasp (all zero for the conventional (6)).

    In a grasp family the choice of (6) is traced (`types.Switches`): P° and
    P^F are read as 0 and the margins that scale with them are set to exactly 0,
    so that the rows of (29) become those of (6), whatever else is finite.
    """
    contacts = problem.contacts
    soft = problem.model is ContactModel.SOFT
    p_obj, p_fin = problem.p_max_object, problem.p_max_finger
    without = conventional(problem)  # (6): no margins
    if without is True:
        p_obj, p_fin = jnp.zeros_like(p_obj), jnp.zeros_like(p_fin)
    elif without is not False:
        p_obj, p_fin = jnp.where(without, 0.0, p_obj), jnp.where(without, 0.0, p_fin)
    theta_max, n_max = normal_uncertainty(contacts.curvature, p_obj)
    mu_m = problem.mu_m if soft else jnp.zeros_like(problem.mu_s)
    mu_eq, mu_m_eq = friction.equivalent_friction(problem.mu_s, mu_m, theta_max)
    original = nmu_original(problem)
    if original is True or original is False:
        mu_nmu = problem.mu_s if original else mu_eq
    else:
        mu_nmu = jnp.where(original, problem.mu_s, mu_eq)
    mu_nmu = jnp.broadcast_to(mu_nmu, theta_max.shape)
    if soft:
        nmu_normal = 1.0 + mu_nmu
        # n_max / P° = curvature (1 / rad), exact also at P° = 0.
        nmu_moment = jnp.abs(contacts.curvature - mu_nmu / problem.mu_m)
        mu_max = jnp.maximum(problem.mu_s, problem.mu_m)
    else:
        nmu_normal = jnp.sqrt(1.0 + mu_nmu**2)
        nmu_moment = jnp.zeros_like(mu_nmu)
        mu_max = problem.mu_s
    wrench_max = wrench_uncertainty(G_pinv, contacts.normal, p_obj, problem.model)
    jacobian_max = jacobian_uncertainty(
        contacts.jacobian, contacts.jacobian_dq, contacts.joint_mask,
        contacts.chain, p_obj, p_fin)
    if without is not True and without is not False:
        wrench_max = jnp.where(without, 0.0, wrench_max)
        jacobian_max = jnp.where(without, 0.0, jacobian_max)
    return Margins(
        theta_max=theta_max,
        n_max=n_max,
        mu_eq=mu_eq,
        mu_m_eq=mu_m_eq,
        wrench_max=wrench_max,
        nmu_normal=nmu_normal,
        nmu_moment=nmu_moment,
        jacobian_max=jacobian_max,
        mu_max=mu_max,
    )


def column_norms(contacts):
    """||[J_c^T]_k|| (nc, nq) on each contact's chain (0 elsewhere), with a
    gradient that is finite at zero columns (other fingers' joints)."""
    squared = jnp.sum(contacts.jacobian**2, axis=-2)
    positive = squared > 0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, squared, 1.0)), 0.0) * contacts.joint_mask


def normal_forces(normal, wrenches):
    """n_w,c = n_c . f_c for contact wrenches (..., nc, r) -> (..., nc)."""
    return jnp.einsum("...ca,ca->...c", wrenches[..., :3], normal)


def nmu_bound(margins: Margins, normal, wrenches):
    """n_mu^T w_c of (18) for total contact wrenches (..., nc, r) -> (...)."""
    n_w = normal_forces(normal, wrenches)
    total = jnp.sum(margins.nmu_normal * n_w, axis=-1)
    if wrenches.shape[-1] == 4:
        total = total + jnp.sum(margins.nmu_moment * jnp.abs(wrenches[..., 3]), axis=-1)
    return total


def torque_uncertainty(margins: Margins, contacts, wrenches):
    """(28): the bound on |Delta_p tau_k| (..., nq) for wrenches (..., nc, r)."""
    n_w = normal_forces(contacts.normal, wrenches)  # (..., nc)
    column_norm = column_norms(contacts)
    jac_term = jnp.sqrt(1.0 + margins.mu_max**2) * jnp.einsum(
        "ck,...c->...k", margins.jacobian_max, n_w)
    wrench_coef = jnp.einsum("ck,c->k", column_norm, margins.wrench_max)
    return jac_term + wrench_coef * nmu_bound(margins, contacts.normal, wrenches)[..., None]


def joint_torques(contacts, wrenches):
    """tau = J^T w_c of (4): (..., nq) from contact wrenches (..., nc, r)."""
    return jnp.einsum("crk,...cr->...k", contacts.jacobian, wrenches)


def torque_ratio(problem: GraspProblem, margins: Margins, wrenches):
    """(|tau_k| + |Delta tau_k| bound) / tau_max,k of (29.2): (..., nq)."""
    tau = joint_torques(problem.contacts, wrenches)
    bound = torque_uncertainty(margins, problem.contacts, wrenches)
    return (jnp.abs(tau) + bound) / problem.tau_max
