"""The optimal value of an LP as a differentiable function of (c, A, b).

By the envelope theorem, at a solution x*, y* (unique, strictly
complementary) of min c.x s.t. A x <= b, the value v = c.x* has
dv = dc . x* + y* . (dA x* - db); the solver's iterations are never
differentiated. `optimal_value` carries this as a custom JVP, so jax.jvp,
jax.grad and jax.vmap all work (`optimal_value_and_status` also returns the
solver's LPStatus, an integer output without a derivative); the solver must
be pure JAX (`IPM`, `PDHG`: their `solve_lane`) or is called through
`jax.pure_callback` (`HiGHS`).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from jaxgrasp.core.types import LP
from .base import LaneSolver
from .solution import LPSolution, LPStatus


def _solve(solver, lp: LP) -> LPSolution:
    if isinstance(solver, LaneSolver):
        return solver.solve_lane(lp)

    def host(c, A, b):
        out = solver.solve(LP(c=np.asarray(c), A=np.asarray(A), b=np.asarray(b)))
        return (np.asarray(out.x, c.dtype), np.asarray(out.y, c.dtype),
                np.asarray(out.objective, c.dtype), np.asarray(out.status, np.int32))

    shapes = (jax.ShapeDtypeStruct(lp.c.shape, lp.c.dtype),
              jax.ShapeDtypeStruct(lp.b.shape, lp.b.dtype),
              jax.ShapeDtypeStruct((), lp.c.dtype), jax.ShapeDtypeStruct((), jnp.int32))
    x, y, obj, status = jax.pure_callback(host, shapes, lp.c, lp.A, lp.b,
                                          vmap_method="sequential")
    return LPSolution(x=x, y=y, objective=obj, status=status, iterations=jnp.zeros((), jnp.int32))


def _optimal(solution: LPSolution):
    """The objective where the solver reports OPTIMAL, else NaN (the batched
    solvers leave c.x of their last iterate, with the status, on the others)."""
    optimal = solution.status == int(LPStatus.OPTIMAL)
    return optimal, jnp.where(optimal, solution.objective, jnp.nan)


@functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
def _value(solver, c, A, b):
    solution = _solve(solver, LP(c=c, A=A, b=b))
    return _optimal(solution)[1], solution.status.astype(jnp.int32)


@_value.defjvp
def _value_jvp(solver, primals, tangents):
    c, A, b = primals
    dc, dA, db = tangents
    solution = _solve(solver, LP(c=c, A=A, b=b))
    optimal, value = _optimal(solution)
    # No optimum (an infeasibility certificate, no convergence): NaN, not the
    # derivative of a meaningless c.x. The NaN goes into the (constant) x*, y*,
    # so that the tangent stays linear and reverse mode gives NaN too.
    x = jax.lax.stop_gradient(jnp.where(optimal, solution.x, jnp.nan))
    y = jax.lax.stop_gradient(jnp.where(optimal, solution.y, jnp.nan))
    status = solution.status.astype(jnp.int32)
    return ((value, status),
            (dc @ x + y @ (dA @ x) - y @ db, np.zeros(status.shape, jax.dtypes.float0)))


def optimal_value_and_status(lp: LP, solver):
    """(min c.x s.t. A x <= b, the solver's LPStatus as int32) for one LP.

    The value is differentiable in (c, A, b) (envelope theorem) and NaN, value
    and derivative, where the status is not OPTIMAL; the status is an integer
    output (no derivative), for `jax.value_and_grad(..., has_aux=True)`.
    Batch with jax.vmap.
    """
    return _value(solver, lp.c, lp.A, lp.b)


def optimal_value(lp: LP, solver):
    """min c.x s.t. A x <= b for one LP, differentiable in (c, A, b) (envelope theorem).

    NaN, value and derivative, where the solver's status is not OPTIMAL
    (`optimal_value_and_status` says which). Batch with jax.vmap.
    """
    return optimal_value_and_status(lp, solver)[0]
