"""MJCF hands: forward kinematics, fingertip points and contact Jacobians through MJX.

A hand is an MJCF file loaded with mujoco and mirrored to MJX (`mjx.put_model`),
so kinematics, Jacobians and dJ/dq are JAX functions of the posture q (and of
the model's arrays, which the stand-in calibration differentiates). Kernels are
written for one posture; batch them with `jax.vmap`.

Fingertips, either
  * described by a mapping (`hand_config`: a TOML / YAML hand description, or
    the `fingertips` argument of `load_hand`) naming the body (a URDF link),
    site or geom of each fingertip, its radius and position; the model file
    needs no edits (the Shadow hand of the mujoco-mjx wheel is registered
    this way, each distal pad a sphere fitted to its collision mesh); or
  * marked in the model by the naming convention (docs/hands-and-objects.md):
    a geom or site whose name starts with ``fingertip`` marks a fingertip, the
    rest of its name (after ``fingertip``, stripped of ``_``) names the
    finger; it must be a sphere (its radius is size[0]) or a capsule, whose
    contact surface is its distal hemisphere (the end at +half-length along
    its local z); fingertips are ordered as the MJCF defines them (geoms,
    then sites).
Each finger's joints are the hinge/slide joints on the kinematic chain from
the world to its fingertip body (shared joints such as a wrist belong to every
finger). Torque limits come from the actuators' force ranges (the smaller of
|lower|, |upper|; `gear` divides) or, for a URDF, its joints' effort limits;
joint stiffness K from position actuators' kp; both can be overridden by
joint name.

Units SI; positions in the hand's MJCF world frame unless a pose is applied.
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import hashlib
import io
from importlib import resources
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

with contextlib.redirect_stdout(io.StringIO()):
    # mujoco.mjx prints "Failed to import warp" on stdout when warp is absent.
    from mujoco import mjx

from jaxgrasp import data
from jaxgrasp.core.errors import FieldError
from jaxgrasp.core.types import pytree_dataclass, static_field
from jaxgrasp.robot import hand_config
from jaxgrasp.runtime.devices import local_device

FINGERTIP_PREFIX = "fingertip"
SHIPPED_HANDS_DIR = data.path("hands")


class HandError(FieldError):
    """A hand that cannot be used; names the field (or file) and what was expected."""


@pytree_dataclass
class Hand:
    """A hand model ready for batched kinematics.

    model: the MJX model (a pytree: its arrays can be differentiated);
    tip_body (nf,) body ids of the fingertip bodies; tip_center (nf, 3) the
    fingertip sphere centres in their body frames [m]; tip_radius (nf,) [m];
    tau_max (nq,) joint torque limits [N m]; stiffness (nq,) joint stiffness K
    of (1) [N m / rad]; q_lower, q_upper (nq,) joint ranges; finger_joints
    (nf, nq) 1 where joint k moves fingertip f.
    Static: name, finger_names, joint_names, finger_chains (per finger, the
    indices of the joints of finger_joints), and the fingerprint (SHA-1 of the
    compiled model) under which `mj`, the compiled MjModel, is kept.
    """

    model: mjx.Model
    tip_center: jax.Array
    tip_radius: jax.Array
    tau_max: jax.Array
    stiffness: jax.Array
    q_lower: jax.Array
    q_upper: jax.Array
    finger_joints: jax.Array
    tip_body: tuple = static_field()
    name: str = static_field()
    finger_names: tuple = static_field()
    joint_names: tuple = static_field()
    fingerprint: str = static_field()
    finger_chains: tuple = static_field()

    @property
    def mj(self) -> mujoco.MjModel:
        """The compiled MjModel (kept outside the pytree, keyed by its fingerprint, so
        two loads of one MJCF share jit caches)."""
        return _COMPILED[self.fingerprint]

    @property
    def num_joints(self) -> int:
        return len(self.joint_names)

    @property
    def chain_mask(self) -> np.ndarray:
        """(nf, nq) bool: finger_joints from the static finger_chains, so that it
        is concrete also where the hand is traced (shapes, masks of (26))."""
        mask = np.zeros((len(self.finger_chains), self.num_joints), bool)
        for f, joints in enumerate(self.finger_chains):
            mask[f, list(joints)] = True
        return mask

    @property
    def num_fingers(self) -> int:
        return len(self.finger_names)

    def finger_index(self, name: str) -> int:
        if name not in self.finger_names:
            raise HandError("finger", f"unknown finger {name!r}; this hand has {list(self.finger_names)}")
        return self.finger_names.index(name)

    @property
    def q_start(self) -> np.ndarray:
        """IK start posture: the MJCF keyframe "ik_start" if any, else mid-range
        (qpos0 for unlimited joints), so fingers start bent, away from the
        straight-finger singularity."""
        for k in range(self.mj.nkey):
            if self.mj.key(k).name == "ik_start":
                return np.array(self.mj.key(k).qpos)
        lo, hi = np.asarray(self.q_lower), np.asarray(self.q_upper)
        return np.where(np.isfinite(lo) & np.isfinite(hi), 0.5 * (lo + hi), self.mj.qpos0)

    @property
    def q_default(self) -> np.ndarray:
        """The model's reference posture qpos0, clipped to the joint ranges."""
        return np.clip(self.mj.qpos0, np.asarray(self.q_lower), np.asarray(self.q_upper))


