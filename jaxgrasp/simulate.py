"""Simulated grasp trials (issue 7, in progress): the hand MJCF, the object, a table,
the compliance controller (1) with the desired posture of (30), close - hold -
lift - hold, and outcome groups A-D as in the paper's Fig. 7. MuJoCo's C engine
for now; the batched MJX path is not built yet (with the 64-sided prism MJX warns
about cap faces of more than 20 vertices and lets the object fall through the
table; with a 16-sided prism it holds the object but its fingertip forces are
lopsided, and the C engine drops that prism too: see the closing note of the
session that added this module). `sections` sets the prism's sides.

Scene (`scene_xml`):
  * the hand MJCF inside a body `lift` on a vertical slide joint (along the
    paper's -y gravity) driven by a stiff position actuator: lifting through a
    joint, not by teleporting a mocap body, so that MuJoCo sees the fingertip
    velocities and friction acts (a mocap lift let the fingertips slide off
    with almost no friction force in a prototype);
  * every hand body with gravcomp="1": the planned torques J^T E gamma are the
    controller's, and link weights (about 0.02 N m on the stand-in's flexion
    joints, a quarter of the Table II torques) would otherwise eat into them;
  * the object as a free body (cylinders as 64-sided convex prisms,
    objects.to_mjcf) of mass load / g with its CM displaced by `cm_offset`,
    friction mu_s (and mu_m for the soft finger's torsional friction, condim
    4; condim 3 for FPC), contact solref (0.002, 1) (two timesteps) and the
    elliptic cone with impratio 10 (stiff, non-creeping friction);
  * a table under the object that collides with the object only.

Controller: position actuators of gain K (the hand's kp) and force range
tau_max; the set point ramps from the grasp posture q to q_d = q + K^-1 J^T E
gamma* (30) over `close_s`, is held, then the lift joint rises by `lift_m`
over `lift_s`, and everything holds for `hold_s`.

Outcome (`classify`), from the object's height change dy relative to the lift
and its tilt (the angle between its axis and the world y axis):
  A  lifted (dy reached 0.5 lift), still at >= 0.5 lift at the end, tilt < 5 deg;
  B  lifted, but at the end tilted >= 5 deg or slipped to between 0.2 and 0.5 lift;
  C  lifted, then dropped (below 0.2 lift at the end);
  D  never lifted (dy stayed below 0.5 lift).
"""

from __future__ import annotations

import dataclasses
import re

import mujoco
import numpy as np

from . import objects

GRAVITY = 9.81
TILT_DEG = 5.0


@dataclasses.dataclass(frozen=True)
class Schedule:
    """Timings [s] and lift height [m] of a trial; MuJoCo timestep [s]."""

    close_s: float = 0.3
    settle_s: float = 0.2
    lift_s: float = 0.5
    hold_s: float = 0.5
    lift_m: float = 0.03
    timestep: float = 0.001


def scene_xml(hand_xml: str, obj, model: str = "fpc", load: float = 1.0, mu_s: float = 0.3,
              mu_m: float = 0.1, cm_offset=(0.0, 0.0, 0.0), object_offset=(0.0, 0.0, 0.0),
              timestep: float = 0.001, sections: int = objects.PRISM_SECTIONS) -> str:
    """The trial scene (module docstring) from a hand MJCF text whose world frame is
    the object frame (as the stand-in's is). object_offset [m]: the object's
    position error relative to the hand (a contact-position error)."""
    if model not in ("fpc", "soft"):
        raise ValueError(f"model: expected 'fpc' or 'soft', got {model!r}")
    if not load > 0:
        raise ValueError(f"load: expected a positive weight [N], got {load}")
    start = hand_xml.index("<worldbody>") + len("<worldbody>")
    end = hand_xml.index("</worldbody>")
    inner = re.sub(r"<body ", '<body gravcomp="1" ', hand_xml[start:end])
    condim = "3" if model == "fpc" else "4"
    fragments = objects.to_mjcf(
        obj, name="object", pos=tuple(object_offset), mass=load / GRAVITY, sections=sections,
        geom_attributes={"friction": f"{mu_s} {mu_m if model == 'soft' else 0.0} 0.0001",
                         "condim": condim, "solref": "0.002 1", "priority": "1",
                         "contype": "5", "conaffinity": "7"})
    body = fragments.body
    if any(cm_offset):
        # The CM moves in the object frame: an explicit inertial at the offset
        # (with an inertial element, MuJoCo ignores the geom's mass).
        inertia = _inertia_of(fragments, load / GRAVITY)
        body = body.replace("<geom ", f'<inertial pos="{_numbers(cm_offset)}" '
                            f'mass="{load / GRAVITY!r}" diaginertia="{_numbers(inertia)}"/><geom ', 1)
    bottom = _lowest_point(obj) + object_offset[1]
    table = (f'<body name="table" pos="0 {bottom - 0.01!r} 0"><geom name="table" type="box" '
             'size="0.15 0.01 0.15" contype="4" conaffinity="4" rgba="0.3 0.5 0.3 1"/></body>')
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


def _lowest_point(obj) -> float:
    mesh = objects.to_trimesh(obj)
    return float(np.asarray(mesh.vertices)[:, 1].min())


