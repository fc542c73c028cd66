"""LP (29) and (6): the solution satisfies what it was built to satisfy, checked
directly from the paper's formulas; collapsed = uncollapsed; scaling laws; Table II."""

import jax.numpy as jnp
import numpy as np
import pytest

from jaxgrasp.core import margins as margins_lib
from jaxgrasp.core import program, rews
from jaxgrasp.core.grasp import grasp_matrix
from jaxgrasp.core.types import ContactModel, Formulation, Status
from jaxgrasp.lp import HiGHS, LPStatus
from jaxgrasp.paper import table2
from jaxgrasp.solve import _build_one, solve

CASES = [("fpc", 3, 0), ("fpc", 4, 1), ("soft", 3, 2), ("soft", 4, 3), ("fpc", 3, 4),
         ("soft", 3, 5)]


def solved(problem):
    solution = solve(problem)
    assert Status(int(solution.status)) in (Status.GRASPABLE, Status.CANNOT_GRASP)
    return solution


@pytest.mark.parametrize("model,nc,seed", CASES)
def test_solution_balances_every_rews_vertex(model, nc, seed, make_problem):
    problem = make_problem(seed, model=model, num_contacts=nc)
    out = solved(problem).readout
    G = np.asarray(grasp_matrix(problem.contacts.position, problem.contacts.normal,
                                ContactModel(model)))
    for vertex, w in zip(np.asarray(problem.rews), np.asarray(out.contact_wrenches)):
        np.testing.assert_allclose(G @ w.reshape(-1), -vertex, atol=1e-10)
    np.testing.assert_allclose(G @ np.asarray(out.internal_wrenches).reshape(-1), 0, atol=1e-10)


@pytest.mark.parametrize("formulation", ["uncertain", "conventional"])
@pytest.mark.parametrize("model,nc,seed", CASES)
def test_solution_satisfies_shifted_friction_and_normal_rows(model, nc, seed, formulation,
                                                             make_problem):
    """(20) and (29.5) (or (6.2), (6.3)), recomputed from the cone rows and the margins
    for every vertex; the conventional margins are zero and mu_eq = mu_s."""
    problem = make_problem(seed, model=model, num_contacts=nc, formulation=formulation)
    solution = solved(problem)
    m = solution.margins
    c = problem.contacts
    V = np.asarray(program.cone_rows(problem, m.mu_eq, m.mu_m_eq))  # (nc, f, r)
    nbar = np.asarray(program.normal_directions(problem))
    for w in np.asarray(solution.readout.contact_wrenches):  # (nc, r) per vertex
        bound = float(margins_lib.nmu_bound(m, c.normal, jnp.asarray(w)))
        for i in range(nc):
            shifted = w[i] - float(m.wrench_max[i]) * bound * nbar[i]
            assert (V[i] @ shifted).min() >= -1e-9
            assert float(np.asarray(c.normal[i]) @ w[i, :3]) >= -1e-9


@pytest.mark.parametrize("model,nc,seed", CASES)
def test_rho_equals_independent_torque_ratio(model, nc, seed, make_problem):
    """rho* = max over joints and vertices of (|tau| + Delta tau bound (28)) / tau_max."""
    problem = make_problem(seed, model=model, num_contacts=nc)
    solution = solved(problem)
    m = solution.margins
    w = np.asarray(solution.readout.contact_wrenches)
    J = np.asarray(problem.contacts.jacobian)
    n = np.asarray(problem.contacts.normal)
    column_norm = np.linalg.norm(J, axis=1) * np.asarray(problem.contacts.joint_mask)
    worst = 0.0
    for wl in w:
        tau = np.einsum("crk,cr->k", J, wl)
        normal_force = np.einsum("ca,ca->c", wl[:, :3], n)
        nmu = np.sum(np.asarray(m.nmu_normal) * normal_force)
        if wl.shape[1] == 4:
            nmu += np.sum(np.asarray(m.nmu_moment) * np.abs(wl[:, 3]))
        bound = (np.sqrt(1 + float(m.mu_max) ** 2) * np.asarray(m.jacobian_max).T @ normal_force
                 + column_norm.T @ np.asarray(m.wrench_max) * nmu)
        worst = max(worst, np.max((np.abs(tau) + bound) / np.asarray(problem.tau_max)))
    assert float(solution.rho) == pytest.approx(worst, rel=1e-7)