# ----------------------------------------------------------------- loading

_COMPILED: dict[str, mujoco.MjModel] = {}


def _remember(model: mujoco.MjModel) -> str:
    """Fingerprint of a compiled model (SHA-1 of its binary form); keeps the model."""
    buffer = np.zeros(mujoco.mj_sizeModel(model), dtype=np.uint8)
    mujoco.mj_saveModel(model, None, buffer)
    key = hashlib.sha1(buffer.tobytes()).hexdigest()
    _COMPILED.setdefault(key, model)
    return key


def _fit_pad_sphere(model: mujoco.MjModel, body_id: int, depth: float = 0.008):
    """A sphere fitted (least squares) to the distal 8 mm of a body's collision mesh.

    Used for hands whose fingertips are meshes (the Shadow hand's distal pads):
    the vertices within `depth` of the mesh's far end along the body's +z.
    """
    points = []
    for g in range(model.ngeom):
        if model.geom_bodyid[g] != body_id or model.geom_type[g] != mujoco.mjtGeom.mjGEOM_MESH:
            continue
        if model.geom_contype[g] == 0 and model.geom_conaffinity[g] == 0:
            continue  # visual only
        mesh = model.geom_dataid[g]
        start, count = model.mesh_vertadr[mesh], model.mesh_vertnum[mesh]
        vert = model.mesh_vert[start:start + count]
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, model.geom_quat[g])
        points.append(vert @ rot.reshape(3, 3).T + model.geom_pos[g])
    if not points:
        raise HandError("fingertip", f"body {model.body(body_id).name!r} has no collision mesh")
    points = np.concatenate(points)
    tip = points[points[:, 2] > points[:, 2].max() - depth]
    # |p - c|^2 = r^2  <=>  2 p.c + (r^2 - |c|^2) = |p|^2, linear in (c, k).
    A = np.column_stack([2 * tip, np.ones(len(tip))])
    sol, *_ = np.linalg.lstsq(A, (tip**2).sum(1), rcond=None)
    center = sol[:3]
    radius = float(np.sqrt(sol[3] + center @ center))
    return center, radius


def _shadow_config() -> hand_config.HandConfig:
    """The Shadow hand of the mujoco-mjx wheel, unedited: each distal pad a sphere
    fitted to its collision mesh."""
    path = Path(str(resources.files("mujoco.mjx") / "test_data" / "shadow_hand" / "right_hand.xml"))
    return hand_config.HandConfig(model=path, name="shadow", fingertips=tuple(
        hand_config.FingertipSpec(finger=finger, element="body", name=f"rh_{finger}distal")
        for finger in ("ff", "mf", "rf", "lf", "th")))


def _standin_config() -> hand_config.HandConfig:
    """The Kanazawa stand-in: its fingertips marked in its MJCF by the naming convention."""
    return hand_config.HandConfig(model=SHIPPED_HANDS_DIR / "kanazawa_standin.xml",
                                  name="kanazawa_standin", fingertips=())


REGISTRY = {"kanazawa_standin": _standin_config, "shadow": _shadow_config}
"""Hands known by name: a function returning each one's `hand_config.HandConfig`
(no fingertips: the model's own markers)."""


MJCF_FILES = {"kanazawa_standin": SHIPPED_HANDS_DIR / "kanazawa_standin.xml"}


