"""rho* of (29) / (6) as a differentiable function of the grasp problem.

`rho_star(problem)` builds the collapsed LP in JAX and returns its optimal
value through `lp.value.optimal_value` (envelope theorem), so jax.grad gives
d rho* / d(contact positions, normals, Jacobians, mu, P_max, REWS, tau_max)
without differentiating the solver. Valid where the LP has a unique primal
and dual solution; NaN where it has none (friction-infeasible).
"""

from .lp import IPM
from .lp.value import optimal_value
from .program import build_program
from .types import GraspProblem


def rho_star(problem: GraspProblem, solver=None):
    """rho* of one grasp (vmap for a batch); differentiable in every array of `problem`."""
    solver = IPM() if solver is None else solver
    return optimal_value(build_program(problem).lp, solver)
