"""Inverse kinematics: fingertip-centre targets to a posture (Levenberg-Marquardt, JAX).

For one grasp: the active fingertips' sphere centres must reach `targets`
(world frame, metres); joints that move no active fingertip stay at q0. Each
iteration solves the damped normal equations (J^T J + lam D) dq = -J^T r over
the free joints, projects q onto the joint ranges, and accepts the step only
if the residual drops (then lam /= 3, else lam *= 4; D = diag(J^T J), lam
kept in [1e-9, 1e8]). A fixed number of
iterations keeps the kernel vmappable and reverse-differentiable (unrolled).

`IKResult.converged` is True only when every active target is met within
`tol` (default 1e-7 m): an unreachable target reports failure with its
residual instead of a bad posture.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxgrasp.robot import hand as hand_lib

DEFAULT_TOL = 1e-7  # [m] worst fingertip-centre error accepted as "reached"
# Damping floors keep every step's system regular (singular postures, joints
# that move no target), also for reverse-mode differentiation through the loop.
MIN_DAMPING = 1e-9
ABS_DAMPING = 1e-12  # [m^2]


class IKResult(NamedTuple):
    """q (nq,) the posture; error (nf,) |tip centre - target| [m] (0 for inactive
    fingertips); converged: every active error <= tol."""

    q: jax.Array
    error: jax.Array
    converged: jax.Array


def tip_targets(hand: hand_lib.Hand, points, outward_normals):
    """Fingertip-centre targets (nf, 3) touching surface points (nf, 3):
    centre = point + radius * outward normal of the object there."""
    return points + hand.tip_radius[:, None] * outward_normals


def free_joints(hand: hand_lib.Hand, active):
    """(nq,) 1 for joints that move at least one active fingertip."""
    return (jnp.asarray(active, dtype=hand.finger_joints.dtype) @ hand.finger_joints > 0)


def solve_ik(hand: hand_lib.Hand, targets, active, q0, *, iterations: int = 60,
             damping: float = 1e-3, tol: float = DEFAULT_TOL) -> IKResult:
    """Posture putting the active fingertip centres at `targets` (nf, 3).

    active (nf,) bool; q0 (nq,) start and value of the joints left free of
    targets. Vmap over (targets, active, q0) for a batch.
    """
    active = jnp.asarray(active, dtype=bool)
    weight = active.astype(targets.dtype)[:, None]
    free = free_joints(hand, active).astype(targets.dtype)
    lower = jnp.where(free > 0, hand.q_lower, q0)
    upper = jnp.where(free > 0, hand.q_upper, q0)

    def residual(q):
        return ((hand_lib.tip_centers(hand, q) - targets) * weight).reshape(-1)

    def linearised(q):
        """(r(q), dr/dq over the free joints) from one traced forward kinematics."""
        def with_value(x):
            r = residual(x)
            return r, r

        jac, r = jax.jacfwd(with_value, has_aux=True)(q)
        return r, jac * free[None, :]

    def step(_, state):
        # The state carries r and J at q, so each iteration traces the
        # kinematics once (at the trial point), not three times.
        q, r, jac, lam = state
        hess = jac.T @ jac
        scale = jnp.diag(hess) + ABS_DAMPING
        dq = -jnp.linalg.solve(hess + lam * jnp.diag(scale) + jnp.diag(1.0 - free + ABS_DAMPING),
                               jac.T @ r)
        trial = jnp.clip(q + dq * free, lower, upper)
        r_trial, jac_trial = linearised(trial)
        better = jnp.sum(r_trial ** 2) < jnp.sum(r**2)
        lam = jnp.clip(jnp.where(better, lam / 3.0, lam * 4.0), MIN_DAMPING, 1e8)
        return (jnp.where(better, trial, q), jnp.where(better, r_trial, r),
                jnp.where(better, jac_trial, jac), lam)

    q0 = jnp.clip(jnp.asarray(q0, dtype=targets.dtype), lower, upper)
    q, r, _, _ = jax.lax.fori_loop(0, iterations, step,
                                   (q0, *linearised(q0), jnp.asarray(damping, targets.dtype)))
    squared = jnp.sum(r.reshape(-1, 3) ** 2, axis=1)
    positive = squared > 0  # a norm with a finite gradient at 0 (met targets)
    error = jnp.where(positive, jnp.sqrt(jnp.where(positive, squared, 1.0)), 0.0)
    return IKResult(q=q, error=error, converged=jnp.all(error <= tol))