def mjcf_text(source) -> str:
    """The MJCF text of a hand given by registry name, model path or hand
    description, for scenes built around it (jaxgrasp.sim.simulate). Scenes
    need one self-contained MJCF file: the registered hands with one are
    `MJCF_FILES` (the Shadow hand's meshes are files beside its MJCF)."""
    if isinstance(source, str) and source in REGISTRY:
        if source not in MJCF_FILES:
            raise HandError("hand", f"{source!r} has no self-contained MJCF file to build a "
                            f"scene from (its meshes are files beside it); hands with one: "
                            f"{sorted(MJCF_FILES)} or an MJCF path")
        return MJCF_FILES[source].read_text()
    config = config_for(source)
    if _is_urdf(config.model):
        raise HandError("hand", f"{str(config.model)!r} is a URDF; simulated scenes are built "
                        "from MJCF (convert it with MuJoCo's compile tool)")
    return config.model.read_text()


def config_for(source) -> hand_config.HandConfig:
    """The HandConfig of a registry name, a hand description file (TOML / YAML)
    or a model file (MJCF / URDF, fingertips by the naming convention)."""
    if isinstance(source, hand_config.HandConfig):
        return source
    if isinstance(source, str) and source in REGISTRY:
        return REGISTRY[source]()
    path = Path(source)
    if not path.is_file():
        raise HandError("hand", f"{str(source)!r} is neither a known hand {sorted(REGISTRY)} "
                        "nor a file (MJCF, URDF, or a hand description .toml / .yaml)")
    if path.suffix.lower() in hand_config.CONFIG_SUFFIXES:
        try:
            return hand_config.read(path)
        except hand_config.HandConfigError as error:
            raise HandError(f"{path.name}: {error.field}", error.message) \
                from error
    return hand_config.HandConfig(model=path, name=path.stem, fingertips=())


def _spec_from(config: hand_config.HandConfig) -> mujoco.MjSpec:
    """The model file as an MjSpec; a URDF keeps every link a body (no fusing of
    fixed links, so that a fingertip link can be named)."""
    try:
        spec = mujoco.MjSpec.from_file(str(config.model))
    except Exception as exc:  # mujoco raises ValueError with the parser's message
        raise HandError("hand", f"cannot load {str(config.model)!r}: {exc}") from exc
    if _is_urdf(config.model):
        spec.compiler.fusestatic = False
    return spec


def _is_urdf(path: Path) -> bool:
    if path.suffix.lower() == ".urdf":
        return True
    with open(path, "rb") as file:
        return b"<robot" in file.read(4096)


def _urdf_efforts(path: Path) -> dict[str, float]:
    """{joint name: effort limit [N m]} of a URDF's <limit effort=...> (MuJoCo's
    URDF compiler does not keep them)."""
    import xml.etree.ElementTree as ET
    efforts = {}
    for joint in ET.parse(path).getroot().iter("joint"):
        limit = joint.find("limit")
        if limit is not None and limit.get("effort") and joint.get("name"):
            try:
                efforts[joint.get("name")] = abs(float(limit.get("effort")))
            except ValueError:
                raise HandError(f"{path.name}: joint {joint.get('name')!r} limit.effort",
                                f"expected a number [N m], got {limit.get('effort')!r}") from None
    return efforts


def _element_tip(model: mujoco.MjModel, tip: hand_config.FingertipSpec):
    """(finger, body id, centre in body frame, radius) of one mapped fingertip."""
    field = f"fingertips.{tip.finger}.{tip.key or tip.element}"
    kinds = {"body": mujoco.mjtObj.mjOBJ_BODY, "site": mujoco.mjtObj.mjOBJ_SITE,
             "geom": mujoco.mjtObj.mjOBJ_GEOM}
    index = mujoco.mj_name2id(model, kinds[tip.element], tip.name)
    if index < 0:
        names = [mujoco.mj_id2name(model, kinds[tip.element], i) for i in
                 range({"body": model.nbody, "site": model.nsite, "geom": model.ngeom}[tip.element])]
        raise HandError(field, f"no {tip.element} named {tip.name!r}; the model has "
                        f"{[n for n in names if n]}")
    if tip.element == "body":
        if tip.radius is None:
            center, radius = _fit_pad_sphere(model, index, tip.fit_depth)
            return tip.finger, index, center, radius
        return tip.finger, index, np.array(tip.pos or (0.0, 0.0, 0.0)), tip.radius
    item = model.site(index) if tip.element == "site" else model.geom(index)
    body = int(item.bodyid[0])
    if tip.radius is not None and tip.pos is not None:
        return tip.finger, body, np.array(tip.pos), tip.radius
    center, radius = _shape_tip(item, field, any_shape=tip.radius is not None)
    return tip.finger, body, center, radius if tip.radius is None else tip.radius


