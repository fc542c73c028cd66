"""Posture search: where (29) has no solution or rho* > 1, propose a new grasp posture.

The paper stops at "a new grasp posture should be considered"; this module
searches for one. For a batch of starting postures q0 (B, nq) it minimises,
per candidate and with an optax transform (default Adam),

  f(q) = v(q) + w_s sum_i (sd_i(q) / 1 mm)^2 + w_p sum_k relu(c - d_k(q))^2 / (1 mm)^2

  * v(q): the optimal value of the *elastic* LP (29) at the contacts of q,
        min rho + M t  s.t.  friction / normal rows of (29) <= t,
                             torque rows of (29) (with rho), t >= 0,
    which is rho* of (29) whenever (29) has a solution and M exceeds the
    friction rows' multipliers (then t* = 0), and rho + M t* (t* the uniform
    violation [N] of the friction and normal rows, the quantity phase 1 of
    `solve` reports as `violation`) while it has none: one smooth objective
    for friction-infeasible and over-limit grasps alike;
  * sd_i: signed distance of contacting fingertip i to the surface (keeps the
    fingertips on the object);
  * d_k: signed distance to the object of the other fingertips and of the
    hand's capsule links (sampled along their axes), kept >= c (clearance);
  * joint limits are kept exactly by projecting q onto [q_lower, q_upper]
    after every step (a projection instead of a penalty), and the contacting
    fingertips are projected back onto the surface by a few inverse-kinematics
    iterations towards their closest surface points (`project_iterations`;
    the penalty w_s still shapes the gradient).

Contacts, normals, curvature radii, Jacobians and dJ/dq are recomputed from q
at every step (contacts.posture_contacts). The gradient of v is the LP's
envelope gradient: with (x*, y*) solved at q (PDHG, warm-started from the
previous step's point, in the same jitted loop), dv/dq is the gradient of
c.x* + y*.(A(q) x* - b(q)) with x*, y* held fixed (lp/value.py), so the
solver's iterations are never differentiated. A candidate stops when rho* <=
target with t* <= violation_tol, every |sd_i| <= contact_tol and no
penetration, or at the step limit; all candidates run in one jitted
while-loop (stopped lanes are frozen).

Every final posture is re-verified from scratch: contacts from q, LP (29) by
HiGHS (float64). The verified status and rho* are what is reported; the
search's own rho is reported beside them, and tests check that the two agree
within the solver tolerance on every candidate that the search marks done.
"""

from __future__ import annotations

import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

from jaxgrasp.core.program import build_program
from jaxgrasp.core.types import LP, GraspProblem, Status, pytree_dataclass, static_field
from jaxgrasp.lp import PDHG
from jaxgrasp.robot import contacts as contacts_lib
from jaxgrasp.robot import hand as hand_lib
from jaxgrasp.robot import ik, objects
from jaxgrasp.runtime import devices, lanes
from jaxgrasp.solve import solve

MM = 1e-3


