"""jaxgrasp: grasp input optimisation under contact-position and object-information uncertainty.

Implements LP (29) of "Grasp input optimization taking contact position and
object information uncertainties into consideration" (and the conventional (6))
for frictional point contacts and soft fingers, batched and differentiable in JAX.
"""

from jaxgrasp.runtime import xla_flags as _xla_flags

_xla_flags.apply()  # before JAX starts a backend: see xla_flags.py

from jaxgrasp.family import solve_many  # noqa: E402
from jaxgrasp.lp import IPM, PDHG, Auto, FusedIPM, HiGHS, LPSolution, LPStatus, Solver  # noqa: E402
from jaxgrasp.runtime.programs import enable_cache  # noqa: E402
from jaxgrasp.solve import GraspSolution, solve  # noqa: E402
from jaxgrasp.core.settings import TABLE2, GraspSettings  # noqa: E402
from jaxgrasp.core.types import (LP, ContactModel, Contacts, Formulation,  # noqa: E402
                                 GraspProblem, NmuFriction, Status)

__version__ = "0.1.0"

__all__ = [
    "Auto", "ContactModel", "Contacts", "Formulation", "FusedIPM", "GraspProblem", "GraspSettings",
    "GraspSolution", "HiGHS", "IPM", "LP", "LPSolution", "LPStatus", "NmuFriction", "PDHG",
    "Solver", "Status", "TABLE2", "enable_cache", "solve", "solve_many",
]
