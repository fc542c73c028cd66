"""Simulated grasp trials: the hand MJCF, the object, a table, the
compliance controller (1) with the desired posture of (30), close - settle - lift -
hold, and outcome groups A-D as in the paper's Fig. 7; batched in MuJoCo MJX
(vmapped over trials, in chunks) and, for checking, the same model and inputs in
MuJoCo's C engine (mj_step).

Scene (`scene_xml`, compiled once by `build_scene`):
  * the hand MJCF inside a body `lift` on a vertical slide joint (along the
    paper's -y gravity) driven by a stiff position actuator: lifting through a
    joint, not by teleporting a mocap body, so that MuJoCo sees the fingertip
    velocities and friction acts (a mocap lift let the fingertips slide off
    with almost no friction force in a prototype);
  * every hand body with gravcomp="1": the planned torques J^T E gamma are the
    controller's, and link weights (about 0.02 N m on the stand-in's flexion
    joints, a quarter of the Table II torques) would otherwise eat into them;
  * the object as a free body of mass load / g, a cylinder as a convex prism of
    SECTIONS = 256 sides (vertices on the cylinder: the side normals are within
    0.7 deg of the radial one and the surface within 3 um of it). Why a prism of
    256: MJX's sphere-prism collision is exact for the prism (face-based), while
    its sphere-cylinder primitive is a distance-function optimisation that, at
    the Table II contacts, was 0.17 mm off in distance and 6 deg off in normal
    (a third of the friction angle); a 64-sided prism's normals are up to 2.8 deg
    off and lost 7 % of the planned force. MJX reduces cap faces of more than 20
    vertices (a warning, silenced here); caps touch only the table;
  * friction mu_s (and mu_m for the soft finger's torsional friction, condim
    4; condim 3 for FPC), contact solref (0.002, 1) (a time constant of two
    1 ms timesteps: stiff enough that the few-millimetre virtual spring of (30)
    is not eaten by penetration; with the default 0.02 the prototype's forces
    were about 60 % of the plan) and the elliptic cone with impratio 10 (no
    creep under the pyramidal cone's softer friction); Newton solver (MuJoCo's
    and MJX's default);
  * a table plane under the object that collides with the object only;
  * collide="fingertips" (the default): only the fingertip geoms (named
    fingertip*, else all geoms of the fingertip bodies) touch the object, as
    the analysis assumes, and this is 6x faster in MJX on a CPU than "all"
    (every hand geom against the prism).

Controller: position actuators of gain K (the hand's kp) and force range
tau_max; the hand starts open (`start_postures`: backed off from the grasp
posture q along the closing direction until every fingertip is `approach_m`
= 4 mm away, more than P_max, so a displaced object never starts inside a
fingertip), the set point ramps to q_d = q + K^-1 J^T E gamma* (30) over
`close_s`, is held, then the lift joint rises by `lift_m` over `lift_s`, and
everything holds for `hold_s`.

Trials (`TrialInputs`, `draw_trials`): per trial the posture and desired
posture, the object's offset in the table plane relative to the hand (a
contact-position error, up to P_max), its weight (within the REWS load) and its
CM offset (within the CM box); applied to the compiled model (mass, inertia, CM)
and the initial state, so one compiled model serves every trial.

Outcome (`classify`), from the object's height change dy relative to the lift
and its tilt (the angle between its axis and the world y axis):
  A  lifted (dy reached 0.5 lift), still at >= 0.5 lift at the end, tilt < 5 deg;
  B  lifted, but at the end tilted >= 5 deg or slipped to between 0.2 and 0.5 lift;
  C  lifted, then dropped (below 0.2 lift at the end);
  D  never lifted (dy stayed below 0.5 lift).
A trial whose state is not finite gets status "unstable" and no group.

MJX against C: the same compiled model and inputs; MJX's JAX path has no noslip
(not used here) and reduces the prism caps (table contact only); the outcome
agreement is measured by experiments/fig7_mjx.py.
"""

