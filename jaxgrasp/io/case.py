"""JSON grasp cases: contacts and Jacobians from the user's own kinematics.

A case is one JSON object (schema in the README, "Grasp-case files"). Every
field is validated; unknown fields are refused. A mistake raises `CaseError`
naming the field and what was expected; the CLI prints it on one line.

Limits (`settings.RANGES`, `settings.MAX_FACETS` and the constants below), so that no accepted case can
overflow float64 in LP (29), make it too ill-scaled to solve or too large to
build: a case of at most MAX_CASE_BYTES nested at most MAX_JSON_DEPTH deep,
no key twice in an object; every number within its field's range; 3 to MAX_FACETS facets, at most
MAX_CONTACTS contacts, MAX_JOINTS joints, MAX_VERTICES REWS vertices and an
LP of at most MAX_LP_ROWS rows.
"""

from __future__ import annotations

import json
import math
import re
from typing import Any

import numpy as np

from jaxgrasp.core import frames, grasp, rews
from jaxgrasp.core.settings import MAX_FACETS, MAX_MAGNITUDE, RANGES
from jaxgrasp.core.types import (ContactModel, Contacts, Formulation, GraspProblem, NmuFriction,
                                 chain_indices)

UNIT_TOL = 1e-6  # |norm - 1| allowed for normals and tangents, and |t . n|

MAX_CASE_BYTES = 64 * 2**20
"""Largest case (a .json file or one .jsonl line): 64 MiB, twice a case of 16
contacts on 128 joints with every dJ/dq entry written out."""

MAX_JSON_DEPTH = 32
"""Deepest nesting of arrays and objects (a case needs 7: contacts[c].jacobian_dq[a][k][l])."""

MIN_POSITIVE = 1e-9
"""Smallest largest entry of a contact Jacobian's position rows unless they
are all 0: (26) takes their pseudo-inverse."""

def _range(field: str):
    name = field.split("].")[-1] if "]." in field else field
    return RANGES.get(name, (MAX_MAGNITUDE, None))


MAX_LP_ROWS = 2**16
"""Most rows of the case's LP (29) as its grasp family builds it (facets and
joints padded to their buckets, `family.py`): a batch of 64 such LPs of 8
soft contacts takes about 1 GB. A soft finger's LP has 2^nc copies of its
friction and torque rows (`program.enumerate_signs`): 8 soft contacts with
8 facets and 32 joints have 49,160 rows; with 16 facets they are refused."""

MAX_CONTACTS = {"fpc": 16, "soft": 8}
"""Most contacts: the soft finger's |phi| terms are exact by 2^nc sign copies of
its rows (program.py), 256 copies at 8 contacts."""

MAX_JOINTS = 128
"""Most hand joints (dJ/dq has nq^2 entries per contact)."""

MAX_VERTICES = 256
"""Most REWS vertices."""

MAX_FINGER = 1023
"""Largest finger index."""

TOP_FIELDS = {"name", "contact_model", "facets", "mu_s", "mu_m", "formulation", "nmu_friction",
              "p_max_object", "p_max_finger", "tau_max", "stiffness", "rews", "contacts"}
CONTACT_FIELDS = {"finger", "position", "normal", "tangent", "radius", "jacobian",
                  "jacobian_dq"}
REWS_VERTEX_FIELDS = {"vertices"}
REWS_LOAD_FIELDS = {"load", "gravity", "cm_deviation"}


class CaseError(ValueError):
    """A grasp case that cannot be used; `field` is the JSON path of the culprit."""

    def __init__(self, field: str, message: str):
        self.field = field
        self.detail = message
        super().__init__(f"field '{field}': {message}")


def _check_fields(obj, path: str, allowed: set, required: set):
    if not isinstance(obj, dict):
        raise CaseError(path or "(top level)", f"expected a JSON object, got {_kind(obj)}")
    unknown = sorted(set(obj) - allowed)
    if unknown:
        raise CaseError(_join(path, unknown[0]),
                        f"unknown field; expected one of {sorted(allowed)}")
    for name in sorted(required):
        if name not in obj:
            raise CaseError(_join(path, name), "missing required field")


def _join(path, name):
    return f"{path}.{name}" if path else name


def _kind(value):
    return {dict: "an object", list: "an array", str: "a string", bool: "a boolean",
            type(None): "null"}.get(type(value), type(value).__name__)


def _number(value, field, *, positive=False, nonnegative=False):
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise CaseError(field, f"expected a number, got {_kind(value)}")
    try:
        value = float(value)
    except OverflowError:  # an integer beyond float64
        raise CaseError(field, f"expected a number of magnitude <= {MAX_MAGNITUDE:g}, "
                        "got an integer too large for float64") from None
    if not math.isfinite(value):
        raise CaseError(field, f"expected a finite number, got {value}")
    _check_range(np.asarray(value), field, positive, nonnegative)
    return value