def _shape_tip(item, field: str, any_shape: bool = False):
    """(centre in body frame, radius) of a sphere, or of a capsule's distal end;
    with any_shape, another shape's centre (its radius is then given)."""
    shape = int(item.type[0])
    if shape == mujoco.mjtGeom.mjGEOM_CAPSULE:
        offset = np.array([0.0, 0.0, item.size[1]])
    elif shape == mujoco.mjtGeom.mjGEOM_SPHERE or any_shape:
        offset = np.zeros(3)
    else:
        raise HandError(field, "expected a sphere or capsule geom/site (or give radius)")
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, item.quat)
    return item.pos + rot.reshape(3, 3) @ offset, float(item.size[0])


def _fingertips(model: mujoco.MjModel):
    """[(finger name, body id, centre in body frame, radius)] from the naming convention."""
    tips = []
    for kind, count, obj in ((mujoco.mjtObj.mjOBJ_GEOM, model.ngeom, model.geom),
                             (mujoco.mjtObj.mjOBJ_SITE, model.nsite, model.site)):
        for i in range(count):
            name = mujoco.mj_id2name(model, kind, i) or ""
            if not name.startswith(FINGERTIP_PREFIX):
                continue
            item = obj(i)
            center, radius = _shape_tip(item, f"fingertip {name!r}")
            finger = name[len(FINGERTIP_PREFIX):].strip("_") or name
            tips.append((finger, int(item.bodyid[0]), center, radius))
    return tips


def _chain_joints(model: mujoco.MjModel, body_id: int) -> np.ndarray:
    """(nq,) 1 for the joints on the chain from the world to `body_id`."""
    mask = np.zeros(model.nq)
    b = body_id
    while b > 0:
        for j in range(model.body_jntadr[b], model.body_jntadr[b] + model.body_jntnum[b]):
            mask[model.jnt_qposadr[j]] = 1.0
        b = model.body_parentid[b]
    return mask


def _actuated_limits(model: mujoco.MjModel):
    """(tau_max, stiffness) per joint from the joint actuators' force ranges and kp."""
    tau = np.full(model.nq, np.inf)
    stiffness = np.zeros(model.nq)
    for a in range(model.nu):
        if model.actuator_trntype[a] != mujoco.mjtTrn.mjTRN_JOINT:
            continue
        k = model.jnt_qposadr[model.actuator_trnid[a, 0]]
        gear = abs(model.actuator_gear[a, 0])
        if model.actuator_forcelimited[a]:
            lo, hi = model.actuator_forcerange[a]
            tau[k] = min(tau[k], min(abs(lo), abs(hi)) * gear)
        is_position = (model.actuator_gaintype[a] == mujoco.mjtGain.mjGAIN_FIXED
                       and model.actuator_biastype[a] == mujoco.mjtBias.mjBIAS_AFFINE
                       and model.actuator_biasprm[a, 1] == -model.actuator_gainprm[a, 0])
        if is_position:
            stiffness[k] += model.actuator_gainprm[a, 0] * gear**2
    return tau, stiffness


def _by_joint_name(joint_names, values: dict | None, default, field: str) -> np.ndarray:
    """Per-joint array from `default` (nq,) with entries overridden by joint name."""
    out = np.array(default, dtype=float)
    for key, value in (values or {}).items():
        if key not in joint_names:
            raise HandError(f"{field}.{key}", f"unknown joint; joints are {list(joint_names)}")
        out[joint_names.index(key)] = float(value)
    return out


def _kinematics_model(mj: mujoco.MjModel) -> mjx.Model:
    """The MJX model of the hand's kinematics. MJX refuses models with geom
    pairs it cannot collide (a URDF's cylinders against boxes); kinematics do
    not collide, so such a model goes to MJX with its collisions switched off."""
    try:
        return mjx.put_model(mj, device=local_device())
    except NotImplementedError:
        quiet = copy.copy(mj)
        quiet.geom_contype[:] = 0
        quiet.geom_conaffinity[:] = 0
        return mjx.put_model(quiet, device=local_device())