@dataclasses.dataclass(frozen=True)
class SearchSettings:
    """target: stop when rho* <= target; steps: step limit; contact_tol [m]:
    largest |signed distance| of a contacting fingertip at a proposed grasp;
    surface_weight, penetration_weight: w_s, w_p (per mm^2); clearance [m]: c;
    elastic_weight: M; violation_tol [N]: t* counted as 0; link_points: samples
    per capsule link; optimise_pose: also search the object's pose in the hand
    frame (translation [m] and rotation vector [rad], added to object_pose);
    (a step into an unusable LP, e.g. a contact on a sharp edge, is taken back
    and retried at half length; a candidate whose step falls below 1/1000 of
    the optimizer's is `stalled`);
    project_iterations: Levenberg-Marquardt iterations after each step that put
    the contacting fingertips back on the surface (0: the penalty alone);
    optimizer: an optax transform (default adam(learning_rate)); pdhg: the LP
    solver inside the loop (pure JAX, warm-started).

    The fields of TRACED_SETTINGS (target, steps, learning_rate, the weights
    and tolerances) are traced values of the compiled loop: changing them does
    not compile it again, while up to 256 steps share one buffer length. So
    are the grasp's numbers (`Target`: load, CM box, mu, P_max). The other
    fields, the grasp's structure (model, facets, ...) and the batch's padded
    size are static."""

    target: float = 1.0
    steps: int = 200
    learning_rate: float = 0.004
    contact_tol: float = 1e-4
    surface_weight: float = 100.0
    penetration_weight: float = 100.0
    clearance: float = 5e-4
    elastic_weight: float = 100.0
    violation_tol: float = 1e-7
    link_points: int = 3
    optimise_pose: bool = False
    project_iterations: int = 4
    optimizer: optax.GradientTransformation | None = None
    pdhg: PDHG = PDHG(eps_abs=1e-9, eps_rel=1e-9, max_iters=4000, crossover=False, shard=False)

    def transform(self) -> optax.GradientTransformation:
        return optax.adam(self.learning_rate) if self.optimizer is None else self.optimizer


# ---------------------------------------------------------------- the LP ----

def elastic_lp(lp: LP):
    """The elastic form of a grasp LP over x = [gamma; rho] (A x <= b): x' = [gamma;
    rho; t] with t >= 0 (a bound), the friction / normal rows (zero rho
    coefficient, as `solve.feasibility_lp` reads them) get -t; the objective
    rho + M t is `elastic_objective`. Returns (A', b)."""
    friction = lp.A[:, -1] == 0
    column = jnp.where(friction, -1.0, 0.0)[:, None]
    return jnp.concatenate([lp.A, column], axis=1), lp.b


def elastic_objective(n: int, weight: float, dtype):
    """c' of the elastic LP with n = len(gamma) + 2: rho + M t."""
    return jnp.zeros(n, dtype).at[-2].set(1.0).at[-1].set(weight)


# ------------------------------------------------------------ one lane ------

@pytree_dataclass
class Target:
    """What the search needs about one grasp set-up. fingers and structure
    (`contacts.STRUCTURE_SETTINGS`: model, formulation, facets, nmu_friction)
    are static; data (`contacts.grasp_data`: the REWS vertices, mu_s, mu_m,
    the P_max) are traced, so that a new load, CM box, friction coefficient or
    P_max runs the compiled loop again (a new number of REWS vertices is a new
    shape, and compiles)."""

    fingers: tuple = static_field()
    structure: dict = static_field()  # a `_Frozen` dict
    data: dict

    @classmethod
    def of(cls, fingers, problem_settings: dict) -> "Target":
        """The target of contacts.grasp_problem keyword arguments (`problem_settings`)."""
        structure, data = contacts_lib.split_settings(problem_settings)
        return cls(fingers=tuple(int(f) for f in fingers), structure=_Frozen(structure),
                   data={k: jnp.asarray(v) for k, v in data.items()})

    def grasp_problem(self, contacts, hand) -> GraspProblem:
        """The grasp problem of one candidate's contacts (no stiffness)."""
        return contacts_lib.grasp_problem(contacts, hand, with_stiffness=False, data=self.data,
                                          **self.structure)


def _pose(base: contacts_lib.Pose, delta):
    """base moved by delta = (dp (3,), rotation vector (3,))."""
    dp, w = delta[:3], delta[3:]
    angle = jnp.sqrt(jnp.sum(w * w) + 1e-30)
    half = 0.5 * angle
    axis_scale = jnp.where(angle > 1e-12, jnp.sin(half) / angle, 0.5)
    dq = jnp.concatenate([jnp.cos(half)[None], axis_scale * w])
    q0 = jnp.asarray(base.quat)
    w0, v0 = q0[0], q0[1:]
    w1, v1 = dq[0], dq[1:]
    quat = jnp.concatenate([(w1 * w0 - v1 @ v0)[None], w1 * v0 + w0 * v1 + jnp.cross(v1, v0)])
    return contacts_lib.Pose(jnp.asarray(base.position) + dp, quat)


