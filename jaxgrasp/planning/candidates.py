"""Grasp candidates: contact sets sampled on an object, IK postures, batched rho*.

One call takes a hand, an object and the fingers to use and returns, for n
candidates: the sampled contact points, the IK posture, and the solved LP (29)
(or (6)) with a status per candidate. The pipeline, all batched:

1. `workspace_samples`: 32768 random postures in the joint ranges and their
   fingertip centres, a sampled picture of each finger's workspace;
   `reachable_pool`: for each finger, `pool` points sampled uniformly on the
   object's surface (objects.sample_surface), kept where the finger can plausibly
   touch them: the outward normal faces the finger's base (n_out . (base - s) > 0)
   and the fingertip centre s + R_t n_out lies within 3 mm of a sampled
   fingertip centre of that finger;
2. `sample_contact_sets`: each candidate draws one pool point per finger; sets
   whose fingertips would overlap (centres closer than the sum of their radii
   plus 2 mm) are redrawn once and otherwise reported unreachable;
3. IK (ik.solve_ik, vmapped), each finger starting from the sampled posture
   whose fingertip lies nearest its target (shared joints from Hand.q_start;
   `nearest_sample`: brute force on an accelerator, a k-d tree on a CPU);
   candidates that IK cannot reach within 1e-7 m get status `unreachable`,
   without numbers;
4. contacts at the IK postures (contacts.posture_contacts, vmapped), grasp
   problems, and one batched `solve`.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import scipy.spatial

from jaxgrasp.core.types import Status
from jaxgrasp.robot import contacts as contacts_lib
from jaxgrasp.robot import hand as hand_lib
from jaxgrasp.robot import ik, objects
from jaxgrasp.runtime import devices
from jaxgrasp.runtime import lanes as lane_lib
from jaxgrasp.solve import GraspSolution, solve

WORKSPACE_SAMPLES = 32768  # random postures sampling each finger's workspace
WORKSPACE_TOL = 0.003  # [m] a target this close to a sampled fingertip centre is kept
OVERLAP_CLEARANCE = 0.002  # [m] between fingertip spheres of one candidate


class CandidateSet(NamedTuple):
    """points (n, nc, 3), outward normals (n, nc, 3) in the object frame; sampled
    (n,) bool: a non-overlapping set was found."""

    points: jax.Array
    normals: jax.Array
    sampled: jax.Array


@dataclasses.dataclass(frozen=True)
class CandidateResult:
    """Everything about n candidates; `solution.status` already says
    `unreachable` where IK failed (or no set was sampled)."""

    fingers: tuple
    points: np.ndarray
    normals: np.ndarray
    q: np.ndarray
    ik_error: np.ndarray
    reachable: np.ndarray
    solution: GraspSolution
    seconds: dict  # wall time per stage: sample, ik_contacts, lp (including compilation)
    problem: object = None  # the batched GraspProblem (n leading), for further analysis
    indices: np.ndarray | None = None  # (n,) candidate numbers in their plan (default 0..n-1)

    def records(self, hand: hand_lib.Hand):
        """JSON-ready record per candidate."""
        rho = np.asarray(self.solution.rho)
        numbers = np.arange(rho.shape[0]) if self.indices is None else self.indices
        solvers = self.solution.lane_solvers
        out = []
        for i, status in enumerate(self.solution.statuses):
            solved = status in (Status.GRASPABLE, Status.CANNOT_GRASP)
            out.append({
                "index": int(numbers[i]), "status": status.label, "message": status.message,
                "rho": float(rho[i]) if solved else None,
                "solver": solvers[i] if status is not Status.UNREACHABLE else None,
                "fingers": [hand.finger_names[f] for f in self.fingers],
                "points": self.points[i].tolist(), "normals": self.normals[i].tolist(),
                "q": self.q[i].tolist() if self.reachable[i] else None,
                "ik_error": self.ik_error[i].tolist(),
            })
        return out


def finger_bases(hand: hand_lib.Hand, rot, shift):
    """(nf, 3) object-frame anchors of each finger's first own joint (at q_default)."""
    data = hand_lib.kinematics(hand, jnp.asarray(hand.q_default))
    shared = np.asarray(hand.finger_joints).sum(0) > 1
    anchors = []
    for f in range(hand.num_fingers):
        own = np.flatnonzero((np.asarray(hand.finger_joints[f]) > 0) & ~shared)
        joint = int(np.flatnonzero(hand.mj.jnt_qposadr == own[0])[0]) if own.size else 0
        anchors.append(data.xanchor[joint])
    return jnp.stack(anchors) @ rot.T + shift


@jax.jit
def _batched_tips(hand, qs):
    return jax.vmap(lambda q: hand_lib.tip_centers(hand, q))(qs)


