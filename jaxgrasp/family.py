"""Grasp families: one compiled program for every grasp of a shape class.

A grasp's LP (29) has as many variables as its contacts give (nc r - 6 + 1)
and rows that grow with its facets, contacts and joints; the formulation,
the n_mu option, the REWS vertex count and the joint count are data. A
family is what must be static, (contact model, facets, contacts), plus a
joint bucket and a vertex bucket that every grasp up to 32 joints and 9
REWS vertices shares:

- REWS vertices are padded to the bucket by repeating the last vertex: the
  collapse (min over vertices of the right-hand side, `program.collapsed_lp`)
  is unchanged by a repeated vertex, exactly.
- Joints are padded with zero Jacobian columns (zero dJ/dq, off every
  contact's chain, tau_max 1); their torque rows are switched off
  (`types.Switches.joints`): 0 <= b_pad, which never binds.
- The formulation ((29) or (6)) and `nmu_friction` become traced switches
  (`types.Switches`); (6) is (29) with its margins exactly zero, and the soft
  finger's further sign copies switched off.
- A batch is padded to a multiple of `LANES` lanes; the padding lanes are
  not solved (`solve(..., lanes=...)`).

The LP of a padded grasp, restricted to its active rows (`row_mask`), is the
LP of the grasp itself, row for row (`tests/test_family.py`), so every
result is that of the unpadded grasp. `solve_many` solves a list of grasps
of any shapes, a family chunk at a time, and yields each chunk's unpadded
per-grasp solutions as soon as it is solved.
"""

from __future__ import annotations

import dataclasses
from typing import Iterator, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from jaxgrasp.core.types import ContactModel, Formulation, GraspProblem, NmuFriction, Switches
from jaxgrasp.runtime import lanes as lane_lib

MAX_VERTICES = 9
"""REWS vertices of the smallest vertex bucket (a load with a CM box has up to 9)."""

MIN_JOINTS = 32
"""Joints of the smallest joint bucket (larger hands: the next power of two)."""

LANES = 64
"""Lanes of one family chunk: the batch every compiled program of a family is
built for (`lanes.MIN_SUB_BATCH`, so that phase 1 and the solvers' compacted
rounds reuse the same programs)."""


MIN_FACETS = 8
"""Cone facets of the smallest facet bucket (more: the next power of two)."""


@dataclasses.dataclass(frozen=True)
class Family:
    """The static shape of a grasp family: its compiled programs' key."""

    model: ContactModel
    num_contacts: int
    facets: int  # the facet bucket
    num_joints: int  # the joint bucket
    num_vertices: int  # the vertex bucket

    @property
    def label(self) -> str:
        return (f"{self.model.value} contacts={self.num_contacts} facets<={self.facets} "
                f"joints<={self.num_joints} vertices<={self.num_vertices}")


def facet_bucket(facets: int) -> int:
    """MIN_FACETS, or the power of two at or above a larger facet count."""
    return max(MIN_FACETS, lane_lib.bucket(facets))


def joint_bucket(num_joints: int) -> int:
    """MIN_JOINTS, or the power of two at or above a larger joint count."""
    return max(MIN_JOINTS, lane_lib.bucket(num_joints))


def vertex_bucket(num_vertices: int) -> int:
    """MAX_VERTICES, or the power of two at or above a larger vertex count."""
    return MAX_VERTICES if num_vertices <= MAX_VERTICES else lane_lib.bucket(num_vertices)


def family_of(problem: GraspProblem) -> Family:
    """The family of one (unbatched) grasp."""
    c = problem.contacts
    return Family(model=problem.model, num_contacts=c.num_contacts,
                  facets=facet_bucket(problem.facets), num_joints=joint_bucket(c.num_joints),
                  num_vertices=vertex_bucket(np.shape(problem.rews)[0]))


def _pad_axis(a, axis: int, size: int, value=0.0):
    width = [(0, 0)] * a.ndim
    width[axis] = (0, size - a.shape[axis])
    return np.pad(a, width, constant_values=value)


def pad(problem: GraspProblem, family: Family) -> GraspProblem:
    """One grasp as a member of `family` (numpy arrays; see the module docstring)."""
    if problem.switches is not None:
        raise ValueError("pad: the problem is already a family member")
    c = problem.contacts
    nq, nv, J = c.num_joints, np.shape(problem.rews)[0], family.num_joints
    fits = (family.model is problem.model and problem.facets <= family.facets
            and family.num_contacts == c.num_contacts and nq <= J
            and nv <= family.num_vertices)
    if not fits:
        raise ValueError(f"pad: the grasp does not fit the family {family.label}")
    host = jax.tree_util.tree_map(np.asarray, problem)
    c = host.contacts
    rews = np.concatenate([host.rews, np.repeat(host.rews[-1:], family.num_vertices - nv, 0)])
    chain = _pad_axis(c.chain, 1, J, -1)
    contacts = c.replace(
        jacobian=_pad_axis(c.jacobian, 2, J),
        jacobian_dq=_pad_axis(_pad_axis(c.jacobian_dq, 2, J), 3, J),
        joint_mask=_pad_axis(c.joint_mask, 1, J),
        chain=chain.astype(np.int32))
    stiffness = np.ones(nq) if host.stiffness is None else host.stiffness
    switches = Switches(
        conventional=np.asarray(problem.formulation is Formulation.CONVENTIONAL),
        nmu_original=np.asarray(problem.nmu_friction is NmuFriction.ORIGINAL),
        joints=np.arange(J) < nq, facets=np.asarray(problem.facets, np.int32))
    return host.replace(
        contacts=contacts, rews=rews, tau_max=_pad_axis(host.tau_max, 0, J, 1.0),
        stiffness=_pad_axis(stiffness, 0, J, 1.0), switches=switches, facets=family.facets,
        formulation=Formulation.UNCERTAIN, nmu_friction=NmuFriction.EQUIVALENT)