def _link_geoms(hand: hand_lib.Hand, fingers: tuple):
    """Static (geom ids, type is capsule) of the hand's sphere and capsule geoms
    that the penetration penalty watches: all but those on the bodies of the
    contacting fingertips. (Boxes and meshes are not watched.)"""
    mj = hand.mj
    skip = {hand.tip_body[f] for f in fingers}
    ids = [g for g in range(mj.ngeom)
           if mj.geom_bodyid[g] != 0 and mj.geom_bodyid[g] not in skip
           and mj.geom_type[g] in (2, 3)]  # mjGEOM_SPHERE, mjGEOM_CAPSULE
    return np.array(ids, int), np.array([mj.geom_type[g] == 3 for g in ids], bool)


def clearances(hand: hand_lib.Hand, data, obj, fingers: tuple, rot, shift,
               link_points: int = 3):
    """Signed distances [m] to the object of the watched hand geoms (other
    fingertips' spheres, capsule links sampled at `link_points` points along
    their axes), object frame; (k,) (empty when none). data: the posture's
    forward kinematics (`hand.kinematics`)."""
    ids, capsule = _link_geoms(hand, fingers)
    if ids.size == 0:
        return jnp.zeros(0)
    mj = hand.mj
    s = np.linspace(-1.0, 1.0, link_points)
    points, radii = [], []
    for g, cap in zip(ids, capsule):
        centre, axis = data.geom_xpos[g], data.geom_xmat[g][:, 2]
        offsets = s * mj.geom_size[g][1] if cap else np.zeros(1)
        for o in offsets:
            points.append(centre + o * axis)
            radii.append(mj.geom_size[g][0])
    points = jnp.stack(points) @ rot.T + shift
    distance = jax.vmap(lambda p: objects.closest_point(obj, p).distance)(points)
    return distance - jnp.asarray(radii)


def geometry(variables, hand, obj, target: Target, object_pose, link_points: int):
    """(posture contacts, clearances (k,)) of one candidate at `variables`,
    from one forward kinematics (each traced copy would get a reverse pass of
    its own in the gradient)."""
    pose = _pose(object_pose, variables["pose"]) if "pose" in variables else object_pose
    data = hand_lib.kinematics(hand, variables["q"])
    touch = contacts_lib.posture_contacts_at(hand, data, obj, target.fingers,
                                             target.structure.get("model", "fpc"),
                                             object_pose=pose)
    rot, shift = contacts_lib.hand_to_object(contacts_lib.IDENTITY, pose)
    return touch, clearances(hand, data, obj, target.fingers, rot, shift, link_points)


def lane_terms(variables, hand, obj, target: Target, object_pose, s: SearchSettings):
    """The LP (elastic) data and the penalty of one candidate at `variables`
    = {"q": (nq,), "pose": (6,) when optimise_pose}: returns (A', b, penalty,
    signed distances (nc,), clearances (k,), usable: the grasp program is valid
    and friction-feasible (19) with finite data)."""
    touch, clear = geometry(variables, hand, obj, target, object_pose, s.link_points)
    problem = target.grasp_problem(touch.contacts, hand)
    program = build_program(problem)
    A, b = elastic_lp(program.lp)
    usable = (program.valid & program.friction_feasible & jnp.all(jnp.isfinite(A))
              & jnp.all(jnp.isfinite(b)))
    # Unusable LP data (a contact on a sharp edge: P°max >= 2 rad (9), mu_eq <= 0)
    # is replaced by a harmless LP; the loop rejects the step that led there.
    A = jnp.where(usable, A, jnp.eye(*A.shape, dtype=A.dtype))
    b = jnp.where(usable, b, jnp.ones_like(b))
    penalty = (s.surface_weight * jnp.sum((touch.signed_distance / MM) ** 2)
               + s.penetration_weight * jnp.sum(jax.nn.relu(s.clearance - clear) ** 2) / MM ** 2)
    return A, b, penalty, touch.signed_distance, clear, usable