class Workspace(NamedTuple):
    """q (S, nq) random postures in the joint ranges; tips (S, nf, 3) their
    fingertip centres in the object frame."""

    q: jax.Array
    tips: jax.Array


def workspace_samples(hand: hand_lib.Hand, rot, shift, samples: int = WORKSPACE_SAMPLES,
                      seed: int = 0) -> Workspace:
    """Random postures (uniform in the joint ranges, +-pi where unlimited) and tips."""
    rng = np.random.default_rng(seed)
    lo, hi = np.asarray(hand.q_lower), np.asarray(hand.q_upper)
    qs = rng.uniform(np.maximum(lo, -np.pi), np.minimum(hi, np.pi), (samples, hand.num_joints))
    tips = _batched_tips(hand, qs)
    return Workspace(q=jnp.asarray(qs), tips=tips @ rot.T + shift)


def nearest_sample(workspace: Workspace, finger: int, targets, on_device: bool | None = None):
    """(index (m,), distance (m,)) of the sampled posture whose fingertip `finger`
    is nearest each target (m, 3): on an accelerator by brute force on the device
    (`nearest_points`), on a CPU by a k-d tree on the host (faster there).
    on_device: force one or the other (default: by the platform)."""
    if on_device is None:
        on_device = devices.local_device().platform != "cpu"
    if on_device:
        return nearest_points(workspace.tips[:, finger], jnp.asarray(targets))
    tree = scipy.spatial.cKDTree(np.asarray(workspace.tips[:, finger]))
    distance, index = tree.query(np.asarray(targets))
    return jnp.asarray(index), jnp.asarray(distance)


NEAREST_CHUNK = 2048  # targets per block of the brute-force search (a block x S matrix)