from __future__ import annotations

import dataclasses
import re
import time

import mujoco
import numpy as np

from jaxgrasp.core.settings import TABLE2
from jaxgrasp.robot import objects
from jaxgrasp.runtime.devices import local_device

GRAVITY = 9.81
TILT_DEG = 5.0
SECTIONS = 256
COLLIDE = ("fingertips", "all")
ENGINES = ("auto", "mjx", "mjx-warp", "c", "c-serial")
PRECISIONS = ("float32", "float64")
GROUPS = "ABCD"  # the outcome groups of `classify`


@dataclasses.dataclass(frozen=True)
class Schedule:
    """Timings [s] and lift height [m] of a trial; MuJoCo timestep [s]; the
    fingertips' clearance [m] at the start (`start_postures`: more than P_max, so
    that a displaced object does not start inside a fingertip)."""

    close_s: float = 0.3
    settle_s: float = 0.2
    lift_s: float = 0.5
    hold_s: float = 0.5
    lift_m: float = 0.03
    timestep: float = 0.001
    approach_m: float = 0.004


def scene_xml(hand_xml: str, obj, model: str = "fpc", load: float = TABLE2.load,
              mu_s: float = TABLE2.mu_s, mu_m: float = TABLE2.mu_m, cm_offset=(0.0, 0.0, 0.0),
              object_offset=(0.0, 0.0, 0.0), timestep: float = 0.001, sections: int = SECTIONS,
              object_pose=((0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))) -> str:
    """The trial scene (module docstring) from a hand MJCF text whose world frame is
    the object frame (as the stand-in's is). object_offset [m]: the object's
    position error relative to the hand (a contact-position error; `build_scene`
    sets it per trial instead). object_pose: (position, quaternion w,x,y,z) of the
    object frame in the hand's MJCF frame (identity for the stand-in)."""
    if model not in ("fpc", "soft"):
        raise ValueError(f"model: expected 'fpc' or 'soft', got {model!r}")
    if not load > 0:
        raise ValueError(f"load: expected a positive weight [N], got {load}")
    start = hand_xml.index("<worldbody>") + len("<worldbody>")
    end = hand_xml.index("</worldbody>")
    inner = re.sub(r"<body ", '<body gravcomp="1" ', hand_xml[start:end])
    condim = "3" if model == "fpc" else "4"
    fragments = objects.to_mjcf(
        obj, name="object", pos=tuple(map(float, np.add(object_pose[0], object_offset))),
        quat=tuple(map(float, object_pose[1])), mass=load / GRAVITY, sections=sections,
        geom_attributes={"friction": f"{mu_s} {mu_m if model == 'soft' else 0.0} 0.0001",
                         "condim": condim, "solref": "0.002 1", "priority": "1",
                         "contype": "5", "conaffinity": "7"})
    body = fragments.body
    if any(cm_offset):
        # The CM moves in the object frame: an explicit inertial at the offset
        # (with an inertial element, MuJoCo ignores the geom's mass).
        ipos, iquat, inertia = _inertia_of(fragments, load / GRAVITY)
        body = body.replace("<geom ", f'<inertial pos="{_numbers(ipos + np.asarray(cm_offset))}" '
                            f'quat="{_numbers(iquat)}" mass="{load / GRAVITY!r}" '
                            f'diaginertia="{_numbers(inertia)}"/><geom ', 1)
    bottom = float(_lowest_point(obj, object_pose) + object_offset[1])
    table = (f'<body name="table" pos="0 {bottom!r} 0"><geom name="table" type="plane" '
             'zaxis="0 1 0" size="0.15 0.15 0.01" contype="4" conaffinity="4" '
             'rgba="0.3 0.5 0.3 1"/></body>')
    lift = ('<body name="lift" gravcomp="1"><joint name="lift" type="slide" axis="0 1 0" '
            'damping="20"/><geom type="sphere" size="0.001" mass="0.5" contype="0" '
            f'conaffinity="0"/>{inner}</body>')
    xml = hand_xml[:start] + lift + body + table + hand_xml[end:]
    xml = xml.replace("<worldbody>", f"<asset>{fragments.asset}</asset>\n<worldbody>", 1)
    xml = xml.replace("</actuator>", '<position name="lift" joint="lift" kp="3000" kv="100"/>'
                      "</actuator>")
    xml = re.sub(r"<option [^>]*/>", f'<option gravity="0 -{GRAVITY} 0" timestep="{timestep}" '
                 'cone="elliptic" impratio="10"/>', xml, count=1)
    return xml


