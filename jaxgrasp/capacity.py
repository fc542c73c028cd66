"""REWS capacity: the largest t such that the REWS with vertices a_l + t b_l is
supported with rho <= 1, as one LP.

Every row of (29) / (6) is affine in the total contact wrench
w_c = -G+ w_vl + E gamma (program.py): alpha . w_c + rho_coef rho <= 0 (|phi|
terms sign-enumerated). With rho = 1 and w_vl = a_l + t b_l a row becomes

    (alpha E) gamma - (alpha G+ b_l) t <= -rho_coef + alpha G+ a_l,

linear in x = [gamma; t]; maximise t. The t coefficient differs per vertex, so
the rows are not collapsed over the REWS (R rows per vertex). Two more rows
keep 0 <= t <= T_CAP. Uses:
  - largest load: a = 0, b = the REWS of a 1 N load (t = W_max = 1/rho*(1 N));
  - largest CM deviation at a fixed load: a_l = the load, b_l = the moments of
    the CM-box corners (`cm_directions`);
  - largest disturbance force along f: a = the REWS, b_l = [f; 0] (`force_directions`).
The t with a supported REWS form an interval (the LP's feasible set is
convex). It holds 0 for the load and the CM box, whose REWS at t contains the
one at every smaller t; an extra force can turn an unsupported REWS into a
supported one (a lift against the load), so the interval may start above 0.
A second LP, min t on the same rows, finds its start: above ZERO_TOL, the
case's REWS itself is not supported.
Statuses: optimal; unbounded (t reached T_CAP: the direction costs nothing);
infeasible_at_zero (the a_l alone are not supported); invalid_input;
not_converged; friction_infeasible (some mu_eq <= 0 (19), as `solve` says).
t is NaN unless optimal or unbounded.
"""

from __future__ import annotations

import enum
import itertools

import jax
import jax.numpy as jnp
import numpy as np

from jaxgrasp.core import margins as margins_lib
from jaxgrasp.lp import HiGHS, LPStatus
from jaxgrasp.core.program import (enumerate_signs, external_part, finite, grasp_terms,
                                   program_rows, validity)
from jaxgrasp.core.types import LP, GraspProblem, pytree_dataclass

T_CAP = 1e6
# The least supported t above which t = 0 (the case's REWS) counts as unsupported.
ZERO_TOL = 1e-7


class CapacityStatus(enum.IntEnum):
    OPTIMAL = 0
    UNBOUNDED = 1
    INFEASIBLE_AT_ZERO = 2
    INVALID_INPUT = 3
    NOT_CONVERGED = 4
    FRICTION_INFEASIBLE = 5

    @property
    def label(self) -> str:
        return self.name.lower()


@pytree_dataclass
class Capacity:
    """t (..) the largest scale (NaN unless optimal/unbounded), status (..) CapacityStatus,
    gamma (.., ng) the internal-force coordinates at the optimum."""

    t: jax.Array
    status: jax.Array
    gamma: jax.Array


def capacity_lp(problem: GraspProblem, base, direction) -> tuple[LP, jax.Array, jax.Array]:
    """The LP over x = [gamma; t] for one grasp; base, direction (nv, 6).

    Returns (lp, valid, friction_feasible): `program.validity` and mu_eq > 0 (19).
    """
    G_pinv, E, full_rank = grasp_terms(problem)
    margins = margins_lib.compute_margins(problem, G_pinv)
    rows = enumerate_signs(problem, program_rows(problem, margins))
    a_ext = external_part(problem.replace(rews=base), G_pinv)        # -G+ a_l (nv, nc r)
    b_ext = external_part(problem.replace(rews=direction), G_pinv)   # -G+ b_l
    nv, ng = a_ext.shape[0], E.shape[1]
    gamma_part = jnp.tile(rows.alpha @ E, (nv, 1))
    t_part = (rows.alpha @ b_ext.T).T.reshape(-1, 1)
    rhs = (-rows.rho_coef[None, :] - (rows.alpha @ a_ext.T).T).reshape(-1)
    bounds = jnp.zeros((2, ng + 1)).at[0, ng].set(-1.0).at[1, ng].set(1.0)
    A = jnp.concatenate([jnp.concatenate([gamma_part, t_part], axis=1), bounds])
    b = jnp.concatenate([rhs, jnp.array([0.0, T_CAP])])
    c = jnp.zeros(ng + 1).at[ng].set(-1.0)
    lp = LP(c=c, A=A, b=b)
    feasible = margins.friction_feasible
    return lp, validity(problem, full_rank) & (finite(lp) | ~feasible), feasible


