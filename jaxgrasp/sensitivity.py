"""rho* of (29) / (6) as a differentiable function of the grasp problem.

`rho_star(problem)` builds the collapsed LP in JAX and returns its optimal
value through `lp.value.optimal_value_and_status` (envelope theorem), so
jax.grad gives d rho* / d(contact positions, normals, Jacobians, mu, P_max,
REWS, tau_max) without differentiating the solver. Valid where the LP has a
unique primal and dual solution; NaN, value and gradient, where the grasp has
no rho*: `rho_star_with_status` also returns the grasp's Status, the same as
`solve.solve` gives it except that no phase-1 LP is run (a lane the solver did
not finish stays not_converged, where `solve` may find it friction-infeasible).
`sensitivity(problem)` gathers the derivatives a user reads: d rho* / d P°max,
P^F_max, mu_s, mu_m, the REWS vertices, tau_max and the contact positions
(rho* is homogeneous of degree 1 in the REWS, so d rho* / d(load scale) = rho*);
`sensitivity_at(problem, x, y, status)` gives the same from a solution that
`solve.solve` already found, without solving the LP again.
"""

import dataclasses

import jax
import jax.numpy as jnp

from jaxgrasp.core.program import build_program
from jaxgrasp.core.types import Array, GraspProblem, Status, pytree_dataclass
from jaxgrasp.lp import IPM
from jaxgrasp.lp.value import optimal_value_and_status
from jaxgrasp.runtime import programs
from jaxgrasp.solve import grasp_status


def rho_star_with_status(problem: GraspProblem, solver=None):
    """(rho*, status) of one grasp (vmap for a batch).

    rho* is differentiable in every array of `problem` and NaN, with a NaN
    gradient, unless status is graspable or cannot_grasp; status is an int32
    `types.Status`, an auxiliary output: use `jax.value_and_grad(f,
    has_aux=True)` with f a function of the float arrays to differentiate
    (the problem also holds integer leaves, which grad refuses).
    Invalid inputs (`program.validity`) and mu_eq <= 0 (19) are NaN whatever
    the LP solver returns for them.
    """
    solver = IPM() if solver is None else solver
    program = build_program(problem)
    value, lp_status = optimal_value_and_status(program.lp, solver)
    status = grasp_status(program.valid, program.friction_feasible, lp_status, value,
                          jnp.nan, 0.0)
    solved = (status == int(Status.GRASPABLE)) | (status == int(Status.CANNOT_GRASP))
    # A product, not a where: its derivative is NaN too on the unsolved grasps.
    return value * jax.lax.stop_gradient(jnp.where(solved, 1.0, jnp.nan)), status


def rho_star(problem: GraspProblem, solver=None):
    """rho* of one grasp (vmap for a batch); differentiable in every array of
    `problem`; NaN where `rho_star_with_status` gives no solved status."""
    return rho_star_with_status(problem, solver)[0]


@pytree_dataclass
class Sensitivity:
    """rho*, its status and d rho* / d(data) of one grasp (vmap for a batch).

    Every derivative is NaN unless status is graspable or cannot_grasp. Where
    the LP (29) is degenerate (a mirror-symmetric grasp), rho* has a kink and
    these are one of its one-sided (sub)gradients (README, Gradients).
    """

    rho: Array  # ()
    status: Array  # () int32 Status
    p_max_object: Array  # () d rho* / d P°max [1/m]
    p_max_finger: Array  # () d rho* / d P^F_max [1/m]
    mu_s: Array  # ()
    mu_m: Array  # () [1/m]; 0 for FPC
    rews: Array  # (nv, 6) d rho* / d w_vl: nonzero on the vertices that bind
    tau_max: Array  # (nq,) [1/(N m)]
    position: Array  # (nc, 3) d rho* / d contact positions [1/m]


def _data(problem: GraspProblem) -> dict:
    """The problem's arrays that `Sensitivity` differentiates in."""
    return {"p_max_object": problem.p_max_object, "p_max_finger": problem.p_max_finger,
            "mu_s": problem.mu_s, "mu_m": problem.mu_m,
            "rews": problem.rews, "tau_max": problem.tau_max,
            "position": problem.contacts.position}


def _with_data(problem: GraspProblem, values: dict) -> GraspProblem:
    """`problem` with the arrays of `_data` replaced by `values`."""
    values = dict(values)
    position = values.pop("position")
    return problem.replace(contacts=problem.contacts.replace(position=position), **values)


def sensitivity(problem: GraspProblem, solver=None) -> Sensitivity:
    """rho* of (29) / (6) and its derivatives in the problem's scalar data, the
    REWS vertices, the torque limits and the contact positions, from one LP solve
    (`rho_star_with_status`: envelope theorem, reverse mode)."""
    (rho, status), grads = jax.value_and_grad(
        lambda values: rho_star_with_status(_with_data(problem, values), solver),
        has_aux=True)(_data(problem))
    return Sensitivity(rho=rho, status=status, **grads)


def sensitivity_at(problem: GraspProblem, x, y, status) -> Sensitivity:
    """`sensitivity` from a solution already found: x*, y* of the grasp's LP
    (`solve`'s `GraspSolution.lp.x` and `.y`) and its Status (one grasp; vmap
    for a batch). No LP is solved.

    The envelope theorem again: d rho* = dc.x* + y*.(dA x* - db), i.e. the
    gradient of the Lagrangian c.x* + y*.(A x* - b) of the LP that
    `build_program` makes from the problem, at x*, y* held fixed. rho is c.x*.
    Every field is NaN unless status is graspable or cannot_grasp. Equal to
    `sensitivity(problem, solver)` where that solver returns this x*, y*.
    """
    x, y = jax.lax.stop_gradient((jnp.asarray(x), jnp.asarray(y)))

    def lagrangian(values):
        lp = build_program(_with_data(problem, values)).lp
        return lp.c @ x + y @ (lp.A @ x - lp.b), lp.c @ x

    (_, rho), grads = jax.value_and_grad(lagrangian, has_aux=True)(_data(problem))
    solved = (status == int(Status.GRASPABLE)) | (status == int(Status.CANNOT_GRASP))
    hide = jnp.where(solved, 1.0, jnp.nan)
    return Sensitivity(rho=rho * hide, status=jnp.asarray(status, jnp.int32),
                       **{name: g * hide for name, g in grads.items()})


# A batch (a leading axis on every argument) in one compilation per shape,
# kept on disk while the program cache is on (programs.py).
sensitivity_at_batch = programs.cached("sensitivity_at_batch")(jax.vmap(sensitivity_at))


def derivative_fields() -> tuple[str, ...]:
    """The names of `Sensitivity`'s derivatives (every field but rho and status)."""
    return tuple(f.name for f in dataclasses.fields(Sensitivity) if f.name not in ("rho", "status"))
