"""Table II of the paper: the contact wrenches for the 38 mm cylinder, four ways.

Layout (Sec. V, docs/paper.md): cylinder of radius 38 mm, axis along y, gravity
-y, the hand approaching from +y. C1 at (-r, 0, 0), C2 at r(cos 30, 0, -sin 30),
C3 at r(cos 30, 0, sin 30), normals into the object. Load 1 N, perfect CM,
P°max = P^Fmax = 3 mm, mu_s = 0.3, mu_m = 0.1 m, 8 facets, torque limits
0.805 N m (proximal) and 0.232 N m (others).

The columns are the internal wrenches E gamma* of (29) ("proposed") and (6)
("normal"), for FPC and soft finger. rho depends on the hand: the paper's
hand kinematics are unpublished, so we use the calibrated MJCF STAND-IN
`jaxgrasp/data/hands/kanazawa_standin.xml` (thumb on C1, index on C2, middle on C3,
posture from its "table2" keyframe).
"""

from __future__ import annotations

from functools import lru_cache

import jax.numpy as jnp
import numpy as np

from jaxgrasp.core.types import ContactModel, Formulation, GraspProblem
from jaxgrasp.robot import contacts as contacts_lib
from jaxgrasp.robot import ik, objects
from jaxgrasp.robot import hand as hand_lib
from jaxgrasp.runtime import programs
from jaxgrasp.core.settings import TABLE2
from jaxgrasp.solve import solve

RADIUS = 0.038
LOAD = TABLE2.load
P_MAX = TABLE2.p_max_object
MU_S, MU_M = TABLE2.mu_s, TABLE2.mu_m
FACETS = TABLE2.facets

# The paper's Table II (internal wrenches [fx, fy, fz(, phi)] per contact, and rho).
# Soft/proposed C1 fz printed as 0.535 is a typo for 0.053 (docs/paper.md).
PAPER = {
    ("fpc", "uncertain"): {"wrenches": [[3.127, 0, 0], [-1.563, 0, 0.9027], [-1.5634, 0, -0.9027]],
                           "rho": 0.59},
    ("fpc", "conventional"): {"wrenches": [[1.58, 0, -0.09], [-0.907, 0, 0.456],
                                           [-0.774, 0, -0.4466]], "rho": 0.275},
    ("soft", "uncertain"): {"wrenches": [[2.53, -0.136, 0.053, 0], [-1.166, 0.078, 0.673, -0.01],
                                         [-1.365, 0.058, -0.726, 0.01]], "rho": 0.486},
    ("soft", "conventional"): {"wrenches": [[1.564, -0.13, -0.013, 0], [-0.805, 0.055, 0.465, -0.009],
                                            [-0.758, 0.075, -0.452, 0.009]], "rho": 0.271},
}
COLUMNS = [("fpc", "uncertain"), ("fpc", "conventional"), ("soft", "uncertain"),
           ("soft", "conventional")]
COLUMN_NAMES = {"uncertain": "proposed (29)", "conventional": "normal (6)"}


OBJECT_SPEC = "cylinder:r=0.038,h=0.025"  # axis along y (objects' default)
STANDIN = "kanazawa_standin"
STANDIN_FINGERS = ("thumb", "index", "middle")  # on C1, C2, C3
# IK start for the Table II posture: abduction 0, both flexion joints bent.
STANDIN_Q0 = np.tile([0.0, 0.4, 0.4], 4)


def contact_positions():
    """C1, C2, C3 (3, 3) on the cylinder side at y = 0."""
    c30, s30 = np.cos(np.pi / 6), np.sin(np.pi / 6)
    return RADIUS * np.array([[-1.0, 0.0, 0.0], [c30, 0.0, -s30], [c30, 0.0, s30]])


@lru_cache(maxsize=None)
def standin_hand() -> hand_lib.Hand:
    """The calibrated 4-finger, 12-joint stand-in for the paper's hand (MJCF)."""
    return hand_lib.load_hand(STANDIN)


def cylinder():
    return objects.parse_object_spec(OBJECT_SPEC)


def standin_posture(hand: hand_lib.Hand, q0=STANDIN_Q0) -> ik.IKResult:
    """IK posture putting the thumb, index and middle fingertips on C1, C2, C3."""
    positions = contact_positions()
    outward = positions / np.linalg.norm(positions, axis=1, keepdims=True)
    fingers = [hand.finger_index(f) for f in STANDIN_FINGERS]
    points = np.zeros((hand.num_fingers, 3))
    normals = np.zeros((hand.num_fingers, 3))
    points[fingers], normals[fingers] = positions, outward
    targets = ik.tip_targets(hand, jnp.asarray(points), jnp.asarray(normals))
    active = np.zeros(hand.num_fingers, bool)
    active[fingers] = True
    return ik.solve_ik(hand, targets, active, jnp.asarray(q0, dtype=targets.dtype), iterations=40)


