"""Grasp-case files: round trip, and a clear message for every kind of bad input."""

import copy
import pathlib
import json

import numpy as np
import pytest

from jaxgrasp.core.types import Status
from jaxgrasp.io.case import CaseError, decode, parse_case, problem_to_case
from jaxgrasp.paper import table2
from jaxgrasp.solve import solve

ROOT = pathlib.Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def soft_case():
    return problem_to_case(table2.table2_problem("soft", "uncertain"), name="t2soft")


@pytest.fixture(scope="module")
def fpc_case():
    return problem_to_case(table2.table2_problem("fpc", "uncertain"), name="t2fpc")


def test_round_trip_gives_the_same_solution(soft_case):
    direct = solve(table2.table2_problem("soft", "uncertain"))
    loaded = solve(parse_case(json.loads(json.dumps(soft_case))))
    assert float(loaded.rho) == pytest.approx(float(direct.rho), rel=1e-12)
    np.testing.assert_allclose(loaded.readout.internal_wrenches,
                               direct.readout.internal_wrenches, atol=1e-10)


def test_committed_case_files_match_table2():
    for model, formulation in table2.COLUMNS:
        path = ROOT / "configs" / "cases" / f"table2_{model}_{formulation}.json"
        with open(path) as f:
            loaded = solve(parse_case(json.load(f)))
        direct = solve(table2.table2_problem(model, formulation))
        assert float(loaded.rho) == pytest.approx(float(direct.rho), rel=1e-10)


def test_load_form_rews_equals_vertices(fpc_case):
    case = copy.deepcopy(fpc_case)
    case["rews"] = {"load": 1.0, "gravity": [0, -2.0, 0], "cm_deviation": [0.0, 0.0, 0.0]}
    a = solve(parse_case(case))
    b = solve(parse_case(fpc_case))
    assert float(a.rho) == pytest.approx(float(b.rho), rel=1e-12)


def mutate(case, path, value=None, delete=False):
    case = copy.deepcopy(case)
    target = case
    for key in path[:-1]:
        target = target[key]
    if delete:
        del target[path[-1]]
    else:
        target[path[-1]] = value
    return case


BAD = [
    # (description, path, value, delete, expected field, fragment of the message)
    ("missing field", ["mu_s"], None, True, "mu_s", "missing required field"),
    ("missing contact field", ["contacts", 0, "jacobian"], None, True, "contacts[0].jacobian",
     "missing"),
    ("unknown field", ["friction"], 0.3, False, "friction", "unknown field"),
    ("unknown contact field", ["contacts", 1, "force"], [1, 2, 3], False, "contacts[1].force",
     "unknown field"),
    ("wrong shape", ["contacts", 0, "position"], [0.0, 1.0], False, "contacts[0].position",
     "expected shape (3)"),
    ("wrong jacobian shape", ["contacts", 2, "jacobian"], [[0.0] * 9] * 3, False,
     "contacts[2].jacobian", "expected shape (4, 12)"),
    ("non-unit normal", ["contacts", 1, "normal"], [0.5, 0.0, 0.0], False, "contacts[1].normal",
     "unit vector"),
    ("zero normal", ["contacts", 1, "normal"], [0.0, 0.0, 0.0], False, "contacts[1].normal",
     "got norm 0"),
    ("tangent not orthogonal", ["contacts", 0, "tangent"], [0.6, 0.8, 0.0], False,
     "contacts[0].tangent", "orthogonal"),
    ("mu <= 0", ["mu_s"], 0.0, False, "mu_s", "> 0"),
    ("negative mu_m", ["mu_m"], -0.1, False, "mu_m", "> 0"),
    ("negative p_max", ["p_max_object"], -0.001, False, "p_max_object", ">= 0"),
    ("negative torque", ["tau_max", 3], -1.0, False, "tau_max", "> 0"),
    ("non-finite", ["contacts", 0, "position", 1], float("inf"), False, "contacts[0].position",
     "finite"),
    ("string number", ["mu_s"], "0.3", False, "mu_s", "expected a number"),
    ("p_max >= 2 rad", ["p_max_object"], 0.08, False, "p_max_object", "below 2 * contacts[0].radius"),
    ("soft without mu_m", ["mu_m"], None, True, "mu_m", "needs mu_m"),
    ("empty rews", ["rews"], {}, False, "rews", "empty REWS"),
    ("empty vertex list", ["rews"], {"vertices": []}, False, "rews.vertices", "non-empty"),
    ("bad vertex length", ["rews"], {"vertices": [[0, -1, 0]]}, False, "rews.vertices",
     "expected shape (n, 6)"),
    ("bad enum", ["contact_model"], "hard", False, "contact_model", "expected one of"),
    ("negative radius", ["contacts", 0, "radius"], -0.01, False, "contacts[0].radius", "> 0"),
    ("bad facets", ["facets"], 2, False, "facets", "integer from 3 to 64"),
    ("too many facets", ["facets"], 65, False, "facets", "integer from 3 to 64"),
    ("stiffness length", ["stiffness"], [1.0, 2.0], False, "stiffness", "expected shape (12)"),
    ("tau_max length", ["tau_max"], [0.5] * 11, False, "tau_max",
     "expected 12 values, one per joint (contacts[0].jacobian has 12 columns), got 11"),
    ("negative cm box", ["rews"], {"load": 1, "gravity": [0, -1, 0], "cm_deviation": [-1, 0, 0]},
     False, "rews.cm_deviation", ">= 0"),
]


