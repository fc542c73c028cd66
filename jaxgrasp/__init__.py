"""jaxgrasp: grasp input optimisation under contact-position and object-information uncertainty.

Implements LP (29) of "Grasp input optimization taking contact position and
object information uncertainties into consideration" (and the conventional (6))
for frictional point contacts and soft fingers, batched and differentiable in JAX.
"""

from .lp import HiGHS, LPSolution, LPStatus
from .solve import GraspSolution, solve
from .types import (LP, ContactModel, Contacts, Formulation, GraspProblem, NmuFriction,
                    Status)

__version__ = "0.1.0"

__all__ = [
    "LP", "ContactModel", "Contacts", "Formulation", "GraspProblem", "GraspSolution",
    "HiGHS", "LPSolution", "LPStatus", "NmuFriction", "Status", "solve",
]