def _numbers(values) -> str:
    return " ".join(repr(float(v)) for v in values)


def _lowest_point(obj, pose) -> float:
    """The lowest y [m] of the object at its pose (its prism's vertices)."""
    from jaxgrasp.robot.contacts import quat_to_matrix

    rot = np.asarray(quat_to_matrix(np.asarray(pose[1], float)))
    vertices = np.asarray(objects.to_trimesh(obj).vertices) @ rot.T + np.asarray(pose[0])
    return float(vertices[:, 1].min())


def _inertia_of(fragments, mass: float):
    """(CM, principal-frame quaternion, principal inertia) of the object body at `mass`."""
    m = mujoco.MjModel.from_xml_string(
        f"<mujoco><asset>{fragments.asset}</asset><worldbody>{fragments.body}</worldbody></mujoco>")
    return m.body_ipos[1].copy(), m.body_iquat[1].copy(), m.body_inertia[1] * mass / m.body_mass[1]


@dataclasses.dataclass(frozen=True)
class Scene:
    """A compiled trial scene (`build_scene`) and the indices the trials need."""

    xml: str
    model: mujoco.MjModel
    contact_model: str
    load: float
    joint_qpos: np.ndarray        # (n,) qpos addresses of the hand joints, in joint_names order
    actuators: np.ndarray         # (n,) their position actuators
    lift_actuator: int
    object_body: int
    object_qpos: int              # qpos address of the object's free joint position
    object_geom: int
    fingertip_bodies: tuple       # body names whose normal forces are reported
    fingertip_body_ids: np.ndarray
    base_ipos: np.ndarray         # the object's CM and inertia at the nominal load
    base_inertia: np.ndarray


def build_scene(hand_xml: str, obj, joint_names, fingertip_bodies, *, model: str = "fpc",
                load: float = TABLE2.load, mu_s: float = TABLE2.mu_s, mu_m: float = TABLE2.mu_m,
                timestep: float = 0.001,
                sections: int = SECTIONS, collide: str = "fingertips",
                object_pose=((0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))) -> Scene:
    """Compile the scene of `scene_xml` once; trials then set the object's offset,
    weight and CM on it (`TrialInputs`). fingertip_bodies: the hand's fingertip
    body names (Hand.tip_body names), whose contact normal forces are reported."""
    if collide not in COLLIDE:
        raise ValueError(f"collide: expected one of {COLLIDE}, got {collide!r}")
    xml = scene_xml(hand_xml, obj, model=model, load=load, mu_s=mu_s, mu_m=mu_m,
                    timestep=timestep, sections=sections, object_pose=object_pose)
    m = mujoco.MjModel.from_xml_string(xml)
    missing = [n for n in joint_names if mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n) < 0
               or mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, n) < 0]
    if missing:
        raise ValueError(f"joint_names: {missing} need a joint and a position actuator of that "
                         "name in the hand MJCF")
    tips = np.array([m.body(b).id for b in fingertip_bodies])
    obj_body = m.body("object").id
    if collide == "fingertips":
        hand_geoms = np.flatnonzero(~np.isin(m.geom_bodyid, [obj_body, m.body("table").id])
                                    & (m.geom_contype | m.geom_conaffinity).astype(bool))
        keep = [g for g in hand_geoms if m.geom_bodyid[g] in tips
                and (m.geom(g).name.startswith("fingertip")
                     or not any(m.geom(h).name.startswith("fingertip") for h in hand_geoms
                                if m.geom_bodyid[h] == m.geom_bodyid[g]))]
        for g in set(hand_geoms) - set(keep):
            m.geom_contype[g] = 0
            m.geom_conaffinity[g] = 0
    return Scene(xml=xml, model=m, contact_model=model, load=float(load),
                 joint_qpos=np.array([m.joint(n).qposadr[0] for n in joint_names]),
                 actuators=np.array([m.actuator(n).id for n in joint_names]),
                 lift_actuator=m.actuator("lift").id, object_body=obj_body,
                 object_qpos=int(m.jnt_qposadr[m.body_jntadr[obj_body]]),
                 object_geom=m.geom("object_geom").id, fingertip_bodies=tuple(fingertip_bodies),
                 fingertip_body_ids=tips, base_ipos=m.body_ipos[obj_body].copy(),
                 base_inertia=m.body_inertia[obj_body].copy())


