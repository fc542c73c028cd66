"""The per-trial object of a simulated trial as model fields, computed as arrays
(numpy or JAX, one trial; vmapped over trials outside), so that one compiled
scene serves every trial without building an `MjModel` per trial.

A trial changes the object's weight w [N] (mass w / g, principal inertia
scaled by w / load from the nominal load) and its centre of mass (the body's
`ipos` moved by the CM offset c in the object frame). MuJoCo's `mj_setConst`
then re-derives constants from the masses at qpos0; for a free body those of
the object follow in closed form from its 6x6 joint-space inertia, since the
object is a tree of its own (no coupling to the hand in M):

  free-joint coordinates: translation v in the world frame, rotation w in the
  body frame (R: the body's orientation at qpos0, Ri: its principal frame),
  CM velocity v - R [c]x w, so that

    M = [[ m I,        -m R [c]x          ],
         [ (.)^T,   I_c + m [c]x^T [c]x   ]],   I_c = Ri diag(inertia) Ri^T,

  * dof_M0          = diag(M) + armature;
  * dof_invweight0  = the means of the translational and rotational diagonals of M^-1;
  * body_invweight0 = (1 / m, mean diag(I_c^-1)): J M^-1 J^T with J the Jacobian of
    the CM velocity and the world angular velocity is block-diagonal there;
  * body_subtreemass: the object's mass, and the world's sum of all masses.

`TRIAL_FIELDS` are the fields written; tests/test_simulate.py compares them
with `mj_setConst` on models compiled with the same values. Two further fields
that `mj_setConst` moves with the CM (dof_length of the rotational dofs, the
body's bounding-volume boxes) are not read by MJX's dynamics and are kept.
"""

from __future__ import annotations

import dataclasses

import numpy as np

GRAVITY = 9.81
TRIAL_FIELDS = ("body_mass", "body_inertia", "body_ipos", "body_invweight0", "body_subtreemass",
                "dof_invweight0", "dof_M0")


@dataclasses.dataclass(frozen=True)
class ObjectBase:
    """What the per-trial fields are derived from: the scene model's arrays of
    `TRIAL_FIELDS`, the object's body and first dof, its orientation R and
    principal frame Ri at qpos0, its nominal CM, principal inertia and load [N],
    and the armature of its six dofs."""

    fields: dict
    body: int
    dof: int
    rotation: np.ndarray
    principal: np.ndarray
    base_ipos: np.ndarray
    base_inertia: np.ndarray
    load: float
    armature: np.ndarray

    @classmethod
    def of(cls, model, body: int, load: float) -> "ObjectBase":
        import mujoco

        def matrix(quat):
            out = np.zeros(9)
            mujoco.mju_quat2Mat(out, np.asarray(quat, float))
            return out.reshape(3, 3)

        dof = int(model.body_dofadr[body])
        return cls(fields={f: np.array(getattr(model, f), float) for f in TRIAL_FIELDS},
                   body=int(body), dof=dof, rotation=matrix(model.body_quat[body]),
                   principal=matrix(model.body_iquat[body]),
                   base_ipos=np.array(model.body_ipos[body], float),
                   base_inertia=np.array(model.body_inertia[body], float), load=float(load),
                   armature=np.array(model.dof_armature[dof:dof + 6], float))


def _cross_matrix(c, xp):
    z = xp.zeros_like(c[0])
    return xp.stack([xp.stack([z, -c[2], c[1]]), xp.stack([c[2], z, -c[0]]),
                     xp.stack([-c[1], c[0], z])])


def joint_inertia(base: ObjectBase, weight, cm_offset, xp=np):
    """(6, 6) joint-space inertia of the object's free joint at qpos0 (module
    docstring), for a weight [N] and CM offset [m] in the object frame."""
    mass = weight / GRAVITY
    principal = xp.asarray(base.principal)
    inertia_c = principal @ xp.diag(xp.asarray(base.base_inertia) * (weight / base.load)) \
        @ principal.T
    c = xp.asarray(base.base_ipos) + cm_offset
    cx = _cross_matrix(c, xp)
    coupling = -mass * xp.asarray(base.rotation) @ cx
    top = xp.concatenate([mass * xp.eye(3), coupling], axis=1)
    bottom = xp.concatenate([coupling.T, inertia_c + mass * cx.T @ cx], axis=1)
    return xp.concatenate([top, bottom], axis=0)


def trial_fields(base: ObjectBase, weight, cm_offset, xp=np) -> dict:
    """The model fields `TRIAL_FIELDS` of one trial (module docstring); xp is numpy
    or jax.numpy (vmap the JAX version over trials)."""
    b, d = base.body, base.dof
    mass = weight / GRAVITY
    inertia = xp.asarray(base.base_inertia) * (weight / base.load)
    m6 = joint_inertia(base, weight, cm_offset, xp)
    inverse = xp.linalg.inv(m6)
    diag_inv = xp.diagonal(inverse)
    invweight_dof = xp.concatenate([xp.full(3, xp.mean(diag_inv[:3])),
                                    xp.full(3, xp.mean(diag_inv[3:]))])
    invweight_body = xp.stack([1.0 / mass, xp.mean(1.0 / inertia)])
    f = {k: xp.asarray(v) for k, v in base.fields.items()}

    def put(array, index, value):
        if xp is np:
            array = array.copy()
            array[index] = value
            return array
        return array.at[index].set(value)

    nominal_mass = base.fields["body_mass"][b]
    return {
        "body_mass": put(f["body_mass"], b, mass),
        "body_inertia": put(f["body_inertia"], b, inertia),
        "body_ipos": put(f["body_ipos"], b, xp.asarray(base.base_ipos) + cm_offset),
        "body_invweight0": put(f["body_invweight0"], b, invweight_body),
        "body_subtreemass": put(put(f["body_subtreemass"], b, mass), 0,
                                f["body_subtreemass"][0] - nominal_mass + mass),
        "dof_invweight0": put(f["dof_invweight0"], slice(d, d + 6), invweight_dof),
        "dof_M0": put(f["dof_M0"], slice(d, d + 6), xp.diagonal(m6) + xp.asarray(base.armature)),
    }
