"""A provisional three-finger hand in plain JAX, for the Table II layout only.

The paper's Kanazawa Hand has unpublished kinematics (NOTES.md). Until the
calibrated MJCF stand-in arrives, Table II runs on this hand: three identical
fingers, each a swing joint about +y at its base (proximal, 0.805 N m) and two
flexion joints (0.232 N m) with links L1, L2, the fingertip point at the end
of the distal link. Finger i's base sits above (+y) and outside its contact,
in the vertical plane through the object axis and the contact.

Its rho values are NOT the paper's hand's; only the FPC "proposed" internal
forces of Table II are hand-independent (NOTES.md).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from .types import ContactModel, Contacts

Y = jnp.array([0.0, 1.0, 0.0])
TAU_MAX_FINGER = (0.805, 0.232, 0.232)  # proximal, then the others (Table I)


def rotation_about(axis, angle):
    """Rodrigues rotation matrix about a unit axis."""
    k = jnp.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]],
                   [-axis[1], axis[0], 0.0]])
    return jnp.eye(3) + jnp.sin(angle) * k + (1.0 - jnp.cos(angle)) * k @ k


@dataclasses.dataclass(frozen=True)
class Finger:
    """base (3,) position; outward (3,) horizontal unit vector from the object
    axis toward the base; link lengths [m]."""

    base: tuple
    outward: tuple
    link1: float = 0.04
    link2: float = 0.03

    def frame(self, q0):
        """World rotation of the finger's plane frame (x inward, y up, z = x cross y)."""
        x = -jnp.asarray(self.outward)
        frame0 = jnp.stack([x, Y, jnp.cross(x, Y)], axis=1)
        return rotation_about(Y, q0) @ frame0

    def tip(self, q):
        """Fingertip position (3,) for the finger's joint angles q (3,)."""
        R = self.frame(q[0])
        d1 = jnp.array([jnp.sin(q[1]), -jnp.cos(q[1]), 0.0])
        d2 = jnp.array([jnp.sin(q[1] + q[2]), -jnp.cos(q[1] + q[2]), 0.0])
        return jnp.asarray(self.base) + R @ (self.link1 * d1 + self.link2 * d2)

    def distal_rotation(self, q):
        """World orientation of the distal link (3, 3)."""
        return self.frame(q[0]) @ rotation_about(jnp.array([0.0, 0.0, 1.0]), q[1] + q[2])

    def axes(self, q):
        """World joint axes (3, 3), one column per joint: +y, then the flexion axis twice."""
        z = self.frame(q[0])[:, 2]
        return jnp.stack([Y, z, z], axis=1)

    def reach(self, target, elbow=1.0):
        """Closed-form joint angles putting the tip at `target` (q0 = 0)."""
        rel = np.asarray(target) - np.asarray(self.base)
        x = float(rel @ -np.asarray(self.outward))
        y = float(rel[1])
        d2 = x * x + y * y
        c2 = (d2 - self.link1**2 - self.link2**2) / (2 * self.link1 * self.link2)
        if abs(c2) > 1:
            raise ValueError(f"finger cannot reach {target}: distance {np.sqrt(d2):.4f} m")
        q2 = elbow * np.arccos(c2)
        q1 = np.arctan2(x, -y) - np.arctan2(self.link2 * np.sin(q2),
                                             self.link1 + self.link2 * np.cos(q2))
        return np.array([0.0, q1, q2])


@dataclasses.dataclass(frozen=True)
class ProvisionalHand:
    """Fingers in joint order (3 joints each, finger-major)."""

    fingers: tuple

    @property
    def num_joints(self) -> int:
        return 3 * len(self.fingers)

    @property
    def tau_max(self):
        return np.tile(TAU_MAX_FINGER, len(self.fingers))

    def tips(self, q):
        """(nf, 3) fingertip positions for the hand's joint vector q (3 nf,)."""
        return jnp.stack([f.tip(q[3 * i:3 * i + 3]) for i, f in enumerate(self.fingers)])

    def jacobian(self, q, normals, model: ContactModel):
        """Contact Jacobians (nf, r, nq): tip velocity rows, and n . omega (soft)."""
        nf = len(self.fingers)
        position_rows = jax.jacfwd(self.tips)(q)  # (nf, 3, nq)
        if model is ContactModel.FPC:
            return position_rows
        omega = jnp.zeros((nf, 3, self.num_joints))
        for i, f in enumerate(self.fingers):
            omega = omega.at[i, :, 3 * i:3 * i + 3].set(f.axes(q[3 * i:3 * i + 3]))
        spin = jnp.einsum("ca,cak->ck", normals, omega)[:, None, :]
        return jnp.concatenate([position_rows, spin], axis=1)

    def contacts(self, q, normals, curvature, model: ContactModel, tangents) -> Contacts:
        """Contacts at the fingertips for posture q, with dJ/dq by forward-mode AD."""
        q = jnp.asarray(q)
        normals = jnp.asarray(normals)
        jac = self.jacobian(q, normals, model)
        jac_dq = jax.jacfwd(lambda qq: jax.jacfwd(self.tips)(qq))(q)  # (nf, 3, nq, nq)
        nf = len(self.fingers)
        mask = np.kron(np.eye(nf), np.ones((1, 3)))
        return Contacts(position=self.tips(q), normal=normals, tangent=jnp.asarray(tangents),
                        curvature=jnp.asarray(curvature), jacobian=jac, jacobian_dq=jac_dq,
                        joint_mask=jnp.asarray(mask), finger=jnp.arange(nf))


def hand_for_contacts(positions, base_radius=0.06, base_height=0.04):
    """A provisional finger per contact, its base outward and above the contact."""
    fingers = []
    for p in np.asarray(positions):
        outward = np.array([p[0], 0.0, p[2]])
        outward /= np.linalg.norm(outward)
        base = base_radius * outward + np.array([0.0, p[1] + base_height, 0.0])
        fingers.append(Finger(base=tuple(base), outward=tuple(outward)))
    return ProvisionalHand(fingers=tuple(fingers))