@dataclasses.dataclass(frozen=True)
class TrialInputs:
    """Per-trial inputs, each with a leading trial axis: q, q_desired (B, n) [rad];
    object_offset (B, 3) [m] in the table plane (y = 0), relative to the hand;
    weight (B,) [N]; cm_offset (B, 3) [m] in the object frame."""

    q: np.ndarray
    q_desired: np.ndarray
    object_offset: np.ndarray
    weight: np.ndarray
    cm_offset: np.ndarray

    def __post_init__(self):
        q = np.asarray(self.q, float)
        batch = q.shape[0] if q.ndim == 2 else None
        for name, shape in (("q", (batch, None)), ("q_desired", q.shape),
                            ("object_offset", (batch, 3)), ("weight", (batch,)),
                            ("cm_offset", (batch, 3))):
            value = np.asarray(getattr(self, name), float)
            if batch is None or value.ndim != len(shape) or any(
                    want is not None and got != want for got, want in zip(value.shape, shape)):
                raise ValueError(f"{name}: expected shape {tuple('B' if w is None else w for w in shape)}"
                                 f" with B trials, got {value.shape}")
            if not np.all(np.isfinite(value)):
                raise ValueError(f"{name}: expected finite numbers")
            object.__setattr__(self, name, value)
        if np.any(self.object_offset[:, 1] != 0.0):
            raise ValueError("object_offset: expected offsets in the table plane (y = 0)")
        if not np.all(self.weight > 0):
            raise ValueError("weight: expected positive weights [N]")

    def __len__(self):
        return self.q.shape[0]

    def take(self, index) -> "TrialInputs":
        return TrialInputs(*(np.asarray(getattr(self, f.name))[index]
                             for f in dataclasses.fields(self)))


def concatenate_trials(batches) -> TrialInputs:
    """One TrialInputs of several, in order (one batched `simulate` call for all)."""
    return TrialInputs(*(np.concatenate([getattr(b, f.name) for b in batches])
                         for f in dataclasses.fields(TrialInputs)))


@dataclasses.dataclass(frozen=True)
class Perturbation:
    """Seeded trial perturbations: the object displaced by up to p_max [m] in the
    plane normal to gravity (a contact-position error on the surface), its weight
    uniform in [mass_fraction_min, 1] x load, its CM uniform in the CM box
    (half-widths [m])."""

    p_max: float = TABLE2.p_max_object
    mass_fraction_min: float = 0.5
    cm_box: tuple = (0.0, 0.0, 0.0)

    def draw(self, rng: np.random.Generator):
        angle = rng.uniform(0.0, 2 * np.pi)
        radius = self.p_max * np.sqrt(rng.uniform())
        offset = (radius * np.cos(angle), 0.0, radius * np.sin(angle))
        weight = rng.uniform(self.mass_fraction_min, 1.0)
        cm = tuple(rng.uniform(-1.0, 1.0, 3) * np.asarray(self.cm_box))
        return offset, weight, cm