def _check_range(arr, field, positive, nonnegative):
    """The sign and the range (`RANGES`) of finite numbers."""
    largest_allowed, smallest_positive = _range(field)
    largest = float(np.max(np.abs(arr)))
    what = "every entry" if arr.ndim else "a number"
    if largest > largest_allowed:
        raise CaseError(field, f"expected {what} of magnitude <= {largest_allowed:g} "
                        f"(SI units), got {largest:.6g}")
    smallest = float(np.min(arr))
    if positive and smallest <= 0:
        raise CaseError(field, f"expected {what} > 0, got {smallest:g}")
    if positive and smallest_positive and smallest < smallest_positive:
        raise CaseError(field, f"expected {what} >= {smallest_positive:g} (SI units), "
                        f"got {smallest:.6g}")
    if nonnegative and smallest < 0:
        raise CaseError(field, f"expected {what} >= 0, got {smallest:g}")


def _array(value, field, shape, *, positive=False, nonnegative=False):
    """A finite float array of the given shape (None in shape: any length >= 1)."""
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError, OverflowError):  # also an integer beyond float64
        raise CaseError(field, f"expected a numeric array of shape {_shape(shape)} "
                        f"(numbers of magnitude <= {MAX_MAGNITUDE:g})") from None
    if arr.dtype == object or arr.ndim != len(shape) or any(
            s is not None and s != a for s, a in zip(shape, arr.shape)) or arr.size == 0:
        raise CaseError(field, f"expected shape {_shape(shape)}, got {_shape(arr.shape)}")
    if isinstance(value, list) and _has_bool(value):
        raise CaseError(field, "expected numbers, got a boolean")
    if not np.all(np.isfinite(arr)):
        raise CaseError(field, "expected finite numbers (no NaN or infinity)")
    _check_range(arr, field, positive, nonnegative)
    return arr


def _short(value, limit: int = 40) -> str:
    """repr(value), cut to `limit` characters (an integer of 400 digits)."""
    text = repr(value) if not isinstance(value, int) or abs(value) < 10**limit else \
        f"an integer of {len(str(abs(value)))} digits"
    return text if len(text) <= limit else text[:limit] + "..."


def _has_bool(value):
    if isinstance(value, list):
        return any(_has_bool(v) for v in value)
    return isinstance(value, bool)


def _shape(shape):
    return "(" + ", ".join("n" if s is None else str(s) for s in shape) + ")"


def _choice(obj, name, enum_cls, default):
    if name not in obj:
        return enum_cls(default)
    value = obj[name]
    try:
        return enum_cls(value)
    except ValueError:
        choices = [e.value for e in enum_cls]
        raise CaseError(name, f"expected one of {choices}, got {value!r}") from None


def _unit(value, field, what):
    vec = _array(value, field, (3,))
    norm = float(np.linalg.norm(vec))
    if abs(norm - 1.0) > UNIT_TOL:
        raise CaseError(field, f"expected a unit vector{what}, got norm {norm:.6g}")
    return vec


def parse_rews(obj) -> np.ndarray:
    """REWS vertices (nv, 6) from {"vertices": [...]} or {"load", "gravity", "cm_deviation"}."""
    if not isinstance(obj, dict):
        raise CaseError("rews", f"expected an object, got {_kind(obj)}")
    if "vertices" in obj:
        _check_fields(obj, "rews", REWS_VERTEX_FIELDS, REWS_VERTEX_FIELDS)
        vertices = obj["vertices"]
        if not isinstance(vertices, list) or not vertices:
            raise CaseError("rews.vertices", "expected a non-empty array of 6-vectors "
                            "[fx, fy, fz, mx, my, mz]")
        if len(vertices) > MAX_VERTICES:
            raise CaseError("rews.vertices", f"expected at most {MAX_VERTICES} vertices, "
                            f"got {len(vertices)}")
        return _array(vertices, "rews.vertices", (None, 6))
    if not obj:
        raise CaseError("rews", "empty REWS: give 'vertices' or 'load', 'gravity', 'cm_deviation'")
    _check_fields(obj, "rews", REWS_LOAD_FIELDS, REWS_LOAD_FIELDS)
    load = _number(obj["load"], "rews.load", positive=True)
    gravity = _array(obj["gravity"], "rews.gravity", (3,))
    if np.linalg.norm(gravity) == 0:
        raise CaseError("rews.gravity", "expected a non-zero direction")
    cm = _array(obj["cm_deviation"], "rews.cm_deviation", (3,), nonnegative=True)
    return rews.unique_vertices(rews.load_vertices(load, gravity, cm, xp=np))


