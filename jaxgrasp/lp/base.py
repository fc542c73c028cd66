"""The solver protocol: what `jaxgrasp.solve` and the sensitivities ask of an
LP solver. Every solver of this package is an immutable (frozen dataclass)
configuration object that meets `Solver`; some meet the narrower protocols
too. A user's solver needs only `Solver`."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from jaxgrasp.core.types import LP
from .solution import LPSolution


@runtime_checkable
class Solver(Protocol):
    """Solves one LP  min c.x s.t. A x <= b  (x free, or within lower/upper), or
    a batch of them with a leading axis. mask (batch,): the lanes to solve
    (the others come back NOT_CONVERGED); x0, y0: a warm start the solver may
    ignore. `name` is what the CLI's --solver calls it and what a solution's
    `solver` field reports."""

    name: str

    def solve(self, lp: LP, mask=None, x0=None, y0=None, lower=None,
              upper=None) -> LPSolution: ...


@runtime_checkable
class ChoosingSolver(Solver, Protocol):
    """A solver that hands each LP shape to another solver (`Auto`)."""

    def choose(self, lp: LP) -> Solver: ...


@runtime_checkable
class LaneSolver(Solver, Protocol):
    """A solver written in JAX for one lane, so that jit, vmap and the
    envelope-theorem gradients of `lp.value` trace through it (IPM, PDHG).
    Other solvers run there through a host callback."""

    def solve_lane(self, lp: LP, lower=None, upper=None) -> LPSolution: ...


def chosen(solver: Solver, lp: LP) -> Solver:
    """The solver that will solve `lp`: `solver` itself unless it chooses one."""
    return solver.choose(lp) if isinstance(solver, ChoosingSolver) else solver