def draw_trials(q, q_desired, n: int, seed: int, load: float = 1.0,
                perturbation: Perturbation = Perturbation()) -> TrialInputs:
    """n seeded trials of one grasp (q, q_desired), trial 0 unperturbed."""
    rng = np.random.default_rng(seed)
    draws = [((0.0, 0.0, 0.0), 1.0, (0.0, 0.0, 0.0))] + [perturbation.draw(rng)
                                                          for _ in range(n - 1)]
    offset, fraction, cm = (np.array(v, float) for v in zip(*draws[:n]))
    return TrialInputs(q=np.tile(q, (n, 1)), q_desired=np.tile(q_desired, (n, 1)),
                       object_offset=offset, weight=load * fraction, cm_offset=cm)


@dataclasses.dataclass(frozen=True)
class Outcomes:
    """Per trial: the object's height above its start [m] after every step (B, T),
    its final tilt [deg], the fingertip contact normal forces [N] at the end of the
    settle phase (B, fingertips), the status ("simulated" or "unstable": a state
    that is not finite) and the group (A-D, None when unstable)."""

    time: np.ndarray
    height: np.ndarray
    tilt_deg: np.ndarray
    normal_forces: np.ndarray
    status: list
    group: list
    engine: str
    precision: str | None = None  # the MJX engines' floating-point precision

    def take(self, index) -> "Outcomes":
        """The outcomes of the trials at `index` (an integer array)."""
        index = np.asarray(index)
        return dataclasses.replace(self, height=self.height[index],
                                   tilt_deg=self.tilt_deg[index],
                                   normal_forces=self.normal_forces[index],
                                   status=[self.status[i] for i in index],
                                   group=[self.group[i] for i in index])

    def counts(self) -> dict:
        """Trials per group A-D (and "unstable")."""
        out = {g: self.group.count(g) for g in "ABCD"}
        out["unstable"] = self.status.count("unstable")
        return out

    def records(self, inputs: TrialInputs, fingertip_bodies=()) -> list[dict]:
        """JSON-ready record per trial (no NaN: unstable trials carry None)."""
        rows = []
        for i in range(len(self.group)):
            ok = self.status[i] == "simulated"
            rows.append({
                "trial": i, "engine": self.engine, "status": self.status[i], "group": self.group[i],
                "object_offset_m": inputs.object_offset[i].tolist(),
                "weight_N": float(inputs.weight[i]), "cm_offset_m": inputs.cm_offset[i].tolist(),
                "final_height_m": float(self.height[i, -1]) if ok else None,
                "tilt_deg": float(self.tilt_deg[i]) if ok else None,
                "normal_forces_N": dict(zip(fingertip_bodies, self.normal_forces[i].tolist()))
                if ok else None})
        return rows


def classify(height: np.ndarray, tilt_deg: float, lift_m: float) -> str:
    """Outcome group A-D (module docstring) from the height history and final tilt."""
    reached = np.max(height) >= 0.5 * lift_m
    final = height[-1]
    if not reached:
        return "D"
    if final < 0.2 * lift_m:
        return "C"
    if final < 0.5 * lift_m or tilt_deg >= TILT_DEG:
        return "B"
    return "A"


def first_failure(height: np.ndarray, schedule: Schedule) -> int | None:
    """The first step of a trial at which the object lags the lift's set point
    by more than a quarter of the lift height (it slipped, or was never
    lifted), or None where it never does (an A or a tilted B)."""
    n, n_lift = trial_steps(schedule)
    _, lift = set_points(schedule, schedule.timestep * np.arange(n), 0.0, 0.0)
    late = np.flatnonzero((np.arange(n) >= n_lift)
                          & (lift - np.asarray(height) > 0.25 * schedule.lift_m))
    return int(late[0]) if late.size else None