def table2_problem(model: str, formulation: str, hand=None, q=None) -> GraspProblem:
    """The Table II grasp on `hand` (default: the stand-in MJCF hand) at posture
    q (default: its "table2" keyframe). On the stand-in the problem is built
    by a program kept in the program cache (`_standin_program`): a new
    process neither traces MJX's kinematics nor runs the builder op by op."""
    model, formulation = ContactModel(model), Formulation(formulation)
    standin = hand is None
    hand = standin_hand() if hand is None else hand
    if q is None:
        q = hand.mj.key("table2").qpos
    if standin:
        return _standin_program(model, formulation)(jnp.asarray(q))
    return _build_table2_problem(hand, jnp.asarray(q), model, formulation)


def _build_table2_problem(hand, q, model: ContactModel, formulation: Formulation
                          ) -> GraspProblem:
    fingers = tuple(hand.finger_index(f) for f in STANDIN_FINGERS)
    contacts = contacts_lib.posture_contacts(hand, q, cylinder(), fingers, model).contacts
    return contacts_lib.grasp_problem(
        contacts, hand, model=model, formulation=formulation, load=LOAD, gravity=TABLE2.gravity,
        mu_s=MU_S, mu_m=MU_M, p_max_object=P_MAX, p_max_finger=P_MAX, facets=FACETS)


@lru_cache(maxsize=None)
def _standin_program(model: ContactModel, formulation: Formulation):
    """posture q -> the Table II problem on the stand-in, a cached program
    (`programs.cached`) named by the compiled hand's fingerprint, so that an
    edited MJCF is a new program."""
    hand = standin_hand()
    name = f"table2_problem_{model.value}_{formulation.value}_{hand.fingerprint[:16]}"
    return programs.cached(name)(
        lambda q: _build_table2_problem(hand, q, model, formulation))


def reproduce(hand=None) -> dict:
    """Solve the four Table II columns; returns ours beside the paper's."""
    out = {}
    for model, formulation in COLUMNS:
        solution = solve(table2_problem(model, formulation, hand))
        out[f"{model}/{formulation}"] = {
            "ours": solution.to_dict(),
            "paper": PAPER[(model, formulation)],
        }
    return out


def format_table(result: dict) -> str:
    """Plain-text Table II: ours beside the paper's, per contact and component."""
    lines = ["Table II: internal contact wrenches E gamma* [N, N m] and rho",
             "(38 mm cylinder, 1 N load, perfect CM, P_max = 3 mm, mu_s 0.3, mu_m 0.1 m, 8 facets)",
             ""]
    header = f"{'':8}" + "".join(f"{m.upper() + ' ' + COLUMN_NAMES[f]:>26}" for m, f in COLUMNS)
    lines.append(header)
    lines.append(f"{'':8}" + "".join(f"{'ours':>13}{'paper':>13}" for _ in COLUMNS))
    components = ["fx", "fy", "fz", "phi"]
    for c in range(3):
        for k, comp in enumerate(components):
            cells = []
            for model, formulation in COLUMNS:
                entry = result[f"{model}/{formulation}"]
                ours = entry["ours"]["internal_wrenches"]
                paper = entry["paper"]["wrenches"][c]
                if k >= len(paper):
                    cells.append(f"{'':>26}")
                    continue
                mine = "n/a" if ours is None else f"{round(ours[c][k], 4) + 0.0:.4f}"
                cells.append(f"{mine:>13}{paper[k]:>13.4f}")
            lines.append(f"{('C' + str(c + 1)) if k == 0 else '':3}{comp:>5}" + "".join(cells))
    cells = []
    for model, formulation in COLUMNS:
        entry = result[f"{model}/{formulation}"]
        rho = entry["ours"]["rho"]
        mine = entry["ours"]["status"] if rho is None else f"{rho:.4f}"
        cells.append(f"{mine:>13}{entry['paper']['rho']:>13.4f}")
    lines.append(f"{'rho':>8}" + "".join(cells))
    lines += ["", "Note: rho depends on the hand, and ours is a STAND-IN: the paper's Kanazawa Hand",
              "kinematics are unpublished, so jaxgrasp/data/hands/kanazawa_standin.xml (4 fingers,",
              "12 joints, 0.805 / 0.232 N m) has dimensions fitted to the paper's four rho values",
              "(experiments/calibrate_standin.py). The FPC 'proposed' forces do not depend on",
              "the hand and should match the paper's to < 0.5 %."]
    return "\n".join(lines)
