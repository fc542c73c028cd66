"""HiGHS (through scipy.optimize.linprog) as the float64 reference LP solver, one LP at a time."""

import dataclasses

import numpy as np
from scipy.optimize import linprog

from ..types import LP
from .solution import LPSolution, LPStatus

# scipy's linprog status codes -> LPStatus.
_STATUS = {0: LPStatus.OPTIMAL, 1: LPStatus.NOT_CONVERGED, 2: LPStatus.PRIMAL_INFEASIBLE,
           3: LPStatus.DUAL_INFEASIBLE, 4: LPStatus.NOT_CONVERGED}


@dataclasses.dataclass(frozen=True)
class HiGHS:
    """HiGHS dual simplex (`method`: scipy's 'highs', 'highs-ds' or 'highs-ipm')."""

    method: str = "highs-ds"
    name: str = "highs"

    def solve(self, lp: LP, mask=None, x0=None, y0=None, lower=None, upper=None) -> LPSolution:
        """Solve one LP or a batch (leading axis) sequentially in float64.

        mask (batch,) bool: lanes to solve; the others get status SKIPPED.
        lower, upper (batch, n) or (n,): bounds on x (default free). x0, y0 are
        accepted for interface compatibility and ignored (simplex starts cold).
        """
        c, A, b = (np.asarray(a, dtype=np.float64) for a in (lp.c, lp.A, lp.b))
        single = c.ndim == 1
        if single:
            c, A, b = c[None], A[None], b[None]
        batch, m, n = A.shape
        mask = np.ones(batch, bool) if mask is None else np.asarray(mask, bool).reshape(batch)
        lower = np.broadcast_to(-np.inf if lower is None else np.asarray(lower, float), (batch, n))
        upper = np.broadcast_to(np.inf if upper is None else np.asarray(upper, float), (batch, n))
        x = np.full((batch, n), np.nan)
        y = np.full((batch, m), np.nan)
        objective = np.full(batch, np.nan)
        status = np.full(batch, int(LPStatus.SKIPPED))
        iterations = np.zeros(batch, int)
        for i in np.flatnonzero(mask):
            bounds = np.stack([lower[i], upper[i]], axis=1)
            res = linprog(c[i], A_ub=A[i], b_ub=b[i], bounds=bounds, method=self.method)
            status[i] = _STATUS.get(res.status, LPStatus.NOT_CONVERGED)
            iterations[i] = res.nit
            if res.status == 0:
                x[i], objective[i] = res.x, res.fun
                y[i] = -res.ineqlin.marginals  # scipy: d fun / d b_ub <= 0
        out = LPSolution(x=x, y=y, objective=objective, status=status, iterations=iterations)
        if single:
            out = LPSolution(x=x[0], y=y[0], objective=objective[0], status=status[0],
                             iterations=iterations[0])
        return out