def trial_steps(schedule: Schedule) -> tuple[int, int]:
    """(steps in a trial, steps until the lift starts)."""
    s = schedule
    return (int(round((s.close_s + s.settle_s + s.lift_s + s.hold_s) / s.timestep)),
            int(round((s.close_s + s.settle_s) / s.timestep)))


def set_points(schedule: Schedule, t, q_start, q_desired, xp=np):
    """The controller's joint set points and lift height at time t: a ramp from the
    open start posture to q_d over close_s, then the lift (module docstring)."""
    s = schedule
    a = xp.minimum(t / s.close_s, 1.0)
    lift = s.lift_m * xp.clip((t - s.close_s - s.settle_s) / s.lift_s, 0.0, 1.0)
    return q_start + a * (q_desired - q_start), lift


def tip_points(scene: Scene, data) -> np.ndarray:
    """(fingertips, 3) fingertip centres (fingertip geoms, else the tip bodies)."""
    m = scene.model
    out = []
    for body in scene.fingertip_body_ids:
        geoms = [g for g in np.flatnonzero(m.geom_bodyid == body)
                 if m.geom(g).name.startswith("fingertip")]
        out.append(data.geom_xpos[geoms[0]] if geoms else data.xpos[body])
    return np.array(out)


def start_postures(scene: Scene, q, q_desired, clearance: float) -> np.ndarray:
    """(B, n) open start postures q - s (q_d - q): backed off along the closing
    direction until every fingertip centre has moved at least `clearance` [m]
    (s <= 10, within the joint ranges); q itself where q_d = q (no closing)."""
    m = scene.model
    data = mujoco.MjData(m)
    joints = np.array([np.flatnonzero(m.jnt_qposadr == a)[0] for a in scene.joint_qpos])
    lower, upper = m.jnt_range[joints, 0], m.jnt_range[joints, 1]
    limited = m.jnt_limited[joints].astype(bool)
    out = []
    for qi, qdi in zip(np.atleast_2d(q), np.atleast_2d(q_desired)):
        def tips(posture):
            data.qpos[scene.joint_qpos] = posture
            mujoco.mj_kinematics(m, data)
            return tip_points(scene, data)

        step = qi - qdi
        moved = np.linalg.norm(tips(qi + step) - tips(qi), axis=1).min()
        scale = min(clearance / moved, 10.0) if moved > 1e-9 else 0.0
        start = qi + scale * step
        out.append(np.where(limited, np.clip(start, lower, upper), start))
    return np.array(out)


def trial_model(scene: Scene, weight: float, cm_offset, scratch=None) -> mujoco.MjModel:
    """A copy of the scene's model with the object's weight [N] (mass and inertia
    scaled from the nominal load) and CM offset [m] (object frame), and the
    constants derived from masses recomputed (mj_setConst: the constraint
    regularisation depends on them; `scratch`: an MjData of the scene's sizes
    for it to work in, else a new one)."""
    import copy

    m = copy.copy(scene.model)
    body = scene.object_body
    m.body_mass[body] = weight / GRAVITY
    m.body_inertia[body] = scene.base_inertia * (weight / scene.load)
    m.body_ipos[body] = scene.base_ipos + np.asarray(cm_offset)
    mujoco.mj_setConst(m, mujoco.MjData(m) if scratch is None else scratch)
    return m


def _outcomes(scene, schedule, heights, axes, forces, engine) -> Outcomes:
    heights, axes, forces = (np.asarray(a, float) for a in (heights, axes, forces))
    tilt = np.degrees(np.arccos(np.clip(axes[:, 1], -1.0, 1.0)))
    finite = np.isfinite(heights).all(1) & np.isfinite(tilt) & np.isfinite(forces).all(1)
    status = ["simulated" if f else "unstable" for f in finite]
    group = [classify(h, t, schedule.lift_m) if f else None
             for h, t, f in zip(heights, tilt, finite)]
    n, _ = trial_steps(schedule)
    return Outcomes(time=schedule.timestep * np.arange(1, n + 1), height=heights, tilt_deg=tilt,
                    normal_forces=forces, status=status, group=group, engine=engine)


