"""LP solvers behind one interface: `solver.solve(lp) -> LPSolution`.

An `LP` (jaxgrasp.types) is min c.x s.t. A x <= b with x free, either one
problem (c (n,), A (m, n), b (m,)) or a batch with a leading axis. Solvers are
immutable configuration objects; `SOLVERS` maps the CLI names to them.
"""

from .highs import HiGHS
from .ipm import IPM
from .pdhg import PDHG
from .solution import LPSolution, LPStatus

# "auto": the fastest solver that met the accuracy target (rho* within 1e-6
# relative of HiGHS, the same status on every LP) in experiments/bench_pipeline.py:
# the batched float64 IPM with polish (README, "Performance").
SOLVERS = {"highs": HiGHS, "pdhg": PDHG, "ipm": IPM, "auto": IPM}


def get_solver(name: str):
    """The solver registered under `name` (CLI --solver), default-configured."""
    try:
        return SOLVERS[name]()
    except KeyError:
        raise ValueError(f"solver: expected one of {sorted(SOLVERS)}, got {name!r}") from None


__all__ = ["IPM", "PDHG", "HiGHS", "LPSolution", "LPStatus", "SOLVERS", "get_solver"]
