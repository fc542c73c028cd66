"""The default batch solver: per LP shape and backend, the fastest solver that met the
accuracy target in experiments/bench_pipeline.py (rho* within 1e-6 relative of HiGHS
and HiGHS's status on every LP).

Measured (docs/benchmarks.md):
- on this project's 2-core CPU, for FPC grasp LPs (51 x 4 with three contacts,
  60 x 7 with four) the batched float64 IPM with polish is 2.5-5x HiGHS at 1e-13
  with every status equal; for soft-finger LPs (579 x 7, the sign-enumerated
  |phi| rows) HiGHS one LP at a time is faster than every batched solver (the
  IPM: 0.6x), so those go to HiGHS. The fused kernel runs interpreted on a CPU,
  slower than the IPM's XLA loop (0.86x at 256 LPs), so it is not chosen there;
- on an H100, the fused IPM (`FusedIPM`) at B = 10^5 ran 7.69 M FPC
  three-contact LPs/s (its whole-solve kernel) against the IPM's 2.53 M,
  3.44 M four-contact against 1.69 M, and 0.46 M soft-finger three-contact
  LPs/s (its iteration kernel) against 0.14 M, every status HiGHS's; so on a
  GPU every LP the kernel takes goes to it, and larger ones to the IPM (FPC)
  or HiGHS (soft), as on the CPU.
"""

from __future__ import annotations

import dataclasses

import jax
import numpy as np

from jaxgrasp.core.types import LP
from .fused import FusedIPM, fits
from .highs import HiGHS
from .ipm import IPM
from .solution import LPSolution


@dataclasses.dataclass(frozen=True)
class Auto:
    """On a GPU the fused IPM for LPs the kernel takes; else the IPM for LPs of
    at most `ipm_rows` rows, HiGHS above (module docstring)."""

    ipm_rows: int = 256
    name: str = "auto"

    def choose(self, lp: LP, backend: str | None = None):
        """The solver for LPs of lp's shape on `backend` (default JAX's)."""
        m, n = np.shape(lp.A)[-2:]
        if (backend or jax.default_backend()) == "gpu" and fits(m, n):
            return FusedIPM()
        return IPM() if m <= self.ipm_rows else HiGHS()

    def solve(self, lp: LP, mask=None, x0=None, y0=None, lower=None, upper=None) -> LPSolution:
        return self.choose(lp).solve(lp, mask=mask, x0=x0, y0=y0, lower=lower, upper=upper)