def row_mask(problem: GraspProblem, family: Family) -> np.ndarray:
    """The rows of the padded grasp's LP that are the grasp's own LP, in its
    order (the others never bind): (m_family,) bool."""
    nc, F = family.num_contacts, family.facets
    nq, J = problem.contacts.num_joints, family.num_joints
    soft = family.model is ContactModel.SOFT
    facets = np.tile(np.arange(F) < problem.facets, 2 if soft else 1)
    joints = np.arange(J) < nq
    block = np.concatenate([np.tile(facets, nc), joints, joints])
    if not soft:
        return np.concatenate([np.ones(nc, bool), block])
    copies = 2 ** nc
    keep = np.ones(copies, bool)
    if problem.formulation is Formulation.CONVENTIONAL:
        keep[1:] = False
    return np.concatenate([np.ones(nc, bool), (keep[:, None] & block[None, :]).reshape(-1)])


def stack(problems: Sequence[GraspProblem]) -> GraspProblem:
    """A batch (leading axis) of problems of one structure, stacked on the host
    and put on the device once."""
    host = jax.tree_util.tree_map(lambda *x: np.stack(x), *problems)
    return jax.tree_util.tree_map(jnp.asarray, host)


def groups(problems: Sequence[GraspProblem], lanes: int = LANES) -> list[tuple[Family, list[int]]]:
    """(family, input indices) chunks of at most `lanes` grasps, in the order of
    each chunk's first grasp."""
    by_family: dict[Family, list[int]] = {}
    for i, problem in enumerate(problems):
        by_family.setdefault(family_of(problem), []).append(i)
    chunks = [(fam, members[k:k + lanes]) for fam, members in by_family.items()
              for k in range(0, len(members), lanes)]
    return sorted(chunks, key=lambda chunk: chunk[1][0])


def unpad_solution(solution, problem: GraspProblem, family: Family):
    """The grasp's own `GraspSolution` from lane `solution` (unbatched) of its
    padded family batch: REWS vertices and joints cut back, the LP's duals
    and row count those of the grasp's own rows."""
    nq, nv = problem.contacts.num_joints, np.shape(problem.rews)[0]
    r = solution.readout
    readout = r.replace(
        contact_wrenches=r.contact_wrenches[:nv], joint_torques=r.joint_torques[:nq],
        vertex_joint_torques=r.vertex_joint_torques[:nv, :nq],
        torque_ratio=r.torque_ratio[:nv, :nq],
        desired_posture_offset=(None if problem.stiffness is None
                                else r.desired_posture_offset[:nq]))
    mask = row_mask(problem, family)
    lp = solution.lp.replace(y=np.asarray(solution.lp.y)[mask])
    margins = solution.margins.replace(jacobian_max=solution.margins.jacobian_max[:, :nq])
    return solution.replace(readout=readout, lp=lp, margins=margins,
                            num_rows=np.asarray(int(mask.sum())))


def unpad_sensitivity(sens, problem: GraspProblem):
    """A grasp's own `sensitivity.Sensitivity` from its padded family member's:
    d rho*/d w_vl of the repeated last vertex summed back into it, the
    padding joints' d rho*/d tau_max cut."""
    nq, nv = problem.contacts.num_joints, np.shape(problem.rews)[0]
    rews = np.asarray(sens.rews)
    rews = np.concatenate([rews[:nv - 1], rews[nv - 1:].sum(axis=0, keepdims=True)])
    return sens.replace(rews=rews, tau_max=np.asarray(sens.tau_max)[:nq])


def solve_many(problems: Sequence[GraspProblem], solver=None, *, lanes: int = LANES,
               sensitivities: bool = False) -> Iterator[tuple[list[int], list]]:
    """Solve grasps of any shapes, one family chunk at a time.

    Yields (indices, solutions) per chunk, as soon as it is solved: the input
    positions of its grasps and, for each, its own unbatched `GraspSolution`
    (or, with `sensitivities`, a (GraspSolution, Sensitivity) pair). Every
    chunk of a family runs the same compiled programs, whatever its grasps'
    joint and vertex counts, formulations and n_mu options.
    """
    for family, members in groups(problems, lanes):
        yield members, solve_chunk(problems, family, members, solver, lanes=lanes,
                                   sensitivities=sensitivities)


def solve_chunk(problems: Sequence[GraspProblem], family: Family, members: Sequence[int],
                solver=None, *, lanes: int = LANES, sensitivities: bool = False) -> list:
    """The unbatched solutions (`solve_many`) of problems[i] for i in `members`,
    at most `lanes` grasps of `family`, solved as one padded batch."""
    from jaxgrasp.sensitivity import sensitivity_at_batch
    from jaxgrasp.solve import solve

    padded = [pad(problems[i], family) for i in members]
    active = np.arange(lanes) < len(padded)
    batch = stack(padded + [padded[0]] * (lanes - len(padded)))
    solution = solve(batch, solver=solver, lanes=active)
    if sensitivities:
        sens = sensitivity_at_batch(batch, solution.lp.x, solution.lp.y,
                                    jnp.asarray(solution.status))
        sens = jax.tree_util.tree_map(np.asarray, sens)
    host = jax.tree_util.tree_map(np.asarray, solution)
    out = []
    for k, i in enumerate(members):
        one = unpad_solution(host[k], problems[i], family)
        if sensitivities:
            one = (one, unpad_sensitivity(
                jax.tree_util.tree_map(lambda a: a[k], sens), problems[i]))
        out.append(one)
    return out