def load_hand(source, tau_max: dict | None = None, stiffness: dict | None = None,
              fingertips: dict | None = None) -> Hand:
    """Load a hand: a registry name (`REGISTRY`: "kanazawa_standin", "shadow"), an
    MJCF or URDF file, or a hand description (.toml / .yaml, `hand_config`).

    fingertips: {finger: {body | link | site | geom: name, radius, pos}}, the
    mapping of `hand_config` (it replaces the description's and the naming
    convention's fingertips). tau_max / stiffness: {joint name: value}
    overrides of the description's, the actuators' and (URDF) the joints'
    effort limits, in that order of precedence. Every joint must be a hinge or
    slide (nq == nv) and end with a finite, positive torque limit.
    """
    config = config_for(source)
    if fingertips is not None:
        try:
            config = dataclasses.replace(config, fingertips=hand_config.fingertips(fingertips))
        except hand_config.HandConfigError as error:
            raise HandError(error.field, error.message) from error
    name, spec = config.name, _spec_from(config)
    try:
        mj = spec.compile()
    except Exception as exc:
        raise HandError("hand", f"model {name!r} does not compile: {exc}") from exc
    if mj.nq != mj.nv or np.any((mj.jnt_type == mujoco.mjtJoint.mjJNT_FREE)
                                | (mj.jnt_type == mujoco.mjtJoint.mjJNT_BALL)):
        raise HandError("hand", f"{name!r}: only hinge and slide joints are supported (a fixed base)")
    tips = ([_element_tip(mj, tip) for tip in config.fingertips] if config.fingertips
            else _fingertips(mj))
    if not tips:
        raise HandError("hand", f"{name!r} has no fingertips: give a fingertips mapping "
                        f"(docs/hands-and-objects.md) or name sphere/capsule geoms or sites "
                        f"'{FINGERTIP_PREFIX}_<finger>'")
    joint_names = tuple(mujoco.mj_id2name(mj, mujoco.mjtObj.mjOBJ_JOINT, j) or f"joint{j}"
                        for j in np.argsort(mj.jnt_qposadr))
    tau, kp = _actuated_limits(mj)
    if _is_urdf(config.model):
        efforts = {k: v for k, v in _urdf_efforts(config.model).items() if k in joint_names}
        tau = _by_joint_name(joint_names, {k: v for k, v in efforts.items() if v > 0}, tau,
                             "tau_max")
    for overrides in (config.tau_max, tau_max):
        tau = _by_joint_name(joint_names, overrides, tau, "tau_max")
    for overrides in (config.stiffness, stiffness):
        kp = _by_joint_name(joint_names, overrides, kp, "stiffness")
    bad = [joint_names[k] for k in range(mj.nq) if not (np.isfinite(tau[k]) and tau[k] > 0)]
    if bad:
        raise HandError("tau_max", f"joints {bad} have no actuator force range; give tau_max "
                        "overrides (positive N m) for them")
    limited = mj.jnt_limited.astype(bool)
    lower = np.where(limited, mj.jnt_range[:, 0], -np.inf)
    upper = np.where(limited, mj.jnt_range[:, 1], np.inf)
    finger_joints = np.stack([_chain_joints(mj, t[1]) for t in tips])
    # jax.device_put, not jnp.asarray: in eager mode jnp.asarray of a host
    # array runs a small compiled program per shape (a new process loads each).
    put = jax.device_put
    return Hand(
        model=_kinematics_model(mj), tip_center=put(np.stack([t[2] for t in tips])),
        tip_radius=put(np.array([t[3] for t in tips])), tau_max=put(tau),
        stiffness=put(kp), q_lower=put(lower), q_upper=put(upper),
        finger_joints=put(finger_joints),
        tip_body=tuple(t[1] for t in tips), name=name, finger_names=tuple(t[0] for t in tips),
        joint_names=joint_names, fingerprint=_remember(mj),
        finger_chains=tuple(tuple(int(k) for k in np.flatnonzero(row)) for row in finger_joints))


# -------------------------------------------------------------- kinematics

def kinematics(hand: Hand, q) -> mjx.Data:
    """MJX forward kinematics and subtree centres of mass (what `mjx.jac` needs)."""
    data = mjx.make_data(hand.model, device=local_device())
    data = data.replace(qpos=jnp.asarray(q, dtype=hand.model.body_pos.dtype))
    data = mjx.kinematics(hand.model, data)
    return mjx.com_pos(hand.model, data)