def _inertia_of(fragments, mass: float):
    spec = mujoco.MjModel.from_xml_string(
        f"<mujoco><asset>{fragments.asset}</asset><worldbody>{fragments.body}</worldbody></mujoco>")
    return spec.body_inertia[1] * mass / spec.body_mass[1]


@dataclasses.dataclass(frozen=True)
class Trial:
    """One simulated trial: the object's height above its start [m] over time,
    its final tilt [deg], the fingertip contact normal forces [N] at the end of
    the settle phase (before the lift), and the outcome group."""

    time: np.ndarray
    height: np.ndarray
    tilt_deg: float
    hold_normal_forces: dict
    group: str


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


def run_trial(xml: str, joint_names, q, q_desired, schedule: Schedule = Schedule(),
              fingertip_bodies=()) -> Trial:
    """Simulate one trial with MuJoCo's C engine (mj_step)."""
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    address = np.array([model.joint(n).qposadr[0] for n in joint_names])
    actuators = np.array([model.actuator(n).id for n in joint_names])
    lift_act = model.actuator("lift").id
    data.qpos[address] = q
    mujoco.mj_forward(model, data)
    obj = model.body("object").id
    y0 = data.xpos[obj][1]
    axis0 = data.xmat[obj].reshape(3, 3)[:, 1].copy()
    s = schedule
    t_lift = s.close_s + s.settle_s
    total = t_lift + s.lift_s + s.hold_s
    times, heights, forces = [], [], {}
    while data.time < total - 1e-12:
        t = data.time
        a = min(t / s.close_s, 1.0)
        data.ctrl[actuators] = q + a * (np.asarray(q_desired) - q)
        data.ctrl[lift_act] = s.lift_m * min(max(t - t_lift, 0.0) / s.lift_s, 1.0)
        mujoco.mj_step(model, data)
        times.append(data.time)
        heights.append(data.xpos[obj][1] - y0)
        if not forces and data.time >= t_lift - 0.5 * s.timestep:
            forces = contact_normal_forces(model, data, obj, fingertip_bodies)
    axis = data.xmat[obj].reshape(3, 3)[:, 1]
    tilt = float(np.degrees(np.arccos(np.clip(axis @ axis0, -1.0, 1.0))))
    heights = np.array(heights)
    return Trial(time=np.array(times), height=heights, tilt_deg=tilt, hold_normal_forces=forces,
                 group=classify(heights, tilt, s.lift_m))


def contact_normal_forces(model, data, body: int, others=()) -> dict:
    """Summed contact normal force [N] on `body` per touching body name (those in
    `others`, or all)."""
    out = {}
    for i in range(data.ncon):
        contact = data.contact[i]
        b1, b2 = model.geom_bodyid[contact.geom1], model.geom_bodyid[contact.geom2]
        if body not in (b1, b2):
            continue
        name = model.body(b2 if b1 == body else b1).name
        if others and name not in others:
            continue
        wrench = np.zeros(6)
        mujoco.mj_contactForce(model, data, i, wrench)
        out[name] = out.get(name, 0.0) + float(wrench[0])
    return out


@dataclasses.dataclass(frozen=True)
class Perturbation:
    """Seeded trial perturbations: the object displaced by up to p_max [m] in the
    plane normal to gravity (a contact-position error on the surface), its weight
    uniform in [mass_fraction_min, 1] x load, its CM uniform in the CM box
    (half-widths [m])."""

    p_max: float = 0.003
    mass_fraction_min: float = 0.5
    cm_box: tuple = (0.0, 0.0, 0.0)

    def draw(self, rng: np.random.Generator):
        angle = rng.uniform(0.0, 2 * np.pi)
        radius = self.p_max * np.sqrt(rng.uniform())
        offset = (radius * np.cos(angle), 0.0, radius * np.sin(angle))
        weight = rng.uniform(self.mass_fraction_min, 1.0)
        cm = tuple(rng.uniform(-1.0, 1.0, 3) * np.asarray(self.cm_box))
        return offset, weight, cm


def run_trials(hand_xml: str, obj, joint_names, q, q_desired, n: int, seed: int, *,
               model: str = "fpc", load: float = 1.0, perturbation: Perturbation = Perturbation(),
               schedule: Schedule = Schedule(), mu_s: float = 0.3, mu_m: float = 0.1) -> list[dict]:
    """n seeded trials (trial 0 unperturbed); one record per trial with its group."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        offset, weight, cm = ((0.0, 0.0, 0.0), 1.0, (0.0, 0.0, 0.0)) if i == 0 else \
            perturbation.draw(rng)
        xml = scene_xml(hand_xml, obj, model=model, load=load * weight, mu_s=mu_s, mu_m=mu_m,
                        cm_offset=cm, object_offset=offset, timestep=schedule.timestep)
        trial = run_trial(xml, joint_names, q, q_desired, schedule)
        out.append({"trial": i, "group": trial.group, "object_offset_m": list(offset),
                    "weight_N": load * weight, "cm_offset_m": list(cm),
                    "final_height_m": float(trial.height[-1]), "tilt_deg": trial.tilt_deg})
    return out
