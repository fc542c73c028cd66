"""The result of an LP solve, batched over a leading axis."""

import enum

from jaxgrasp.core.types import Array, pytree_dataclass


class LPStatus(enum.IntEnum):
    """Termination of one LP; `message` says what to try."""

    OPTIMAL = 0
    PRIMAL_INFEASIBLE = 1
    DUAL_INFEASIBLE = 2
    NOT_CONVERGED = 3
    SKIPPED = 4

    @property
    def message(self) -> str:
        return {
            LPStatus.OPTIMAL: "optimal within the solver's tolerance",
            LPStatus.PRIMAL_INFEASIBLE: "no x satisfies A x <= b",
            LPStatus.DUAL_INFEASIBLE: "the objective is unbounded below",
            LPStatus.NOT_CONVERGED: "stopped at the iteration limit; raise it or "
            "use the HiGHS reference solver",
            LPStatus.SKIPPED: "not solved: the grasp was invalid or friction-infeasible "
            "before the LP",
        }[self]


@pytree_dataclass
class LPSolution:
    """x (.., n), y (.., m) >= 0 the multipliers of A x <= b (c + A^T y = 0 at
    optimality, for free x), objective (..), status (..) int LPStatus,
    iterations (..); PDHG also reports its final residuals and whether the
    polish was accepted."""

    x: Array
    y: Array
    objective: Array
    status: Array
    iterations: Array
    primal_residual: Array | None = None  # ||(A x - b)+||_2 at the last check (PDHG)
    dual_residual: Array | None = None
    gap: Array | None = None
    polished: Array | None = None  # bool: exact vertex after the active-set polish
    crossover: Array | None = None  # bool: PDHG handed the lane to the IPM (PDHG only)
    settled: Array | None = None  # bool: re-solved by HiGHS after a batched solver stopped (Auto)