@pytest.mark.parametrize("what,path,value,delete,field,fragment", BAD, ids=[b[0] for b in BAD])
def test_bad_input_names_field(soft_case, what, path, value, delete, field, fragment):
    case = mutate(soft_case, path, value, delete)
    with pytest.raises(CaseError) as err:
        parse_case(case)
    assert err.value.field == field
    assert fragment in str(err.value)


def test_too_few_contacts_have_no_internal_forces(fpc_case):
    case = copy.deepcopy(fpc_case)
    case["contacts"] = case["contacts"][:2]
    with pytest.raises(CaseError, match="no internal forces"):
        parse_case(case)


def test_rank_deficient_contacts(fpc_case):
    case = copy.deepcopy(fpc_case)
    for i, x in enumerate([-0.04, 0.0, 0.04]):
        case["contacts"][i]["position"] = [x, 0.0, 0.0]
    with pytest.raises(CaseError, match="rank 5 < 6"):
        parse_case(case)


@pytest.mark.parametrize("tau_scale", [1.0, 2.0])
def test_a_normal_that_can_tilt_past_the_cone_is_friction_infeasible(soft_case, tau_scale):
    # C1 on a 1.8 mm radius: P° = 3 mm tilts its normal by up to 2 asin(3 / 3.6) = 1.97 rad
    # (9), past atan(mu_s), so no internal force is robust (19). It is also past
    # atan(mu_s) + pi/2, where tan(atan mu_s - theta_max) wraps round to +9.2: read as a
    # wider cone, this grasp came out graspable (tau_max doubled) or cannot_grasp.
    case = copy.deepcopy(soft_case)
    case["contacts"][0]["radius"] = 0.0018
    case["tau_max"] = [tau_scale * t for t in case["tau_max"]]
    theta_max = 2 * np.arcsin(case["p_max_object"] / (2 * 0.0018))
    assert theta_max > np.arctan(case["mu_s"]) + np.pi / 2
    solution = solve(parse_case(case))
    assert solution.statuses == [Status.FRICTION_INFEASIBLE]
    assert float(solution.margins.mu_eq[0]) <= 0.0 < float(solution.margins.mu_eq[1])


def test_nan_token_and_broken_json_are_refused():
    with pytest.raises(CaseError, match="NaN is not a JSON number"):
        decode('{"mu_s": NaN}')
    with pytest.raises(CaseError, match="not valid JSON"):
        decode('{"mu_s": 0.3,')


def test_joint_mask_groups_joints_by_finger():
    from jaxgrasp.io.case import joint_mask_from_jacobians
    jac = np.zeros((3, 3, 4))
    jac[0, :, 0] = 1.0  # finger 0, contact 0 moves with joint 0
    jac[1, :, 1] = 1.0  # finger 0, contact 1 moves with joint 1
    jac[2, :, 2:] = 1.0  # finger 1 moves with joints 2, 3
    dq = np.zeros((3, 3, 4, 4))
    mask = joint_mask_from_jacobians(jac, dq, np.array([0, 0, 1]))
    np.testing.assert_array_equal(mask, [[1, 1, 0, 0], [1, 1, 0, 0], [0, 0, 1, 1]])
    # A zero column whose derivative is non-zero still counts as on the chain.
    jac2 = jac.copy()
    jac2[2, :, 3] = 0.0
    dq[2, 0, 3, 2] = 0.5
    mask = joint_mask_from_jacobians(jac2, dq, np.array([0, 1, 2]))
    np.testing.assert_array_equal(mask[2], [0, 0, 1, 1])


def test_case_chain_covers_every_joint_the_derivative_names():
    from jaxgrasp.io.case import case_chain
    mask = np.array([[1.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]])
    dq = np.zeros((2, 3, 4, 4))
    dq[1, 2, 2, 3] = 0.7  # d J[1, :, 2] / d q_3: joint 3 is off the mask but not zero in (26)
    np.testing.assert_array_equal(case_chain(mask, dq), [[0, 1, -1, -1], [2, 3, -1, -1]])


@pytest.mark.parametrize("model", ["fpc", "soft"])
def test_lp_rows_is_the_row_count_of_the_family_program(model, fpc_case, soft_case):
    from jaxgrasp.io import case as case_lib
    from jaxgrasp import family
    from jaxgrasp.core.program import build_program

    problem = parse_case(fpc_case if model == "fpc" else soft_case)
    program = build_program(family.pad(problem, family.family_of(problem)))
    assert program.lp.A.shape[0] == case_lib.lp_rows(
        problem.model, problem.contacts.num_contacts, problem.facets, problem.contacts.num_joints)


def test_an_lp_too_large_to_build_is_refused_naming_the_contacts(soft_case):
    case = copy.deepcopy(soft_case)
    case["contacts"] = case["contacts"] * 3  # 9 soft contacts: more than 8
    with pytest.raises(CaseError, match="field 'contacts': expected at most 8 soft contacts"):
        parse_case(case)
    case["contacts"] = case["contacts"][:8]
    case["facets"] = 16  # 8 contacts, 16 facets: 81,928 rows
    with pytest.raises(CaseError, match="field 'contacts': LP \\(29\\) of 8 soft contacts, 16 "
                       "facets and 12 joints would have 81928 rows; at most 65536"):
        parse_case(case)