def choose_engine(engine: str = "auto") -> str:
    """The engine that `engine` names: "auto" is MuJoCo Warp through MJX on a GPU
    where warp-lang is installed, else MJX's JAX implementation on a GPU, else
    the C engine on every core. On a CPU the C engine is 16-18x MJX
    (docs/benchmarks.md); on a GPU the order of the two MJX implementations is
    MuJoCo's own advice and is not yet measured here."""
    from jaxgrasp.sim import mjx_trials

    if engine not in ENGINES:
        raise ValueError(f"engine: expected one of {ENGINES}, got {engine!r}")
    if engine != "auto":
        return engine
    if local_device().platform == "gpu":
        return "mjx-warp" if mjx_trials.warp_available() else "mjx"
    return "c"


def simulate(scene: Scene, inputs: TrialInputs, schedule: Schedule = Schedule(),
             engine: str = "auto", chunk_size: int | None = None, progress=None,
             precision: str = "float32", threads: int | None = None, stage=None) -> Outcomes:
    """Run the trials on `engine` (`ENGINES`; "auto": `choose_engine`):
      * "mjx": MJX's JAX implementation in `precision`, `chunk_size` trials a
        compiled call (default: `mjx_trials.default_chunk_size`);
      * "mjx-warp": MuJoCo Warp through MJX (float32);
      * "c": MuJoCo's C engine on `threads` threads (default: every core);
      * "c-serial": the C engine one trial at a time (the reference loop).
    progress: a callable given the number of trials finished, or None; stage: a
    callable given a line at each stage (compilation, the end), or None. The
    Outcomes' `engine` names the engine that ran."""
    from jaxgrasp.sim import c_trials, mjx_trials

    chosen = choose_engine(engine)
    if engine == "auto" and stage:
        stage(f"engine: {chosen} (auto, on {local_device().platform})")
    if precision not in PRECISIONS:
        raise ValueError(f"precision: expected one of {PRECISIONS}, got {precision!r}")
    if chunk_size is not None and int(chunk_size) < 1:
        raise ValueError(f"chunk_size: expected a positive integer, got {chunk_size}")
    if chosen == "c-serial":
        return simulate_c_serial(scene, inputs, schedule, progress)
    starts = start_postures(scene, inputs.q, inputs.q_desired, schedule.approach_m)
    if chosen == "c":
        tic = time.perf_counter()
        out = c_trials.run(scene, inputs, schedule, starts, threads=threads, progress=progress)
        if stage:
            label = f"c on {threads or c_trials.threads_available()} threads"
            elapsed = time.perf_counter() - tic
            stage(f"{len(inputs)} trials in {elapsed:.1f} s "
                  f"({len(inputs) / max(elapsed, 1e-9):.1f} trials/s, {label})")
    else:
        backend = mjx_trials.Backend("warp" if chosen == "mjx-warp" else "jax",
                                     "float32" if chosen == "mjx-warp" else precision)
        out = mjx_trials.run(scene, inputs, schedule, starts, backend, chunk_size, progress, stage)
    physics = None if chosen.startswith("c") else ("float32" if chosen == "mjx-warp" else precision)
    return dataclasses.replace(_outcomes(scene, schedule, *out, chosen), precision=physics)


def _start_trial_c(scene: Scene, inputs: TrialInputs, i: int, start):
    """(model, data) of trial i at time 0: the open start posture, the object
    displaced, weighed and its CM offset."""
    m = trial_model(scene, inputs.weight[i], inputs.cm_offset[i])
    data = mujoco.MjData(m)
    place_trial(scene, data, start, inputs.object_offset[i])
    mujoco.mj_forward(m, data)
    return m, data