@pytest.mark.parametrize("model", ["fpc", "soft"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_zero_uncertainty_equals_conventional(model, seed, make_problem):
    uncertain = solved(make_problem(seed, model=model, p_max=0.0))
    conventional = solved(make_problem(seed, model=model, formulation="conventional"))
    assert float(uncertain.rho) == pytest.approx(float(conventional.rho), rel=1e-8)


@pytest.mark.parametrize("model", ["fpc", "soft"])
def test_rho_non_decreasing_in_p_max_and_cm_box(model, make_problem):
    p_values = [0.0, 0.0005, 0.001, 0.002, 0.003]
    rho_p = [float(solved(make_problem(7, model=model, p_max=p)).rho) for p in p_values]
    assert np.all(np.diff(rho_p) >= -1e-10) and rho_p[-1] > rho_p[0]
    cm_values = [0.0, 0.002, 0.005, 0.01]
    rho_cm = [float(solved(make_problem(7, model=model, cm=(d, 0.0, d))).rho) for d in cm_values]
    assert np.all(np.diff(rho_cm) >= -1e-10) and rho_cm[-1] > rho_cm[0]


@pytest.mark.parametrize("model", ["fpc", "soft"])
def test_rho_is_homogeneous_in_the_load(model, make_problem):
    base = float(solved(make_problem(8, model=model, load=1.0)).rho)
    for load in (0.3, 2.5):
        assert float(solved(make_problem(8, model=model, load=load)).rho) == pytest.approx(
            load * base, rel=1e-8)


@pytest.mark.parametrize("model,nc,seed", CASES)
def test_collapsed_lp_equals_per_vertex_lp(model, nc, seed, make_problem):
    problem = make_problem(seed, model=model, num_contacts=nc, cm=(0.006, 0.0, 0.003))
    assert problem.rews.shape[0] == 5
    collapsed = _build_one(problem).lp  # build_program, compiled as solve() runs it
    forms = [program.per_vertex_lp(problem, "signs")]
    if model == "soft":
        forms.append(program.per_vertex_lp(problem, "aux"))
    solver = HiGHS()
    reference = solver.solve(collapsed)
    assert int(reference.status) == LPStatus.OPTIMAL
    assert collapsed.A.shape[0] * 5 == forms[0].A.shape[0]
    for lp in forms:
        other = solver.solve(lp)
        assert int(other.status) == LPStatus.OPTIMAL
        assert float(other.objective) == pytest.approx(float(reference.objective), rel=1e-8)


def test_original_nmu_friction_is_more_conservative(make_problem):
    eq = float(solved(make_problem(9, model="fpc", nmu_friction="equivalent")).rho)
    orig = float(solved(make_problem(9, model="fpc", nmu_friction="original")).rho)
    assert orig > eq  # sqrt(1 + mu_s^2) > sqrt(1 + mu_eq^2)


def test_batched_solve_matches_one_at_a_time(make_problem):
    import jax
    problems = [make_problem(s, model="soft") for s in range(4)]
    batch = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *problems)
    together = solve(batch)
    for i, p in enumerate(problems):
        single = solve(p)
        assert int(together.status[i]) == int(single.status)
        assert float(together.rho[i]) == pytest.approx(float(single.rho), rel=1e-9)


def test_friction_infeasible_when_mu_eq_non_positive(make_problem):
    # theta_max = 2 asin(P / 2 rad) above atan(mu): no robust grasp (19).
    problem = make_problem(0, p_max=0.03, radius=0.04)
    problem = problem.replace(mu_s=jnp.asarray(0.2))
    solution = solve(problem)
    assert Status(int(solution.status)) is Status.FRICTION_INFEASIBLE
    assert solution.to_dict()["rho"] is None


def test_infeasible_lp_is_friction_infeasible(make_problem):
    # Load far beyond what shifted cones allow at this uncertainty -> LP infeasible.
    problem = make_problem(0, model="fpc", p_max=0.012, radius=0.04, load=1.0)
    problem = problem.replace(mu_s=jnp.asarray(0.35))
    solution = solve(problem)
    assert float(solution.margins.mu_eq.min()) > 0
    assert Status(int(solution.status)) is Status.FRICTION_INFEASIBLE
    assert int(solution.lp.status) == LPStatus.PRIMAL_INFEASIBLE


def test_rank_deficient_batch_item_is_invalid_and_others_solved(make_problem):
    import jax
    good = make_problem(0)
    bad = good.replace(contacts=good.contacts.replace(
        position=jnp.array([[-0.04, 0.0, 0.0], [0.0, 0.0, 0.0], [0.04, 0.0, 0.0]])))
    batch = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), good, bad)
    solution = solve(batch)
    assert solution.statuses[1] is Status.INVALID_INPUT
    assert float(solution.rho[0]) == pytest.approx(float(solve(good).rho))
    assert solution[1].to_dict()["rho"] is None


