"""LP solvers behind one interface: `solver.solve(lp) -> LPSolution`.

An `LP` (jaxgrasp.core.types) is min c.x s.t. A x <= b with x free, either one
problem (c (n,), A (m, n), b (m,)) or a batch with a leading axis. Solvers are
immutable configuration objects; `SOLVERS` maps the CLI names to them.
"""

from .auto import Auto
from .base import ChoosingSolver, LaneSolver, Solver
from .fused import FusedIPM
from .highs import HiGHS
from .ipm import IPM
from .pdhg import PDHG
from .solution import LPSolution, LPStatus

# "auto": per LP shape, the fastest solver that met the accuracy target in
# experiments/bench_pipeline.py (auto.py; docs/benchmarks.md).
SOLVERS = {"highs": HiGHS, "pdhg": PDHG, "ipm": IPM, "fused-ipm": FusedIPM, "auto": Auto}


def get_solver(name: str, field: str = "solver"):
    """The solver registered under `name` (CLI --solver), default-configured.

    An unknown name raises ValueError naming `field` (the option or config
    field it came from) and the registered names.
    """
    try:
        return SOLVERS[name]()
    except KeyError:
        raise ValueError(f"{field}: expected one of {sorted(SOLVERS)}, got {name!r}") from None


__all__ = ["Auto", "ChoosingSolver", "FusedIPM", "HiGHS", "IPM", "LPSolution", "LPStatus", "LaneSolver",
           "PDHG", "SOLVERS", "Solver", "get_solver"]
