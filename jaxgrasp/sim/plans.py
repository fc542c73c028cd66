"""Planned grasp inputs and the simulated trials that check them: the link
from LP (29) / (6) to `jaxgrasp.sim.simulate`, shared by the Fig. 7 experiment
(`jaxgrasp.paper.fig7`) and the `--simulate` check of rank and search survivors
(`jaxgrasp.sim.survivors`).

`plan` solves the LP at a posture and returns the desired posture offset of
(30) with the planned normal forces; `scene_for` and `perturbation_of` build
the trial scene and the perturbations from the same grasp settings.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from jaxgrasp.core.settings import TABLE2
from jaxgrasp.core.types import Status
from jaxgrasp.robot import contacts as contacts_lib
from jaxgrasp.sim import simulate
from jaxgrasp.solve import solve


@dataclasses.dataclass(frozen=True)
class Plan:
    """The planned inputs of one formulation: status, rho*, the desired posture
    offset of (30) (None unless solved) and the planned internal normal forces."""

    formulation: str
    status: Status
    rho: float | None
    offset: np.ndarray | None
    normal: np.ndarray | None


def plan(hand, obj, q, fingers, settings: dict, formulation: str, solver=None,
         object_pose=contacts_lib.IDENTITY) -> Plan:
    """Solve (29) or (6) at posture q; the offset q_d - q of (30) and the normal
    components of the internal contact forces E gamma*."""
    touch = contacts_lib.posture_contacts(hand, jnp.asarray(q), obj, fingers, settings["model"],
                                          object_pose=object_pose)
    problem = contacts_lib.grasp_problem(touch.contacts, hand,
                                         **{**settings, "formulation": formulation},
                                         with_stiffness=True)
    solution = solve(problem, solver=solver)
    status = solution.statuses[0]
    if status not in (Status.GRASPABLE, Status.CANNOT_GRASP):
        return Plan(formulation, status, None, None, None)
    internal = np.asarray(solution.readout.internal_wrenches)[:, :3]
    normal = np.sum(internal * np.asarray(touch.contacts.normal), axis=1)
    return Plan(formulation, status, float(solution.rho),
                np.asarray(solution.readout.desired_posture_offset), normal)


@functools.partial(jax.jit, static_argnames=("fingers", "model"))
def _posture_contacts_batch(hand, qs, obj, fingers, model, object_pose):
    return jax.vmap(lambda q: contacts_lib.posture_contacts(
        hand, q, obj, fingers, model, object_pose=object_pose).contacts)(qs)


def plan_many(hand, obj, qs, fingers, settings: dict, formulation: str, solver=None,
              object_pose=contacts_lib.IDENTITY) -> list[Plan]:
    """`plan` for every posture of qs (B, nq) at once: the contacts vmapped, one
    batched `solve` (padded to a lane bucket, `lanes.batch_size`, so that batches
    of similar sizes share programs). Equal to B calls of `plan`."""
    from jaxgrasp.runtime import lanes as lane_lib

    qs = np.atleast_2d(np.asarray(qs, float))
    n = qs.shape[0]
    if n == 0:
        return []
    size = lane_lib.batch_size(n)
    padded = np.concatenate([qs, np.repeat(qs[:1], size - n, axis=0)])
    contacts = _posture_contacts_batch(hand, jnp.asarray(padded), obj, tuple(fingers),
                                       settings["model"], object_pose)
    problem = contacts_lib.grasp_problem(contacts, hand, batch=size,
                                         **{**settings, "formulation": formulation},
                                         with_stiffness=True)
    solution = solve(problem, solver=solver, lanes=np.arange(size) < n)
    internal = np.asarray(solution.readout.internal_wrenches)[..., :3]
    normal = np.sum(internal * np.asarray(contacts.normal), axis=-1)
    offsets = np.asarray(solution.readout.desired_posture_offset)
    out = []
    for i, status in enumerate(solution.statuses[:n]):
        if status not in (Status.GRASPABLE, Status.CANNOT_GRASP):
            out.append(Plan(formulation, status, None, None, None))
        else:
            out.append(Plan(formulation, status, float(np.asarray(solution.rho)[i]),
                            offsets[i], normal[i]))
    return out


def fingertip_bodies(hand, fingers) -> tuple:
    """The fingertip body names of `fingers` (their contact forces are reported)."""
    return tuple(hand.mj.body(b).name for b in np.asarray(hand.tip_body)[list(fingers)])


def perturbation_of(settings: dict) -> simulate.Perturbation:
    """Trial perturbations within the grasp settings' P_max and CM box."""
    return simulate.Perturbation(p_max=settings.get("p_max_object", TABLE2.p_max_object),
                                 cm_box=tuple(settings.get("cm_deviation", (0.0,) * 3)))


def scene_for(hand, hand_xml: str, obj, fingers, settings: dict, model: str,
              schedule: simulate.Schedule, collide: str,
              object_pose=contacts_lib.IDENTITY) -> simulate.Scene:
    """The trial scene of grasp settings (keyword arguments of
    contacts.grasp_problem) for one contact model."""
    if tuple(settings.get("gravity", TABLE2.gravity)) != TABLE2.gravity:
        raise ValueError("gravity: the simulated scene lifts against -y; expected 0,-1,0")
    return simulate.build_scene(hand_xml, obj, hand.joint_names, fingertip_bodies(hand, fingers),
                                model=model, load=settings.get("load", TABLE2.load),
                                mu_s=settings.get("mu_s", TABLE2.mu_s),
                                mu_m=settings.get("mu_m", TABLE2.mu_m),
                                timestep=schedule.timestep, collide=collide,
                                object_pose=(np.asarray(object_pose.position),
                                             np.asarray(object_pose.quat)))