def objective(variables, hand, obj, target: Target, object_pose, s: SearchSettings, x0=None,
              y0=None):
    """f of the module docstring for one candidate, and (x*, y*, details).

    Differentiable in `variables` (envelope theorem for v; x*, y* held fixed)."""
    A, b, penalty, signed, clear, usable = lane_terms(variables, hand, obj, target, object_pose,
                                                      s)
    A_c, b_c = jax.lax.stop_gradient((A, b))
    c = elastic_objective(A.shape[1], s.elastic_weight, A.dtype)
    lower = jnp.full(A.shape[1], -jnp.inf, A.dtype).at[-1].set(0.0)
    solution = s.pdhg.solve_lane(LP(c=c, A=A_c, b=b_c), x0=x0, y0=y0, lower=lower)
    x, y = jax.lax.stop_gradient(solution.x), jax.lax.stop_gradient(solution.y)
    value = c @ x + y @ (A @ x - b)  # = c.x* at the optimum; its gradient is the envelope one
    total = jnp.where(usable, value + penalty, jnp.nan)
    return total, (x, y, solution.status, signed, clear, jnp.where(usable, c @ x, jnp.nan))


def _done(x, status, signed, clear, s: SearchSettings):
    from jaxgrasp.lp import LPStatus

    ok_lp = status == int(LPStatus.OPTIMAL)
    no_touch_error = jnp.all(jnp.abs(signed) <= s.contact_tol)
    no_penetration = jnp.all(clear >= 0.0) if clear.size else True
    return ok_lp & (x[-1] <= s.violation_tol) & (x[-2] <= s.target) & no_touch_error & no_penetration


# --------------------------------------------------------------- batch ------

@dataclasses.dataclass(frozen=True)
class SearchResult:
    """Per candidate (leading B): q0, q the proposed posture; pose (B, 6) the pose
    change when optimise_pose; done: the search's stopping test was met; steps;
    rho_search: the loop's rho (elastic LP, t* = 0) at q, NaN where t* > 0;
    violation_search: t* [N]; contact_error (B, nc) |signed distance| [m];
    points, normals (B, nc, 3): the proposed contacts (object frame; outward
    normals, as candidate records have them);
    clearance (B,) smallest watched-geom distance [m] (inf when none);
    verified: the HiGHS re-solve of (29) at q (GraspSolution, statuses);
    rescued: verified graspable with rho* <= target, contacts within
    contact_tol and no penetration; history (steps, B) the objective f
    per step and history_lp its LP part rho + M t* (NaN after a candidate
    stopped); seconds."""

    q0: np.ndarray
    q: np.ndarray
    pose: np.ndarray | None
    done: np.ndarray
    stalled: np.ndarray
    steps: np.ndarray
    rho_search: np.ndarray
    violation_search: np.ndarray
    contact_error: np.ndarray
    clearance: np.ndarray
    points: np.ndarray
    normals: np.ndarray
    verified: object
    rescued: np.ndarray
    history: np.ndarray
    history_lp: np.ndarray
    seconds: dict

    def records(self, hand) -> list[dict]:
        def num(v):
            return None if not np.isfinite(v) else float(v)

        out = []
        for i, status in enumerate(self.verified.statuses):
            solved = status in (Status.GRASPABLE, Status.CANNOT_GRASP)
            out.append({
                "index": i, "rescued": bool(self.rescued[i]), "status": status.label,
                "rho": float(self.verified.rho[i]) if solved else None,
                "rho_search": num(self.rho_search[i]),
                "violation_search": num(self.violation_search[i]),
                "done": bool(self.done[i]), "stalled": bool(self.stalled[i]),
                "steps": int(self.steps[i]),
                "contact_error_mm": (self.contact_error[i] / MM).tolist(),
                "clearance_mm": num(self.clearance[i] / MM),
                "q0": self.q0[i].tolist(), "q": self.q[i].tolist(),
                "points": self.points[i].tolist(), "normals": self.normals[i].tolist(),
                "pose": None if self.pose is None else self.pose[i].tolist(),
                "history": [num(v) for v in self.history[:, i] if np.isfinite(v)],
                "history_lp": [num(v) for v in self.history_lp[:, i] if np.isfinite(v)],
            })
        return out