def place_trial(scene: Scene, data, start, object_offset) -> None:
    """A trial's initial positions in `data` (at qpos0): the hand at its open start
    posture, the object displaced by object_offset [m]."""
    data.qpos[scene.joint_qpos] = start
    data.qpos[scene.object_qpos:scene.object_qpos + 3] += object_offset


def _step_c(scene: Scene, schedule: Schedule, m, data, k: int, start, q_desired) -> None:
    """Step k of a trial: the controller's set points at its time, one mj_step."""
    ctrl, lift = set_points(schedule, k * schedule.timestep, start, q_desired)
    data.ctrl[scene.actuators] = ctrl
    data.ctrl[scene.lift_actuator] = lift
    mujoco.mj_step(m, data)


def replay_c(scene: Scene, inputs: TrialInputs, i: int, schedule: Schedule, moments):
    """Replay trial i in MuJoCo C (the trial `simulate(..., engine="c")` runs)
    and yield (model, data) after each of `moments` steps (increasing), e.g.
    to render them; the data are live and change after the next yield."""
    start = start_postures(scene, inputs.q[i:i + 1], inputs.q_desired[i:i + 1],
                           schedule.approach_m)[0]
    m, data = _start_trial_c(scene, inputs, i, start)
    k = 0
    for steps in moments:
        for k in range(k, steps):
            _step_c(scene, schedule, m, data, k, start, inputs.q_desired[i])
        k = steps
        yield m, data


def simulate_c_serial(scene: Scene, inputs: TrialInputs, schedule: Schedule = Schedule(),
                      progress=None) -> Outcomes:
    """The trials in MuJoCo C, one trial and one step at a time (mj_step): the
    reference loop that the batched engines are compared with."""
    body = scene.object_body
    n, n_lift = trial_steps(schedule)
    heights, axes, forces = [], [], []
    starts = start_postures(scene, inputs.q, inputs.q_desired, schedule.approach_m)
    for i in range(len(inputs)):
        m, data = _start_trial_c(scene, inputs, i, starts[i])
        y0 = data.xpos[body][1]
        height = np.empty(n)
        force = np.full(len(scene.fingertip_bodies), np.nan)
        for k in range(n):
            _step_c(scene, schedule, m, data, k, starts[i], inputs.q_desired[i])
            height[k] = data.xpos[body][1] - y0
            if k + 1 == n_lift:
                force = fingertip_forces_c(scene, m, data)
        if any(data.warning[w].number for w in _DIVERGED):
            height[:] = np.nan  # MuJoCo reset a diverged state: not a result
        heights.append(height)
        axes.append(data.xmat[body].reshape(3, 3)[:, 1].copy())
        forces.append(force)
        if progress:
            progress(1)
    return _outcomes(scene, schedule, heights, axes, forces, "c-serial")


_DIVERGED = (mujoco.mjtWarning.mjWARN_BADQPOS, mujoco.mjtWarning.mjWARN_BADQVEL,
             mujoco.mjtWarning.mjWARN_BADQACC)


def fingertip_forces_c(scene, m, data) -> np.ndarray:
    """Summed contact normal force [N] between the object and each fingertip body."""
    out = np.zeros(len(scene.fingertip_bodies))
    wrench = np.zeros(6)
    for i in range(data.ncon):
        contact = data.contact[i]
        geoms = (contact.geom1, contact.geom2)
        if scene.object_geom not in geoms:
            continue
        other = m.geom_bodyid[geoms[1] if geoms[0] == scene.object_geom else geoms[0]]
        where = np.flatnonzero(scene.fingertip_body_ids == other)
        if where.size:
            mujoco.mj_contactForce(m, data, i, wrench)
            out[where[0]] += wrench[0]
    return out
