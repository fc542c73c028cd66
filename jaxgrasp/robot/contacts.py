"""Contacts of a hand posture on an object: the core's `Contacts` from (hand, q, object).

For each chosen fingertip (a sphere of radius R_t centred at c(q)):
  * the object's closest surface point s to c and its outward normal n_out;
    the contact position is s and the contact normal n = -n_out (into the
    object, as the core expects), with t1 = frames.default_tangent(n);
  * the fingertip's signed distance to the surface, sd = SDF(c) - R_t
    (negative: penetration), which the posture search penalises;
  * the contact point on the fingertip, p_f = c - R_t n_out, held fixed in
    the fingertip body: its Jacobian rows d p_f / dq (mj_jac's jacp) and, for
    the soft finger, the spin row n . omega (jacr), and dJ/dq of the position
    rows (the (26) term; closed form, `hand.point_jacobian_dq`);
  * curvature 1/rad at s (0 on flat faces), rad of (9).
Everything is expressed in the object frame (origin at the estimated CM), the
frame of the core's grasp problem. Poses are (position (3,), quaternion
w, x, y, z (4,)) of the hand's MJCF world frame and of the object frame in a
common world frame; both default to identity (the hand MJCF is already in the
object frame, as the Table II stand-in is).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxgrasp.core import frames, rews
from jaxgrasp.core import settings as settings_lib
from jaxgrasp.core.settings import TABLE2
from jaxgrasp.robot import objects
from jaxgrasp.robot import hand as hand_lib
from jaxgrasp.core.types import (ContactModel, Contacts, Formulation, GraspProblem, NmuFriction,
                                 chain_indices)


class Pose(NamedTuple):
    """position (3,) [m] and unit quaternion (w, x, y, z) (4,) of a frame in the world."""

    position: jax.Array
    quat: jax.Array


IDENTITY = Pose(np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]))


def quat_to_matrix(quat):
    """Rotation matrix (3, 3) of a unit quaternion (w, x, y, z)."""
    w, x, y, z = quat / jnp.linalg.norm(quat)
    return jnp.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


class PostureContacts(NamedTuple):
    """contacts: the core's Contacts (object frame); signed_distance (nc,) [m]
    fingertip surface to object surface (negative: penetration); tip_point (nc, 3)
    the contact point on each fingertip (object frame)."""

    contacts: Contacts
    signed_distance: jax.Array
    tip_point: jax.Array


def hand_to_object(hand_pose: Pose, object_pose: Pose):
    """(R, t) mapping hand-MJCF-frame points x to object-frame points R x + t."""
    r_h, r_o = quat_to_matrix(jnp.asarray(hand_pose.quat)), quat_to_matrix(jnp.asarray(object_pose.quat))
    rot = r_o.T @ r_h
    shift = r_o.T @ (jnp.asarray(hand_pose.position) - jnp.asarray(object_pose.position))
    return rot, shift


def finger_chain(hand: hand_lib.Hand, fingers: tuple) -> np.ndarray:
    """`Contacts.chain` (nc, K) of fingertips `fingers`: each finger's chain
    joints (static, from the hand), padded to the hand's longest chain K."""
    return chain_indices(hand.chain_mask[list(fingers)],
                         max(len(c) for c in hand.finger_chains))


@functools.partial(jax.jit, static_argnames=("fingers", "model"))
def posture_contacts(hand: hand_lib.Hand, q, obj, fingers: tuple, model: ContactModel,
                     hand_pose: Pose = IDENTITY, object_pose: Pose = IDENTITY) -> PostureContacts:
    """Contacts of fingertips `fingers` (static tuple of fingertip indices) at posture q
    (jitted; vmap over q and the poses for a batch)."""
    return posture_contacts_at(hand, hand_lib.kinematics(hand, q), obj, fingers, model,
                               hand_pose, object_pose)


def posture_contacts_at(hand: hand_lib.Hand, data, obj, fingers: tuple, model: ContactModel,
                        hand_pose: Pose = IDENTITY, object_pose: Pose = IDENTITY
                        ) -> PostureContacts:
    """`posture_contacts` from the posture's forward kinematics `data`
    (hand.kinematics(hand, q)), for callers that need the kinematics for more.

    Every consumer below reads this one `data`: each traced copy of the
    kinematics would get a reverse pass of its own (XLA merges forward copies,
    not those)."""
    model = ContactModel(model)
    idx = np.asarray(fingers)
    rot, shift = hand_to_object(hand_pose, object_pose)
    all_centers = hand_lib.tip_centers_at(hand, data) @ rot.T + shift     # object frame
    centers, radius = all_centers[idx], hand.tip_radius[idx]
    surface = jax.vmap(lambda c: objects.closest_point(obj, c))(centers)
    outward = surface.normal
    signed = surface.distance - radius
    tip_point_obj = centers - radius[:, None] * outward
    # Body-fixed contact points (other fingertips: their centres, unused).
    tip_point_hand = (all_centers.at[idx].set(tip_point_obj) - shift) @ rot
    local = hand_lib.world_to_local_at(hand, data, tip_point_hand)
    jacp_hand, jacr = hand_lib.point_jacobians_at(hand, data, local)
    jacp = jnp.einsum("ab,fbk->fak", rot, jacp_hand)[idx]
    jac_dq = jnp.einsum("ab,fbkl->fakl", rot,
                        hand_lib.point_jacobian_dq_at(hand, data, jacp_hand))[idx]
    normal = -outward
    if model is ContactModel.SOFT:
        spin = jnp.einsum("ca,ab,cbk->ck", normal, rot, jacr[idx])[:, None, :]
        jacobian = jnp.concatenate([jacp, spin], axis=1)
    else:
        jacobian = jacp
    points = surface.point
    rad = jax.vmap(lambda p: objects.curvature_radius(obj, p))(points)
    curvature = jnp.where(jnp.isinf(rad), 0.0, 1.0 / jnp.where(jnp.isinf(rad), 1.0, rad))
    contacts = Contacts(
        position=points, normal=normal, tangent=jax.vmap(frames.default_tangent)(normal),
        curvature=curvature, jacobian=jacobian, jacobian_dq=jac_dq,
        joint_mask=hand.finger_joints[idx], finger=jnp.asarray(idx),
        chain=jnp.asarray(finger_chain(hand, fingers)))
    return PostureContacts(contacts=contacts, signed_distance=signed, tip_point=tip_point_obj)


