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
from .solution import LPSolution, LPStatus


@dataclasses.dataclass(frozen=True)
class Auto:
    """On a GPU the fused IPM for LPs the kernel takes; else the IPM for LPs of
    at most `ipm_rows` rows, HiGHS above (module docstring). settle: the lanes a
    batched solver leaves NOT_CONVERGED are solved again by HiGHS (the float64
    reference, whose answers are final), so that every status is final; the
    solution's `settled` marks them."""

    ipm_rows: int = 256
    settle: bool = True
    name: str = "auto"

    def choose(self, lp: LP, backend: str | None = None):
        """The solver for LPs of lp's shape on `backend` (default JAX's)."""
        m, n = np.shape(lp.A)[-2:]
        if (backend or jax.default_backend()) == "gpu" and fits(m, n):
            return FusedIPM()
        return IPM() if m <= self.ipm_rows else HiGHS()

    def solve(self, lp: LP, mask=None, x0=None, y0=None, lower=None, upper=None) -> LPSolution:
        chosen = self.choose(lp)
        out = chosen.solve(lp, mask=mask, x0=x0, y0=y0, lower=lower, upper=upper)
        if not self.settle or getattr(chosen, "answers_are_final", False):
            return out
        return settle(lp, out, mask, lower, upper)


def settle(lp: LP, out: LPSolution, mask=None, lower=None, upper=None) -> LPSolution:
    """`out` with its NOT_CONVERGED lanes (of those in `mask`) solved again by
    HiGHS; `settled` (bool per lane) marks them. Only those lanes travel to the
    host (gathered on the device)."""
    import jax.numpy as jnp

    status = np.asarray(out.status)
    active = np.ones(status.shape, bool) if mask is None else \
        np.asarray(mask, bool).reshape(status.shape)
    left = active & (status == LPStatus.NOT_CONVERGED)
    settled = left.copy()
    if not left.any():
        return dataclasses.replace(out, settled=settled)
    if status.ndim == 0:
        again = HiGHS().solve(lp, lower=lower, upper=upper)
        return dataclasses.replace(again, settled=settled)
    index = np.flatnonzero(left)

    def lanes(a):
        if a is None or np.ndim(a) < 2:
            return a
        return np.asarray(jnp.take(jnp.asarray(a), jnp.asarray(index), axis=0))

    again = HiGHS().solve(LP(c=lanes(lp.c), A=lanes(lp.A), b=lanes(lp.b)),
                          lower=lanes(lower), upper=lanes(upper))

    def put(field, value):
        whole = jnp.asarray(field)
        return whole.at[jnp.asarray(index)].set(jnp.asarray(value, whole.dtype))

    return dataclasses.replace(
        out, x=put(out.x, again.x), y=put(out.y, again.y),
        objective=put(out.objective, again.objective), status=put(out.status, again.status),
        iterations=put(out.iterations, again.iterations), settled=settled)
