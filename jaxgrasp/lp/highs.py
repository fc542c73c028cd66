"""HiGHS (highspy) as the float64 reference LP solver, one LP at a time on the CPU.

HiGHS runs single-threaded (`threads = 1`): its worker pool, left running next
to XLA's CPU thread pool, was seen to deadlock later JAX computations in the
same process (scipy's linprog, which starts that pool, reproduces it).
"""

import contextlib
import dataclasses
import os

import highspy
import numpy as np

from jaxgrasp.core.types import LP
from .solution import LPSolution, LPStatus

_INF = highspy.kHighsInf
_STATUS = {
    highspy.HighsModelStatus.kOptimal: LPStatus.OPTIMAL,
    highspy.HighsModelStatus.kInfeasible: LPStatus.PRIMAL_INFEASIBLE,
    highspy.HighsModelStatus.kUnbounded: LPStatus.DUAL_INFEASIBLE,
}


@contextlib.contextmanager
def _stdout_silenced():
    """HiGHS prints a banner on stdout (file descriptor 1) at its first construction."""
    fd = os.dup(1)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
            yield
    finally:
        os.dup2(fd, 1)
        os.close(fd)


def _new_highs():
    with _stdout_silenced():
        h = highspy.Highs()
    h.setOptionValue("output_flag", False)
    h.setOptionValue("threads", 1)
    return h


def _model(c, A, b, lower, upper):
    """The HighsLp of min c.x, A x <= b, lower <= x <= upper (rows of A that
    are all zero must have been dropped: `HiGHS.solve`)."""
    m, n = A.shape
    lp = highspy.HighsLp()
    lp.num_col_, lp.num_row_ = n, m
    lp.col_cost_ = c
    lp.col_lower_ = np.where(np.isfinite(lower), lower, -_INF)
    lp.col_upper_ = np.where(np.isfinite(upper), upper, _INF)
    lp.row_lower_ = np.full(m, -_INF)
    lp.row_upper_ = b
    lp.a_matrix_.format_ = highspy.MatrixFormat.kRowwise
    nonzero = A != 0
    lp.a_matrix_.start_ = np.concatenate([[0], np.cumsum(nonzero.sum(axis=1))]).astype(np.int32)
    lp.a_matrix_.index_ = np.nonzero(nonzero)[1].astype(np.int32)
    lp.a_matrix_.value_ = A[nonzero]
    return lp


def _power_of_two(scale):
    """2^round(log2(scale)) (1 where scale is 0): a factor that scales exactly."""
    scale = np.where(scale > 0, scale, 1.0)
    return np.exp2(np.round(np.log2(scale)))


RUIZ_PASSES = 8
"""Passes of Ruiz's equilibration in `equilibrated`."""


def equilibrated(A, b):
    """Column, right-hand-side and row factors (s, beta, r), powers of two, that
    bring A x <= b to the scale of 1: x = beta x~ / s solves it where
    x~ solves (A / (r s^T)) x~ <= b / (beta r), whose multipliers are r y.

    Ruiz's equilibration (each pass divides every row and column by the
    square root of its largest entry), then the right-hand side by its median
    nonzero entry (not the largest: a loose bound row, such as capacity's
    t <= 1e6, would shrink every other row's right-hand side below HiGHS's
    tolerance). HiGHS's tolerances are absolute (1e-7): a grasp whose loads, torque
    limits and rho* are far from 1 (a load of 1e-6 N on torque limits of
    1e6 N m: rho* ~ 1e-12) was solved to a wrong optimum unscaled. Powers of
    two keep the scaled LP exactly the LP."""
    m, n = A.shape
    r, s = np.ones(m), np.ones(n)
    scaled = np.abs(A)
    for _ in range(RUIZ_PASSES):
        row = _power_of_two(np.sqrt(np.max(scaled, axis=1, initial=0.0)))
        col = _power_of_two(np.sqrt(np.max(scaled / row[:, None], axis=0, initial=0.0)))
        r, s = r * row, s * col
        scaled = np.abs(A) / r[:, None] / s
    rhs = np.abs(b) / r
    beta = float(_power_of_two(np.median(rhs[rhs > 0]) if np.any(rhs > 0) else 1.0))
    return s, beta, r


@dataclasses.dataclass(frozen=True)
class HiGHS:
    """HiGHS simplex (`solver`: "simplex", "ipm" or "choose"), float64."""

    solver: str = "simplex"
    name: str = "highs"
    # Its answers are final: `jaxgrasp.solve` re-solves no lane of it in float64.
    answers_are_final = True

    def solve(self, lp: LP, mask=None, x0=None, y0=None, lower=None, upper=None) -> LPSolution:
        """Solve one LP or a batch (leading axis) sequentially in float64.

        mask (batch,) bool: lanes to solve; the others get status SKIPPED.
        lower, upper (batch, n) or (n,): bounds on x (default free). x0, y0 are
        accepted for interface compatibility and ignored (simplex starts cold).
        A lane whose c, A or b holds NaN or inf is NOT_CONVERGED without a
        solve (as in the batched solvers), never an answer of HiGHS's.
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
        h = _new_highs()
        h.setOptionValue("solver", self.solver)
        finite = (np.isfinite(c).all(axis=1) & np.isfinite(A).all(axis=(1, 2))
                  & np.isfinite(b).all(axis=1))
        status[mask & ~finite] = int(LPStatus.NOT_CONVERGED)
        for i in np.flatnonzero(mask & finite):
            # Empty rows (0 <= b, a grasp family's padding) are not passed: HiGHS
            # then solves the grasp's own LP, and their multipliers are 0.
            rows = np.any(A[i] != 0, axis=1) | (b[i] < 0)
            A_i, b_i = A[i][rows], b[i][rows]
            s, beta, r = equilibrated(A_i, b_i)
            h.clearModel()
            h.passModel(_model(c[i] / s, A_i / r[:, None] / s, b_i / (beta * r),
                               lower[i] * s / beta, upper[i] * s / beta))
            h.run()
            code = _STATUS.get(h.getModelStatus(), LPStatus.NOT_CONVERGED)
            status[i] = code
            iterations[i] = h.getInfo().simplex_iteration_count
            if code == LPStatus.OPTIMAL:
                solution = h.getSolution()
                x[i] = beta * np.asarray(solution.col_value) / s
                y[i] = 0.0
                # HiGHS: <= 0 on active upper bounds; the scaled rows' multipliers are r y.
                y[i, rows] = -np.asarray(solution.row_dual) / r
                objective[i] = c[i] @ x[i]
        out = LPSolution(x=x, y=y, objective=objective, status=status, iterations=iterations)
        if single:
            out = LPSolution(x=x[0], y=y[0], objective=objective[0], status=status[0],
                             iterations=iterations[0])
        return out