# grasp_problem's keyword arguments that only fill arrays of the GraspProblem
# (`grasp_data`), and those that fix its structure (the LP's shape and code).
DATA_SETTINGS = settings_lib.DATA_FIELDS
STRUCTURE_SETTINGS = settings_lib.STRUCTURE_FIELDS


def grasp_data(*, model=TABLE2.model, load: float = TABLE2.load, gravity=TABLE2.gravity,
               cm_deviation=TABLE2.cm_deviation, mu_s: float = TABLE2.mu_s,
               mu_m: float = TABLE2.mu_m, p_max_object: float = TABLE2.p_max_object,
               p_max_finger: float = TABLE2.p_max_finger) -> dict:
    """The array fields of one grasp's GraspProblem set by the settings (numpy
    and floats):
    rews (nv, 6), the distinct vertices of (3) for the load along `gravity` with
    a CM box of half-widths `cm_deviation` [m]; mu_s; mu_m (0 for FPC);
    p_max_object, p_max_finger. The defaults are the paper's Table II setting."""
    soft = ContactModel(model) is ContactModel.SOFT
    return dict(rews=rews.unique_vertices(rews.load_vertices(load, gravity, cm_deviation, xp=np)),
                mu_s=float(mu_s), mu_m=float(mu_m) if soft else 0.0,
                p_max_object=float(p_max_object), p_max_finger=float(p_max_finger))


def normal_structure(structure: dict) -> dict:
    """Every STRUCTURE_SETTINGS entry, the defaults (`settings.TABLE2`) filled
    in and each value in one spelling ("fpc" or ContactModel.FPC, 8 or 8.0),
    so that equal structures are equal static data of a compiled program."""
    full = {k: structure.get(k, getattr(TABLE2, k)) for k in STRUCTURE_SETTINGS}
    return {"model": ContactModel(full["model"]).value,
            "formulation": Formulation(full["formulation"]).value,
            "facets": int(full["facets"]),
            "nmu_friction": NmuFriction(full["nmu_friction"]).value}


def split_settings(settings: dict) -> tuple[dict, dict]:
    """(structure, data) of grasp_problem keyword arguments: the
    STRUCTURE_SETTINGS among them, and `grasp_data` of the DATA_SETTINGS.
    ValueError naming the first unknown key."""
    known = DATA_SETTINGS + STRUCTURE_SETTINGS
    unknown = sorted(set(settings) - set(known))
    if unknown:
        raise ValueError(f"problem_settings: unknown key {unknown[0]!r}; expected one of "
                         f"{', '.join(known)}")
    structure = normal_structure({k: v for k, v in settings.items() if k in STRUCTURE_SETTINGS})
    values = {k: v for k, v in settings.items() if k in DATA_SETTINGS}
    try:
        checked = settings_lib.GraspSettings(**structure, **values).checked()
    except settings_lib.SettingsError as e:
        raise ValueError(f"problem_settings: {e}") from None
    return structure, grasp_data(**{k: getattr(checked, k) for k in ("model", *values)})


def grasp_problem(contacts: Contacts, hand: hand_lib.Hand, *, model=TABLE2.model,
                  formulation=TABLE2.formulation, facets: int = TABLE2.facets,
                  nmu_friction=TABLE2.nmu_friction,
                  batch: int | None = None, with_stiffness: bool | None = None,
                  data: dict | None = None, **settings) -> GraspProblem:
    """The core's GraspProblem for contacts from a posture (batch: leading size
    of `contacts`, None for one grasp). settings: `grasp_data`'s keywords (load,
    gravity, cm_deviation, mu_s, mu_m, p_max_object, p_max_finger; defaults the
    paper's Table II setting), or data: `grasp_data`'s dict itself (its arrays
    may be traced: the search passes them so that new values compile nothing).
    tau_max and the joint stiffness K come from the hand; mu_m is used by the
    soft-finger model only. with_stiffness: attach K (for the posture offset
    (30)); default: when every joint of the hand has K > 0 (a concrete check:
    pass it explicitly when `hand` is traced)."""
    model = ContactModel(model)
    unknown = sorted(set(settings) - set(DATA_SETTINGS))
    if unknown:
        raise TypeError(f"grasp_problem: unknown setting {unknown[0]!r}; expected one of "
                        f"{', '.join(DATA_SETTINGS + STRUCTURE_SETTINGS)}")
    if data is not None and settings:
        raise TypeError("grasp_problem: pass the settings or data, not both")
    if data is None:
        data = grasp_data(model=model, **settings)
    if with_stiffness is None:
        with_stiffness = bool(np.all(np.asarray(hand.stiffness) > 0))

    def tile(a):
        a = jnp.asarray(a)
        return a if batch is None else jnp.broadcast_to(a, (batch,) + a.shape)

    return GraspProblem(
        contacts=contacts, tau_max=tile(hand.tau_max),
        **{k: tile(v) for k, v in data.items()},
        stiffness=tile(hand.stiffness) if with_stiffness else None,
        model=model, formulation=formulation, facets=facets, nmu_friction=nmu_friction)
