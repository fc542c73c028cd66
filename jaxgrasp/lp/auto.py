"""The default batch solver: per LP shape, the fastest solver that met the accuracy
target in experiments/bench_pipeline.py (rho* within 1e-6 relative of HiGHS and
HiGHS's status on every LP).

Measured on this project's 2-core CPU (docs/results.md, "Performance"): for FPC grasp LPs
(51 x 4 with three contacts, 60 x 7 with four) the batched float64 IPM with polish
is 2.5-5x HiGHS at 1e-13 with every status equal; for soft-finger LPs (579 x 7,
the sign-enumerated |phi| rows) HiGHS one LP at a time is faster than every
batched solver here (the IPM: 0.6x, and 4 of 1000 statuses differ), so those go
to HiGHS. On an H100 (README) the float64 IPM is the fastest solver that meets
the target on FPC LPs: 2.0 M LPs/s at B = 10^5 for three contacts, 0.93 M for
four, against 0.16 M for PDHG and 1226 for MPAX; the soft-finger case was not
measured there.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..types import LP
from .highs import HiGHS
from .ipm import IPM
from .solution import LPSolution


@dataclasses.dataclass(frozen=True)
class Auto:
    """IPM for LPs of at most `ipm_rows` rows, HiGHS above (module docstring)."""

    ipm_rows: int = 256
    name: str = "auto"

    def choose(self, lp: LP):
        return IPM() if np.shape(lp.A)[-2] <= self.ipm_rows else HiGHS()

    def solve(self, lp: LP, mask=None, x0=None, y0=None, lower=None, upper=None) -> LPSolution:
        return self.choose(lp).solve(lp, mask=mask, x0=x0, y0=y0, lower=lower, upper=upper)