def solve_capacity(problem: GraspProblem, base, direction, solver=None, mask=None,
                   check_base=True) -> Capacity:
    """Largest t for one grasp or a batch (leading axis on problem, base, direction);
    mask (batch,): lanes to solve (the others are reported invalid_input).

    check_base: also solve min t, so that a base REWS that is not supported is
    infeasible_at_zero even where some t > 0 is supported (an extra force).
    Needless, and skipped with False, where the REWS at t contains the base
    (`load_directions`, `cm_directions`: the base is a convex combination).
    """
    solver = HiGHS() if solver is None else solver
    batched = np.ndim(problem.rews) == 3
    build = jax.jit(jax.vmap(capacity_lp) if batched else capacity_lp)
    lp, valid, feasible = build(problem, jnp.asarray(base), jnp.asarray(direction))
    valid = np.atleast_1d(np.asarray(valid))
    feasible = np.atleast_1d(np.asarray(feasible))
    if mask is not None:
        valid = valid & np.atleast_1d(np.asarray(mask, bool))
    solved = valid & feasible
    sol = solver.solve(lp, mask=solved)
    lp_status = np.atleast_1d(np.asarray(sol.status))
    x = np.atleast_2d(np.asarray(sol.x, dtype=float))
    t = x[:, -1] + 0.0  # never -0.0
    optimal = lp_status == LPStatus.OPTIMAL
    t_low = np.zeros_like(t)
    if check_base:
        lowest = solver.solve(lp.replace(c=-lp.c), mask=solved)  # where the interval starts
        optimal &= np.atleast_1d(np.asarray(lowest.status)) == LPStatus.OPTIMAL
        t_low = np.atleast_2d(np.asarray(lowest.x, dtype=float))[:, -1]
    status = np.full(lp_status.shape, int(CapacityStatus.NOT_CONVERGED))
    status[optimal] = CapacityStatus.OPTIMAL
    status[optimal & (t >= T_CAP * (1 - 1e-9))] = CapacityStatus.UNBOUNDED
    above_zero = optimal & (t_low > ZERO_TOL)
    status[above_zero | (lp_status == LPStatus.PRIMAL_INFEASIBLE)] = (
        CapacityStatus.INFEASIBLE_AT_ZERO)
    status[valid & ~feasible] = CapacityStatus.FRICTION_INFEASIBLE
    status[~valid] = CapacityStatus.INVALID_INPUT
    optimal &= ~above_zero
    t = np.where(optimal, t, np.nan)
    gamma = np.where(optimal[:, None], x[:, :-1], np.nan)
    if not batched:
        return Capacity(t=t[0], status=status[0], gamma=gamma[0])
    return Capacity(t=t, status=status, gamma=gamma)


def load_directions(rews):
    """(a, b) for the largest load factor: a = 0, b = the REWS itself."""
    rews = np.asarray(rews, float)
    return np.zeros_like(rews), rews


def cm_directions(rews, half_widths):
    """(a, b) for the largest CM box: every vertex l and box corner k gives the
    vertex w_l + t [0; (s_k * half_widths) x f_l] (t scales the half-widths)."""
    rews = np.asarray(rews, float)
    corners = np.array(list(itertools.product((1.0, -1.0), repeat=3))) * np.asarray(half_widths)
    base, direction = [], []
    for w in rews:
        for r in corners:
            base.append(w)
            direction.append(np.concatenate([np.zeros(3), np.cross(r, w[:3])]))
    return np.array(base), np.array(direction)


def force_directions(rews, force):
    """(a, b) for the largest extra force along `force` at the CM, added to every vertex."""
    rews = np.asarray(rews, float)
    b = np.broadcast_to(np.concatenate([np.asarray(force, float), np.zeros(3)]), rews.shape)
    return rews, np.array(b)