# SearchSettings fields that enter the jitted loop as traced values, so that a
# new target, step limit, learning rate, weight or tolerance runs the compiled
# loop again instead of compiling a new one. (The history buffers' length, a
# power of two >= steps, is static; so are the other fields.)
TRACED_SETTINGS = ("target", "steps", "learning_rate", "contact_tol", "surface_weight",
                   "penetration_weight", "clearance", "elastic_weight", "violation_tol")
MIN_HISTORY = 256
SMALLEST_BATCH = 8
"""The fewest lanes a search runs (`lanes.batch_size`): the loop compiles for
minutes on a CPU, so that searches of 1 to 8 candidates share it."""


def _split_settings(settings: SearchSettings):
    """(static settings: the traced fields set to None, history length, traced values)."""
    static = dataclasses.replace(settings, **{k: None for k in TRACED_SETTINGS})
    traced = {k: (jnp.asarray(int(settings.steps), jnp.int32) if k == "steps"
                  else jnp.asarray(float(getattr(settings, k)))) for k in TRACED_SETTINGS}
    history = max(MIN_HISTORY, 1 << (int(settings.steps) - 1).bit_length())
    return static, history, traced


def _search_loop(hand, obj, target: Target, object_pose, static: SearchSettings,
                 history_length: int, traced: dict, variables0):
    """The jitted loop over all candidates (see the module docstring); `static`,
    `history_length` and `traced` are `_split_settings` of the settings."""
    s = dataclasses.replace(static, **traced)
    opt = s.transform()

    def grad_one(v, x0, y0):
        (value, aux), grad = jax.value_and_grad(objective, has_aux=True)(
            v, hand, obj, target, object_pose, s, x0, y0)
        return value, grad, aux

    grad_batch = jax.vmap(grad_one)
    batch = variables0["q"].shape[0]
    lo, hi = jnp.asarray(hand.q_lower), jnp.asarray(hand.q_upper)

    active = jnp.zeros(hand.num_fingers, bool).at[jnp.asarray(target.fingers)].set(True)

    def onto_surface(v):
        """IK of the contacting fingertips to sit on their closest surface points."""
        pose = _pose(object_pose, v["pose"]) if "pose" in v else object_pose
        rot, shift = contacts_lib.hand_to_object(contacts_lib.IDENTITY, pose)
        centres = hand_lib.tip_centers(hand, v["q"]) @ rot.T + shift
        surface = jax.vmap(lambda c: objects.closest_point(obj, c))(centres)
        goal = surface.point + hand.tip_radius[:, None] * surface.normal  # object frame
        goal_hand = (goal - shift) @ rot
        result = ik.solve_ik(hand, goal_hand, active, v["q"], iterations=s.project_iterations)
        return {**v, "q": result.q}

    def project(v):
        v = {**v, "q": jnp.clip(v["q"], lo, hi)}
        if s.project_iterations:
            v = jax.vmap(onto_surface)(v)
        return v

    def where(mask, new, old):
        return jax.tree_util.tree_map(
            lambda a, b: jnp.where(mask.reshape((batch,) + (1,) * (a.ndim - 1)), a, b), new, old)

    # The projection is traced once, at the top of the loop body: lanes whose
    # v is new (the start, or the last step moved them) are projected there.
    # (Tracing it before the loop too would compile a second copy of the IK;
    # steps >= 1, so the body runs at least once.)
    A0 = jax.eval_shape(lambda v: jax.vmap(
        lambda one: lane_terms(one, hand, obj, target, object_pose, s)[0])(v), variables0)
    n, m = A0.shape[-1], A0.shape[-2]
    dtype = A0.dtype
    zeros_like_v = jax.tree_util.tree_map(jnp.zeros_like, variables0)
    carry0 = dict(v=variables0, fresh=jnp.ones(batch, bool),
                  opt=jax.vmap(opt.init)(variables0),
                  good=variables0, good_opt=jax.vmap(opt.init)(variables0), good_grad=zeros_like_v,
                  scale=jnp.ones(batch, dtype),
                  x=jnp.zeros((batch, n), dtype), y=jnp.zeros((batch, m), dtype),
                  status=jnp.zeros(batch, jnp.int32), done=jnp.zeros(batch, bool),
                  stalled=jnp.zeros(batch, bool), steps=jnp.zeros(batch, jnp.int32),
                  history=jnp.full((history_length, batch), jnp.nan, dtype),
                  history_lp=jnp.full((history_length, batch), jnp.nan, dtype),
                  k=jnp.zeros((), jnp.int32))

    def cond(c):
        return (c["k"] < s.steps) & ~jnp.all(c["done"] | c["stalled"])

    def body(c):
        # Evaluate every lane at v. Where v is usable (finite objective and
        # gradient), it becomes the lane's last good point; where not (the last
        # step reached a sharp edge or lost friction feasibility), the lane
        # goes back to its last good point with half the step. Then lanes that
        # go on move; the last evaluation is not followed by a move, so x and
        # status belong to the returned variables.
        c = {**c, "v": where(c["fresh"], project(c["v"]), c["v"])}
        value, grad, (x, y, status, signed, clear, lp_value) = grad_batch(c["v"], c["x"], c["y"])
        leaves = jax.tree_util.tree_leaves(grad)
        ok = jnp.isfinite(value) & jnp.all(jnp.stack(
            [jnp.all(jnp.isfinite(g.reshape(batch, -1)), axis=1) for g in leaves]), axis=0)
        stopped = c["done"] | c["stalled"]
        good = where(ok | (c["k"] == 0), c["v"], c["good"])  # at k = 0: the projected start
        good_opt = where(ok, c["opt"], c["good_opt"])
        good_grad = where(ok, grad, c["good_grad"])
        scale = jnp.where(ok, c["scale"], 0.5 * c["scale"])
        done = (ok & jax.vmap(lambda *a: _done(*a, s))(x, status, signed, clear)) | c["done"]
        stalled = c["stalled"] | (~done & (scale < 1e-3))
        move = ~done & ~stalled & (c["k"] < s.steps - 1)
        updates, opt_state = jax.vmap(opt.update)(good_grad, good_opt, good)
        updates = jax.tree_util.tree_map(
            lambda u: u * scale.reshape((batch,) + (1,) * (u.ndim - 1)), updates)
        moved = optax.apply_updates(good, updates)  # projected at the next evaluation
        keep = stopped | ~ok  # keep the lane's last evaluated data
        return dict(v=where(move, moved, where(ok, c["v"], c["good"])), fresh=move,
                    opt=where(move, opt_state, good_opt), good=good, good_opt=good_opt,
                    good_grad=good_grad, scale=scale,
                    x=where(keep, c["x"], x), y=where(keep, c["y"], y),
                    status=jnp.where(keep, c["status"], status), done=done, stalled=stalled,
                    steps=c["steps"] + move.astype(jnp.int32),
                    history=c["history"].at[c["k"]].set(jnp.where(stopped, jnp.nan, value)),
                    history_lp=c["history_lp"].at[c["k"]].set(jnp.where(stopped, jnp.nan,
                                                                        lp_value)),
                    k=c["k"] + 1)

    out = jax.lax.while_loop(cond, body, carry0)
    return out