def _parse_contact(obj, index, model, nq_expected):
    path = f"contacts[{index}]"
    required = {"finger", "position", "normal", "radius", "jacobian"}
    _check_fields(obj, path, CONTACT_FIELDS, required)
    finger = obj["finger"]
    if isinstance(finger, bool) or not isinstance(finger, int) or not 0 <= finger <= MAX_FINGER:
        raise CaseError(f"{path}.finger", f"expected an integer from 0 to {MAX_FINGER}, got "
                        f"{_short(finger)}")
    position = _array(obj["position"], f"{path}.position", (3,))
    normal = _unit(obj["normal"], f"{path}.normal", " pointing into the object")
    if obj.get("tangent") is None:
        tangent = frames.default_tangent(normal, xp=np)
    else:
        tangent = _unit(obj["tangent"], f"{path}.tangent", "")
        if abs(float(tangent @ normal)) > UNIT_TOL:
            raise CaseError(f"{path}.tangent", "expected a tangent orthogonal to the normal, "
                            f"got t . n = {float(tangent @ normal):.3g}")
    radius = obj["radius"]
    if radius is None:
        curvature = 0.0
    else:
        curvature = 1.0 / _number(radius, f"{path}.radius", positive=True)
    rows = model.wrench_dim
    jacobian = _array(obj["jacobian"], f"{path}.jacobian", (rows, nq_expected))
    top = float(np.max(np.abs(jacobian[:3])))
    if 0 < top < MIN_POSITIVE:  # (26) takes its pseudo-inverse
        raise CaseError(f"{path}.jacobian", f"expected the largest entry of the position "
                        f"rows to be 0 or >= {MIN_POSITIVE:g} (m/rad), got {top:.3g}: the "
                        "pseudo-inverse of (26) would divide by about 0")
    nq = jacobian.shape[1]
    if obj.get("jacobian_dq") is None:
        jacobian_dq = np.zeros((3, nq, nq))
    else:
        jacobian_dq = _array(obj["jacobian_dq"], f"{path}.jacobian_dq", (3, nq, nq))
    return finger, position, normal, tangent, curvature, jacobian, jacobian_dq


def joint_mask_from_jacobians(jacobian, jacobian_dq, finger):
    """joint_mask (nc, nq): the joints of each contact's finger (the sum over j of (28)).

    A joint belongs to a finger when it moves one of that finger's contacts: a
    non-zero Jacobian column, or a non-zero q-derivative of it (which catches a
    joint whose axis happens to pass through the contact at this posture).
    """
    moves = np.any(jacobian != 0, axis=1) | np.any(jacobian_dq != 0, axis=(1, 3))
    same_finger = finger[:, None] == finger[None, :]
    return (same_finger.astype(float) @ moves.astype(float) > 0).astype(float)


def case_chain(joint_mask, jacobian_dq):
    """`Contacts.chain` of a case: the joints of each contact's finger and any
    joint its Jacobian's q-derivative names (a superset of the support of J and
    dJ/dq, so that (26) on the chain is exact), padded to K = nq, so that the
    cases of one hand stack into a batch."""
    support = (joint_mask > 0) | np.any(jacobian_dq != 0, axis=(1, 2))
    return chain_indices(support, joint_mask.shape[-1])


def _jacobian_columns(contact_list) -> int | None:
    """The number of columns of the first contact's Jacobian (the joint count),
    None where it is not a list of lists (its own check names it then)."""
    try:
        row = contact_list[0]["jacobian"][0]
    except (TypeError, KeyError, IndexError):
        return None
    return len(row) if isinstance(row, list) else None