def body_point(data: mjx.Data, body: int, local_point):
    """World position of a point fixed in `body` (local coordinates)."""
    return data.xpos[body] + data.xmat[body] @ local_point


def tip_centers_at(hand: Hand, data: mjx.Data):
    """(nf, 3) world positions of the fingertip sphere centres, from `kinematics`."""
    return jnp.stack([body_point(data, b, hand.tip_center[i])
                      for i, b in enumerate(hand.tip_body)])


def tip_centers(hand: Hand, q):
    """(nf, 3) world positions of the fingertip sphere centres at posture q."""
    return tip_centers_at(hand, kinematics(hand, q))


def point_jacobians_at(hand: Hand, data: mjx.Data, local_points):
    """`point_jacobians` from the posture's `kinematics`."""
    rows = [mjx.jac(hand.model, data, body_point(data, b, local_points[i]), b)
            for i, b in enumerate(hand.tip_body)]
    jacp = jnp.stack([r[0].T for r in rows])
    jacr = jnp.stack([r[1].T for r in rows])
    return jacp, jacr


def point_jacobians(hand: Hand, q, local_points):
    """Translational and rotational Jacobians (nf, 3, nq) of body-fixed points.

    local_points (nf, 3): one point per fingertip, in its body frame. The
    translational rows are d(point)/dq (mj_jac's jacp); the rotational rows are
    the body's angular velocity per joint velocity (jacr).
    """
    return point_jacobians_at(hand, kinematics(hand, q), local_points)


def point_jacobian_dq_at(hand: Hand, data: mjx.Data, jacp):
    """`point_jacobian_dq` from the posture's `kinematics` and the points'
    translational Jacobians jacp (nf, 3, nq) (`point_jacobians_at`)."""
    mj = hand.mj
    dof_joint = np.argsort(mj.jnt_qposadr)  # joint id of each dof (nq == nv)
    hinge = (mj.jnt_type[dof_joint] == mujoco.mjtJoint.mjJNT_HINGE).astype(float)
    axis = data.xaxis[dof_joint]  # (nq, 3), world frame
    nq = len(dof_joint)
    before = np.arange(nq)[None, :] <= np.arange(nq)[:, None]  # [k, l]: l <= k
    columns = jnp.swapaxes(jacp, 1, 2)  # (nf, nq, 3): J_k as rows
    # [f, k, l] = a_l x J_k and a_k x J_l.
    turns_k = jnp.cross(axis[None, None, :, :], columns[:, :, None, :])
    moves_k = jnp.cross(axis[None, :, None, :], columns[:, None, :, :])
    weight_turns = before * hinge[None, :]
    weight_moves = ~before * hinge[:, None]
    chain = hand.chain_mask
    pair = (chain[:, :, None] & chain[:, None, :]).astype(float)  # (nf, nq, nq)
    d = (turns_k * weight_turns[None, :, :, None]
         + moves_k * weight_moves[None, :, :, None]) * pair[..., None]
    return jnp.moveaxis(d, -1, 1)  # (nf, 3, nq, nq): [f, a, k, l]


def point_jacobian_dq(hand: Hand, q, local_points):
    """(nf, 3, nq, nq) d jacp[f, a, k] / d q_l of body-fixed points, in closed form.

    On one chain the dofs are numbered root to tip, so joint l either moves
    joint k (l <= k) or is moved by it (l > k). A hinge l <= k turns the whole
    subchain beyond it, column J_k included, about its axis a_l: dJ_k/dq_l =
    a_l x J_k (0 for a slide l, which only translates it). For l > k, joint
    k's axis and anchor stay put while the point moves by J_l: dJ_k/dq_l =
    a_k x J_l for a hinge k (0 for a slide k, whose column is its axis). Joints
    off the finger's chain give 0. Equal to forward-mode AD through MJX's
    kinematics (tested) at a fraction of its cost.
    """
    data = kinematics(hand, q)
    return point_jacobian_dq_at(hand, data, point_jacobians_at(hand, data, local_points)[0])


def world_to_local_at(hand: Hand, data: mjx.Data, points):
    """`world_to_local` from the posture's `kinematics`."""
    return jnp.stack([data.xmat[b].T @ (points[i] - data.xpos[b])
                      for i, b in enumerate(hand.tip_body)])


def world_to_local(hand: Hand, q, points):
    """Body-frame coordinates (nf, 3) of world points (nf, 3), one per fingertip body."""
    return world_to_local_at(hand, kinematics(hand, q), points)