_search_jit = jax.jit(_search_loop, static_argnames=("static", "history_length"))


def _final_geometry(hand, obj, target: Target, object_pose, link_points: int, variables):
    """Contacts, signed distances and watched-geom clearances at the final variables."""
    def one(v):
        touch, clear = geometry(v, hand, obj, target, object_pose, link_points)
        return touch.contacts, touch.signed_distance, clear

    return jax.vmap(one)(variables)


_final_geometry_jit = jax.jit(_final_geometry, static_argnames=("link_points",))


def search(hand: hand_lib.Hand, obj, fingers: tuple, q0, problem_settings: dict,
           settings: SearchSettings = SearchSettings(), *,
           object_pose: contacts_lib.Pose = contacts_lib.IDENTITY,
           verify_solver=None) -> SearchResult:
    """Search postures from q0 (B, nq) (e.g. candidates that are friction-infeasible
    or cannot grasp); re-verify every result with HiGHS (or `verify_solver`, e.g.
    `Auto()` for large batches: float64, every lane it leaves re-solved by
    HiGHS). problem_settings: contacts.grasp_problem keyword arguments
    (formulation "uncertain").

    The batch is padded to a power of two, at least SMALLEST_BATCH lanes
    (repeating the first candidate; one compiled loop for every search of up
    to that many candidates), and sharded over the local devices
    (`devices`); padding is dropped from the result."""
    q0 = np.atleast_2d(np.asarray(q0, float))
    if q0.ndim != 2 or q0.shape[1] != hand.num_joints:
        raise ValueError(f"q0: expected (B, {hand.num_joints}) joint values, got {q0.shape}")
    if not np.all(np.isfinite(q0)):
        raise ValueError("q0: every joint value must be finite")
    if not (isinstance(settings.steps, (int, np.integer)) and settings.steps >= 1):
        raise ValueError(f"settings.steps: expected an integer >= 1, got {settings.steps!r}")
    if problem_settings.get("formulation", "uncertain") != "uncertain":
        raise ValueError("problem_settings: formulation: the search minimises rho* of (29) "
                         "('uncertain')")
    n = q0.shape[0]
    target = Target.of(fingers, problem_settings)
    mesh = devices.batch_mesh()
    variables = {"q": q0}
    if settings.optimise_pose:
        variables["pose"] = np.zeros((n, 6))
    variables, _ = devices.pad_batch(variables, lanes.batch_size(n, devices.multiple(mesh),
                                                                 SMALLEST_BATCH))
    variables = devices.shard(jax.tree_util.tree_map(jnp.asarray, variables), mesh)
    shared = devices.replicate((hand, obj, target, object_pose), mesh)
    static, history_length, traced = _split_settings(settings)
    clock = time.perf_counter()
    out = jax.block_until_ready(_search_jit(*shared, static,
                                            history_length, devices.replicate(traced, mesh),
                                            variables))
    seconds = {"search": time.perf_counter() - clock}
    clock = time.perf_counter()
    contacts, signed, clear = devices.unpad(
        _final_geometry_jit(*shared, settings.link_points,
                            out["v"]), n)
    history = {k: np.asarray(out[k])[:settings.steps, :n] for k in ("history", "history_lp")}
    out = devices.unpad({k: out[k] for k in ("v", "x", "done", "stalled", "steps")}, n)
    problem = contacts_lib.grasp_problem(contacts, hand, batch=n, **problem_settings)
    verified = solve(problem, solver=verify_solver)  # HiGHS by default, float64, from scratch
    clear = np.asarray(clear)
    smallest = clear.min(axis=1) if clear.shape[1] else np.full(n, np.inf)
    contact_error = np.abs(np.asarray(signed))
    seconds["verify"] = time.perf_counter() - clock
    x = np.asarray(out["x"])
    violation = x[:, -1]
    rho_search = np.where(violation <= settings.violation_tol, x[:, -2], np.nan)
    status = np.asarray(verified.status)
    rescued = ((status == Status.GRASPABLE) & (np.asarray(verified.rho) <= settings.target)
               & np.all(contact_error <= settings.contact_tol, axis=1) & (smallest >= 0.0))
    v = out["v"]
    return SearchResult(q0=q0, q=np.asarray(v["q"]),
                        pose=np.asarray(v["pose"]) if settings.optimise_pose else None,
                        done=np.asarray(out["done"]), stalled=np.asarray(out["stalled"]),
                        steps=np.asarray(out["steps"]),
                        rho_search=rho_search, violation_search=violation,
                        contact_error=contact_error, clearance=smallest,
                        points=np.asarray(contacts.position), normals=-np.asarray(contacts.normal),
                        verified=verified,
                        rescued=rescued, history=history["history"],
                        history_lp=history["history_lp"], seconds=seconds)