def parse_case(obj: Any) -> GraspProblem:
    """Validate one decoded JSON case and build its GraspProblem (float64)."""
    _check_fields(obj, "", TOP_FIELDS,
                  {"contact_model", "mu_s", "tau_max", "rews", "contacts"})
    if "name" in obj and not isinstance(obj["name"], str):
        raise CaseError("name", f"expected a string, got {_kind(obj['name'])}")
    model = _choice(obj, "contact_model", ContactModel, None)
    formulation = _choice(obj, "formulation", Formulation, "uncertain")
    nmu = _choice(obj, "nmu_friction", NmuFriction, "equivalent")
    facets = obj.get("facets", 8)
    if isinstance(facets, bool) or not isinstance(facets, int) or not 3 <= facets <= MAX_FACETS:
        raise CaseError("facets", f"expected an integer from 3 to {MAX_FACETS}, got "
                        f"{_short(facets)}")
    mu_s = _number(obj["mu_s"], "mu_s", positive=True)
    if model is ContactModel.SOFT:
        if obj.get("mu_m") is None:
            raise CaseError("mu_m", "missing: a soft-finger case needs mu_m (a length, m)")
        mu_m = _number(obj["mu_m"], "mu_m", positive=True)
    else:
        mu_m = 0.0 if obj.get("mu_m") is None else _number(obj["mu_m"], "mu_m", positive=True)
    p_max = {}
    for name in ("p_max_object", "p_max_finger"):
        if name not in obj and formulation is Formulation.UNCERTAIN:
            raise CaseError(name, "missing required field (the uncertain formulation (29) "
                            "needs P_max in m)")
        p_max[name] = _number(obj.get(name, 0.0), name, nonnegative=True)
    tau_max = _array(obj["tau_max"], "tau_max", (None,), positive=True)
    nq = tau_max.shape[0]
    if nq > MAX_JOINTS:
        raise CaseError("tau_max", f"expected at most {MAX_JOINTS} joints, got {nq}")
    columns = _jacobian_columns(obj["contacts"])
    if columns is not None and columns != nq:
        raise CaseError("tau_max", f"expected {columns} values, one per joint "
                        f"(contacts[0].jacobian has {columns} columns), got {nq}")
    stiffness = None
    if obj.get("stiffness") is not None:
        stiffness = _array(obj["stiffness"], "stiffness", (nq,), positive=True)
    vertices = parse_rews(obj["rews"])
    contact_list = obj["contacts"]
    if not isinstance(contact_list, list) or not contact_list:
        raise CaseError("contacts", "expected a non-empty array of contacts")
    if len(contact_list) > MAX_CONTACTS[model.value]:
        raise CaseError("contacts", f"expected at most {MAX_CONTACTS[model.value]} "
                        f"{model.value} contacts, got {len(contact_list)}")
    parsed = [_parse_contact(c, i, model, nq) for i, c in enumerate(contact_list)]
    finger, position, normal, tangent, curvature, jacobian, jacobian_dq = (
        np.array(x) for x in zip(*parsed))
    for i, k in enumerate(curvature):
        if k > 0 and p_max["p_max_object"] * k >= 2.0:
            raise CaseError("p_max_object", f"P_max = {p_max['p_max_object']:g} m must be "
                            f"below 2 * contacts[{i}].radius = {2.0 / k:g} m (9)")
    _check_lp_size(model, len(contact_list), facets, nq)
    _check_grasp_rank(position, normal, model)
    joint_mask = joint_mask_from_jacobians(jacobian, jacobian_dq, finger)
    # Host (numpy) arrays: a file of cases is stacked into batches and put on
    # the device a batch at a time (family.stack), not an array at a time.
    contacts = Contacts(
        position=position, normal=normal, tangent=tangent, curvature=np.asarray(curvature),
        jacobian=jacobian, jacobian_dq=jacobian_dq, joint_mask=joint_mask,
        finger=np.asarray(finger, np.int32), chain=case_chain(joint_mask, jacobian_dq))
    return GraspProblem(
        contacts=contacts, rews=np.asarray(vertices, float), tau_max=tau_max,
        mu_s=np.asarray(mu_s), mu_m=np.asarray(mu_m),
        p_max_object=np.asarray(p_max["p_max_object"]),
        p_max_finger=np.asarray(p_max["p_max_finger"]),
        stiffness=stiffness, model=model, facets=facets, formulation=formulation,
        nmu_friction=nmu)


def lp_rows(model: ContactModel, num_contacts: int, facets: int, num_joints: int) -> int:
    """Rows of LP (29) of a grasp family member (`family.family_of`): nc normal
    rows, then friction (m or 2m per contact) and torque (2 per joint) rows,
    2^nc times for the soft finger (its |phi| sign copies)."""
    from jaxgrasp.family import facet_bucket, joint_bucket

    cone = facet_bucket(facets) * (2 if model is ContactModel.SOFT else 1)
    block = num_contacts * cone + 2 * joint_bucket(num_joints)
    copies = 2 ** num_contacts if model is ContactModel.SOFT else 1
    return num_contacts + copies * block


def _check_lp_size(model, num_contacts, facets, num_joints):
    rows = lp_rows(model, num_contacts, facets, num_joints)
    if rows > MAX_LP_ROWS:
        raise CaseError("contacts", f"LP (29) of {num_contacts} {model.value} contacts, "
                        f"{facets} facets and {num_joints} joints would have {rows} rows; "
                        f"at most {MAX_LP_ROWS} (fewer contacts or facets)")