@pytest.mark.parametrize("field,value", [("p_max_object", -0.003), ("p_max_finger", -0.003),
                                         ("mu_s", -0.3), ("mu_m", -0.001),
                                         ("mu_s", float("nan")), ("p_max_finger", float("inf"))])
def test_negative_or_non_finite_scalar_data_is_invalid_input(make_problem, field, value):
    """A negative (or non-finite) P_max or friction coefficient is not data of
    (29): invalid_input with no rho*, never numbers (a negative P_max used to
    shrink the margins' shift and give a smaller rho*); the other grasp of the
    batch is solved as alone. mu_s = 0 is data, and friction-infeasible (19)."""
    import jax
    good = make_problem(0, model="soft")
    bad = good.replace(**{field: jnp.asarray(value)})
    batch = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), good, bad)
    solution = solve(batch)
    assert solution.statuses[1] is Status.INVALID_INPUT
    assert solution[1].to_dict()["rho"] is None
    alone = solve(good)
    assert solution.statuses[0] is Status(int(alone.status))
    assert float(solution.rho[0]) == pytest.approx(float(alone.rho), rel=1e-12)
    frictionless = solve(good.replace(mu_s=jnp.asarray(0.0)))
    assert Status(int(frictionless.status)) is Status.FRICTION_INFEASIBLE


def test_table2_fpc_proposed_internal_forces():
    """Hand-independent (docs/paper.md): within 0.5 % of the paper's forces."""
    solution = solve(table2.table2_problem("fpc", "uncertain"))
    ours = np.asarray(solution.readout.internal_wrenches)
    paper = np.array(table2.PAPER[("fpc", "uncertain")]["wrenches"])
    scale = np.abs(paper).max(axis=1, keepdims=True)
    assert np.all(np.abs(ours - paper) <= 0.005 * scale)
    np.testing.assert_allclose(np.linalg.norm(ours, axis=1),
                               np.linalg.norm(paper, axis=1), rtol=5e-3)


def test_rews_from_load_has_papers_five_vertices():
    vertices = rews.unique_vertices(rews.load_vertices(2.0, [0, -1, 0], [0.01, 0.0, 0.01]))
    expected = {(0, 0, 0, 0, 0, 0)} | {(0, -2.0, 0, 0.02 * a, 0, 0.02 * b)
                                       for a in (1, -1) for b in (1, -1)}
    assert {tuple(np.round(v, 12)) for v in vertices} == expected


def test_formulation_enum_coercion(make_problem):
    problem = make_problem(0, formulation="conventional")
    assert problem.formulation is Formulation.CONVENTIONAL


def test_two_point_contacts_have_no_internal_forces(make_problem):
    problem = make_problem(0, model="fpc", num_contacts=2)
    solution = solve(problem)
    assert Status(int(solution.status)) is Status.INVALID_INPUT


def test_desired_posture_offset_is_stiffness_scaled_internal_torque():
    problem = table2.table2_problem("fpc", "uncertain")
    stiffness = jnp.linspace(2.0, 6.0, problem.contacts.num_joints)
    solution = solve(problem.replace(stiffness=stiffness))
    out = solution.readout
    J = np.asarray(problem.contacts.jacobian)
    tau = np.einsum("crk,cr->k", J, np.asarray(out.internal_wrenches))
    np.testing.assert_allclose(out.desired_posture_offset, tau / np.asarray(stiffness), atol=1e-12)
    assert solution.to_dict()["desired_posture_offset"] is not None