class _Frozen(dict):
    """A hashable dict (the grasp's structure settings are static in the jitted loop)."""

    def __hash__(self):
        return hash(tuple(sorted((k, _hashable(v)) for k, v in self.items())))


def _hashable(v):
    return tuple(v) if isinstance(v, (list, tuple, np.ndarray)) else v


SEARCHED = (Status.FRICTION_INFEASIBLE, Status.CANNOT_GRASP)


def search_candidates(hand, obj, candidate_plan, problem_settings: dict,
                      settings: SearchSettings = SearchSettings(), indices=None,
                      solver=None) -> list[dict]:
    """Evaluate candidates of a plan (`candidates.evaluate`) and search from every one
    that is friction_infeasible or cannot_grasp; one record per candidate:
    index, initial_status, initial_rho, searched, and the search's record
    (`SearchResult.records`; None fields where not searched)."""
    from jaxgrasp.planning import candidates

    result = candidates.evaluate(hand, obj, candidate_plan, problem_settings, indices=indices,
                                 solver=solver)
    initial = result.records(hand)
    status = np.asarray(result.solution.status)
    picked = np.flatnonzero(np.isin(status, SEARCHED))
    found = {}
    if picked.size:
        res = search(hand, obj, candidate_plan.fingers, result.q[picked], problem_settings,
                     settings, object_pose=candidate_plan.object_pose)
        found = dict(zip(picked.tolist(), res.records(hand)))
    empty = {k: None for k in _RECORD_KEYS}
    rows = []
    for i, first in enumerate(initial):
        record = {k: v for k, v in found.get(i, empty).items() if k != "index"}
        rows.append({"index": first["index"], "initial_status": first["status"],
                     "initial_rho": first["rho"], "searched": i in found, **record})
    return rows