def _check_grasp_rank(position, normal, model):
    nc = position.shape[0]
    if nc * model.wrench_dim <= 6:
        raise CaseError("contacts", f"{nc} {model.value} contacts have no internal forces "
                        f"({nc} x {model.wrench_dim} wrench components <= 6); add contacts")
    G = grasp.grasp_matrix_numpy(position, normal, model)
    s = np.linalg.svd(G, compute_uv=False)
    if s[-1] <= grasp.RANK_RTOL * s[0]:
        rank = int(np.sum(s > grasp.RANK_RTOL * s[0]))
        raise CaseError("contacts", f"grasp matrix G has rank {rank} < 6: these contacts "
                        "cannot balance every external wrench (collinear or coincident?)")


def load_case(path) -> GraspProblem:
    """Read and validate a .json case file."""
    with open(path) as f:
        text = f.read()
    return parse_case(decode(text))


_STRINGS = re.compile(r'"(?:[^"\\]|\\.)*"')


def json_depth(text: str) -> int:
    """The deepest nesting of arrays and objects in JSON text (strings skipped)."""
    brackets = _STRINGS.sub("", text)
    steps = np.frombuffer(brackets.encode("utf-8", "replace"), np.uint8)
    change = ((steps == ord("[")) | (steps == ord("{"))).astype(np.int64) - (
        (steps == ord("]")) | (steps == ord("}")))
    return int(np.max(np.cumsum(change), initial=0))


def _unique_keys(pairs):
    seen = set()
    for key, _ in pairs:
        if key in seen:
            raise CaseError(key, "the field appears twice in one object")
        seen.add(key)
    return dict(pairs)


def decode(text: str):
    """json.loads of one case, within the limits (module docstring): at most
    MAX_CASE_BYTES and MAX_JSON_DEPTH, no NaN/Infinity tokens (not JSON), no
    key twice in an object; a CaseError otherwise."""
    size = len(text.encode("utf-8", "replace")) if len(text) * 4 > MAX_CASE_BYTES else len(text)
    if size > MAX_CASE_BYTES:
        raise CaseError("(json)", f"{size} bytes; a case may have at most {MAX_CASE_BYTES}")
    depth = json_depth(text)
    if depth > MAX_JSON_DEPTH:
        raise CaseError("(json)", f"nested {depth} deep; a case may nest arrays and objects "
                        f"at most {MAX_JSON_DEPTH} deep")

    def reject(token):
        raise CaseError("(json)", f"{token} is not a JSON number")
    try:
        return json.loads(text, parse_constant=reject, object_pairs_hook=_unique_keys)
    except CaseError:
        raise
    except json.JSONDecodeError as e:
        hint = " (a comment line starts with #)" if text.lstrip().startswith("//") else ""
        raise CaseError("(json)", f"not valid JSON: {e.msg} at line {e.lineno} column "
                        f"{e.colno}{hint}") from None
    except (ValueError, RecursionError, MemoryError) as e:  # e.g. an integer of 5000 digits
        raise CaseError("(json)", f"cannot be read: {str(e)[:120] or type(e).__name__}") from None


def problem_to_case(problem: GraspProblem, name: str | None = None) -> dict:
    """The JSON case of a single (unbatched) GraspProblem; `parse_case` inverts it."""
    c = problem.contacts
    case = {}
    if name:
        case["name"] = name
    case.update({
        "contact_model": problem.model.value, "facets": problem.facets,
        "mu_s": float(problem.mu_s), "formulation": problem.formulation.value,
        "nmu_friction": problem.nmu_friction.value,
        "p_max_object": float(problem.p_max_object),
        "p_max_finger": float(problem.p_max_finger),
        "tau_max": np.asarray(problem.tau_max).tolist(),
        "rews": {"vertices": np.asarray(problem.rews).tolist()},
    })
    if problem.model is ContactModel.SOFT:
        case["mu_m"] = float(problem.mu_m)
    if problem.stiffness is not None:
        case["stiffness"] = np.asarray(problem.stiffness).tolist()
    case["contacts"] = [{
        "finger": int(c.finger[i]), "position": np.asarray(c.position[i]).tolist(),
        "normal": np.asarray(c.normal[i]).tolist(), "tangent": np.asarray(c.tangent[i]).tolist(),
        "radius": None if float(c.curvature[i]) == 0 else 1.0 / float(c.curvature[i]),
        "jacobian": np.asarray(c.jacobian[i]).tolist(),
        "jacobian_dq": np.asarray(c.jacobian_dq[i]).tolist(),
    } for i in range(c.num_contacts)]
    return case
