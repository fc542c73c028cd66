"""jaxgrasp: grasp input optimisation under contact-position and object-information uncertainty.

Implements LP (29) of "Grasp input optimization taking contact position and
object information uncertainties into consideration" (and the conventional (6))
for frictional point contacts and soft fingers, batched and differentiable in JAX.
"""

import os as _os

# XLA:CPU's concurrency-optimised scheduler was seen to deadlock (all threads
# idle, the result never ready) on batched while-loops whose operands exceed
# about 1 MB, e.g. 16 soft-finger LPs of 3525 x 15, on this 2-core machine
# (jax 0.10.2). The flag must be set before JAX creates its CPU client.
_XLA_FLAG = "--xla_cpu_enable_concurrency_optimized_scheduler=false"
if _XLA_FLAG.split("=")[0] not in _os.environ.get("XLA_FLAGS", ""):
    _os.environ["XLA_FLAGS"] = (_os.environ.get("XLA_FLAGS", "") + " " + _XLA_FLAG).strip()

from .lp import IPM, PDHG, HiGHS, LPSolution, LPStatus  # noqa: E402
from .solve import GraspSolution, solve  # noqa: E402
from .types import (LP, ContactModel, Contacts, Formulation, GraspProblem, NmuFriction,  # noqa: E402
                    Status)

__version__ = "0.1.0"

__all__ = [
    "LP", "ContactModel", "Contacts", "Formulation", "GraspProblem", "GraspSolution",
    "HiGHS", "IPM", "PDHG", "LPSolution", "LPStatus", "NmuFriction", "Status", "solve",
]