_RECORD_KEYS = ("rescued", "status", "rho", "rho_search", "violation_search", "done", "stalled",
                "steps",
                "contact_error_mm", "clearance_mm", "q0", "q", "points", "normals", "pose",
                "history", "history_lp")


def summarise(rows: list[dict], seconds: float | None = None) -> dict:
    """Counts, the fraction rescued, median steps, and the worst disagreement between
    the search's rho and its HiGHS re-verification (over candidates marked done)."""
    searched = [r for r in rows if r["searched"]]
    rescued = [r for r in searched if r["rescued"]]
    by_status = {}
    for r in searched:
        entry = by_status.setdefault(r["initial_status"], {"searched": 0, "rescued": 0})
        entry["searched"] += 1
        entry["rescued"] += int(bool(r["rescued"]))
    gaps = [abs(r["rho_search"] - r["rho"]) for r in searched
            if r["done"] and r["rho"] is not None and r["rho_search"] is not None]
    return {
        "candidates": len(rows), "searched": len(searched), "rescued": len(rescued),
        "fraction_rescued": len(rescued) / len(searched) if searched else None,
        "median_steps_rescued": float(np.median([r["steps"] for r in rescued])) if rescued else None,
        "median_steps_all": float(np.median([r["steps"] for r in searched])) if searched else None,
        "best_rescued_rho": min((r["rho"] for r in rescued), default=None),
        "by_initial_status": by_status,
        "max_abs_rho_search_minus_verified": max(gaps, default=None),
        "seconds": seconds,
    }