@jax.jit
def nearest_points(points, targets):
    """(index (m,), distance (m,)) of the nearest of `points` (S, 3) to each
    target (m, 3), by blocks of NEAREST_CHUNK targets against all points (the
    squared distances as |t|^2 - 2 t.p + |p|^2, one matrix product a block);
    the distance is recomputed exactly at the chosen point."""
    m = targets.shape[0]
    blocks = -(-m // NEAREST_CHUNK)
    padded = jnp.zeros((blocks * NEAREST_CHUNK, 3), targets.dtype).at[:m].set(targets)
    norms = jnp.sum(points * points, axis=1)

    def block(t):
        d2 = jnp.sum(t * t, axis=1)[:, None] - 2.0 * t @ points.T + norms[None, :]
        return jnp.argmin(d2, axis=1)

    index = jax.lax.map(block, padded.reshape(blocks, NEAREST_CHUNK, 3)).reshape(-1)[:m]
    return index, jnp.linalg.norm(targets - points[index], axis=1)


def reachable_pool(hand, obj, fingers, key, pool: int, workspace: Workspace,
                   object_pose: contacts_lib.Pose = contacts_lib.IDENTITY):
    """Per finger, `pool` surface points (and normals) it can plausibly touch
    (object frame; `workspace` in the object frame too).

    Returns points (nc, pool, 3), normals (nc, pool, 3), ok (nc, pool).
    """
    rot, shift = contacts_lib.hand_to_object(contacts_lib.IDENTITY, object_pose)
    bases = finger_bases(hand, rot, shift)
    points, normals = objects.sample_surface(obj, key, pool * len(fingers))
    points = points.reshape(len(fingers), pool, 3)
    normals = normals.reshape(len(fingers), pool, 3)
    idx = np.asarray(fingers)
    centers = points + hand.tip_radius[idx, None, None] * normals
    facing = jnp.sum(normals * (bases[idx, None, :] - points), axis=-1) > 0
    near = jnp.stack([nearest_sample(workspace, f, centers[c])[1] <= WORKSPACE_TOL
                      for c, f in enumerate(fingers)])
    return points, normals, facing & near


def ik_start(hand: hand_lib.Hand, workspace: Workspace, fingers, centers):
    """(n, nq) IK starts: each finger's own joints from its nearest workspace sample."""
    n = centers.shape[0]
    q0 = jnp.broadcast_to(jnp.asarray(hand.q_start), (n, hand.num_joints))
    shared = np.asarray(hand.finger_joints).sum(0) > 1
    for c, f in enumerate(fingers):
        own = jnp.asarray((np.asarray(hand.finger_joints[f]) > 0) & ~shared)
        sample = nearest_sample(workspace, f, centers[:, c])[0]
        q0 = jnp.where(own[None, :], workspace.q[sample], q0)
    return q0


SAMPLERS = ("uniform", "categorical")


@functools.partial(jax.jit, static_argnames=("fingers", "n", "sampler"))
def sample_contact_sets(hand, fingers, pool_points, pool_normals, pool_ok, key, n: int,
                        sampler: str = "uniform") -> CandidateSet:
    """n contact sets: one pool point per finger, uniform among the finger's kept
    points, fingertips not overlapping.

    sampler: "uniform" draws one uniform number per finger and takes that
    quantile of the kept points (n x fingers random numbers); "categorical"
    draws the same distribution by `jax.random.categorical` (a Gumbel number
    for every pool point, n x fingers x pool of them: 3e8 at n = 10^5, which
    dominates the loop on a CPU). Both give every kept point the same
    probability; their random streams differ, so a seed gives other candidates
    under each (the studies in experiments/ were sampled with "categorical").
    """
    if sampler not in SAMPLERS:
        raise ValueError(f"sampler: expected one of {SAMPLERS}, got {sampler!r}")
    nc, pool = pool_ok.shape
    radius = hand.tip_radius[np.asarray(fingers)]
    kept = jnp.sum(pool_ok, axis=1)  # (nc,)
    # Per finger, the kept points first (in pool order), then the others.
    order = jnp.argsort(~pool_ok, axis=1, stable=True)
    logits = jnp.where(pool_ok, 0.0, -jnp.inf)

    def draw(k):
        if sampler == "categorical":
            pick = jax.random.categorical(k, logits, axis=-1, shape=(n, nc))
        else:
            u = jax.random.uniform(k, (n, nc), dtype=pool_points.dtype)
            slot = jnp.clip(jnp.floor(u * kept[None, :]).astype(jnp.int32), 0,
                            jnp.maximum(kept - 1, 0)[None, :])
            pick = order[jnp.arange(nc)[None, :], slot]
        pts = jnp.take_along_axis(pool_points[None], pick[..., None, None], axis=2)[:, :, 0]
        nrm = jnp.take_along_axis(pool_normals[None], pick[..., None, None], axis=2)[:, :, 0]
        centers = pts + radius[None, :, None] * nrm
        gap = jnp.linalg.norm(centers[:, :, None] - centers[:, None, :], axis=-1)
        need = radius[:, None] + radius[None, :] + OVERLAP_CLEARANCE
        clear = jnp.all((gap >= need) | jnp.eye(nc, dtype=bool), axis=(1, 2))
        return pts, nrm, clear & jnp.all(jnp.any(pool_ok, axis=1))

    k1, k2 = jax.random.split(key)
    p1, n1, ok1 = draw(k1)
    p2, n2, ok2 = draw(k2)
    use2 = ~ok1 & ok2
    return CandidateSet(points=jnp.where(use2[:, None, None], p2, p1),
                        normals=jnp.where(use2[:, None, None], n2, n1), sampled=ok1 | ok2)


@functools.partial(jax.jit, static_argnames=("fingers", "model", "iterations"))
def ik_and_contacts(hand, obj, points, normals, starts, object_pose, fingers, model, iterations):
    """Batched IK to the contact sets (n, nc, 3) (object frame) from `starts`
    (n, nq), then the contacts at the reached postures."""
    idx = jnp.asarray(fingers)
    active = jnp.zeros(hand.num_fingers, bool).at[idx].set(True)
    rot, shift = contacts_lib.hand_to_object(contacts_lib.IDENTITY, object_pose)

    def one(points, normals, q0):
        full_p = jnp.zeros((hand.num_fingers, 3)).at[idx].set((points - shift) @ rot)
        full_n = jnp.zeros((hand.num_fingers, 3)).at[idx].set(normals @ rot)
        result = ik.solve_ik(hand, ik.tip_targets(hand, full_p, full_n), active, q0,
                             iterations=iterations)
        posture = contacts_lib.posture_contacts(hand, result.q, obj, fingers, model,
                                                object_pose=object_pose)
        return result, posture.contacts

    return jax.vmap(one)(points, normals, starts)


@dataclasses.dataclass(frozen=True)
class CandidatePlan:
    """The sampled part of n candidates, deterministic in the seed: contact sets
    (object frame) and each candidate's IK start. `evaluate` takes any slice of
    it, so a run cut into chunks gives the candidates of one uninterrupted run."""

    fingers: tuple
    points: np.ndarray  # (n, nc, 3)
    normals: np.ndarray  # (n, nc, 3) outward
    sampled: np.ndarray  # (n,) a non-overlapping set was found
    starts: np.ndarray  # (n, nq)
    object_pose: contacts_lib.Pose
    seconds: float

    def __len__(self):
        return self.points.shape[0]


def plan(hand: hand_lib.Hand, obj, fingers: tuple, n: int, *, seed: int = 0, pool: int = 2048,
         object_pose: contacts_lib.Pose = contacts_lib.IDENTITY,
         sampler: str = "uniform") -> CandidatePlan:
    """Steps 1-2 of the module docstring and the IK starts of step 3 (sampler:
    `sample_contact_sets`)."""
    fingers = tuple(int(f) for f in fingers)
    clock = time.perf_counter()
    key_pool, key_sets = jax.random.split(jax.random.PRNGKey(seed))
    to_object = contacts_lib.hand_to_object(contacts_lib.IDENTITY, object_pose)
    workspace = workspace_samples(hand, *to_object, seed=seed)
    pts, nrm, ok = reachable_pool(hand, obj, fingers, key_pool, pool, workspace, object_pose)
    sets = jax.block_until_ready(sample_contact_sets(hand, fingers, pts, nrm, ok, key_sets, n,
                                                     sampler))
    idx = jnp.asarray(fingers)
    starts = ik_start(hand, workspace, fingers,
                      sets.points + hand.tip_radius[idx][None, :, None] * sets.normals)
    return CandidatePlan(fingers=fingers, points=np.asarray(sets.points),
                         normals=np.asarray(sets.normals), sampled=np.asarray(sets.sampled),
                         starts=np.asarray(starts), object_pose=object_pose,
                         seconds=time.perf_counter() - clock)


def evaluate(hand: hand_lib.Hand, obj, candidate_plan: CandidatePlan, problem_settings: dict, *,
             indices=None, solver=None, ik_iterations: int = 60) -> CandidateResult:
    """Steps 3-4 for the candidates `indices` of the plan (default all): IK
    (batch sharded over the local devices), contacts, one batched `solve`;
    the batch padded to `lanes.batch_size` (repeating the first candidate,
    whose padding lanes are not solved), so that every call of up to 64
    candidates runs the same compiled programs."""
    indices = np.arange(len(candidate_plan)) if indices is None else np.asarray(indices, int)
    fingers = candidate_plan.fingers
    seconds = {"sample": candidate_plan.seconds}
    clock = time.perf_counter()
    mesh = devices.batch_mesh()
    n = indices.size
    if n == 0:
        raise ValueError("indices: expected at least one candidate of the plan")
    size = lane_lib.batch_size(n, devices.multiple(mesh))
    batched, _ = devices.pad_batch(
        tuple(np.asarray(a)[indices] for a in (candidate_plan.points, candidate_plan.normals,
                                               candidate_plan.starts)), size)
    shared = devices.replicate((hand, obj, candidate_plan.object_pose), mesh)
    ik_result, contacts = ik_and_contacts(
        shared[0], shared[1], *devices.shard(tuple(map(jnp.asarray, batched)), mesh), shared[2],
        fingers, problem_settings.get("model", "fpc"), ik_iterations)
    seconds["ik_contacts"], clock = time.perf_counter() - clock, time.perf_counter()
    problem = contacts_lib.grasp_problem(contacts, hand, batch=size, **problem_settings)
    solution = solve(problem, solver=solver, lanes=np.arange(size) < n)
    ik_result, problem, solution = devices.unpad((ik_result, problem, solution), n)
    reachable = np.asarray(ik_result.converged) & candidate_plan.sampled[indices]
    seconds["lp"] = time.perf_counter() - clock
    status = np.where(reachable, np.asarray(solution.status), int(Status.UNREACHABLE))
    hide = ~np.isin(status, [Status.GRASPABLE, Status.CANNOT_GRASP])

    def hide_unreachable(a):
        a = np.asarray(a, dtype=float)
        return np.where(hide.reshape(hide.shape + (1,) * (a.ndim - 1)), np.nan, a)

    solution = dataclasses.replace(
        solution, status=status, readout=jax.tree_util.tree_map(hide_unreachable, solution.readout))
    return CandidateResult(fingers=fingers, points=candidate_plan.points[indices],
                           normals=candidate_plan.normals[indices], q=np.asarray(ik_result.q),
                           ik_error=np.asarray(ik_result.error)[:, np.asarray(fingers)],
                           reachable=reachable, solution=solution, seconds=seconds,
                           problem=problem, indices=indices)


def generate(hand: hand_lib.Hand, obj, fingers: tuple, n: int, problem_settings: dict, *,
             seed: int = 0, pool: int = 2048, solver=None, ik_iterations: int = 60,
             object_pose: contacts_lib.Pose = contacts_lib.IDENTITY,
             sampler: str = "uniform") -> CandidateResult:
    """Sample n contact sets for `fingers`, solve IK and LP (29)/(6) for each
    (`plan` then `evaluate`, in memory).

    problem_settings: keyword arguments of `contacts.grasp_problem` (model,
    formulation, REWS, friction, P_max...). object_pose: the object frame's
    pose in the hand's MJCF frame (default identity: the hand MJCF is
    expressed in the object frame, as the stand-in is).
    """
    sampled = plan(hand, obj, fingers, n, seed=seed, pool=pool, object_pose=object_pose,
                   sampler=sampler)
    return evaluate(hand, obj, sampled, problem_settings, solver=solver,
                    ik_iterations=ik_iterations)
