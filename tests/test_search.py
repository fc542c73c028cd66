"""Posture search: (a) the Table II grasp at a load it cannot hold is rescued,
(c) the objective's gradient against finite differences of HiGHS values,
(d) every result agrees with an independent HiGHS re-verification."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxgrasp.core.types import LP, Status
from jaxgrasp.lp import HiGHS, LPStatus
from jaxgrasp.paper import table2
from jaxgrasp.planning import candidates, search
from jaxgrasp.robot import contacts as contacts_lib
from jaxgrasp.solve import solve

FINGERS = (0, 1, 2)
SETTINGS = {"model": "fpc", "load": 1.8}  # Table II setting at 1.8 N: rho* = 1.09 > 1


@pytest.fixture(scope="module")
def setup():
    hand, obj = table2.standin_hand(), table2.cylinder()
    q = np.asarray(hand.mj.key("table2").qpos)
    plan = candidates.plan(hand, obj, FINGERS, 64, seed=5)
    first = candidates.evaluate(hand, obj, plan, SETTINGS)
    status = np.asarray(first.solution.status)
    infeasible = np.flatnonzero(status == Status.FRICTION_INFEASIBLE)[:2]
    q0 = np.concatenate([q[None], (q + np.random.default_rng(0).normal(0, 0.01, q.size))[None],
                         first.q[infeasible]])
    result = search.search(hand, obj, FINGERS, q0, SETTINGS, search.SearchSettings(steps=60))
    return hand, obj, q0, result


def test_table2_grasp_over_the_limit_is_rescued(setup):
    hand, obj, q0, result = setup
    start = solve(contacts_lib.grasp_problem(
        contacts_lib.posture_contacts(hand, jnp.asarray(q0[0]), obj, FINGERS, "fpc").contacts,
        hand, **SETTINGS))
    assert Status(int(start.status)) is Status.CANNOT_GRASP and float(start.rho) > 1.05
    for i in (0, 1):
        assert result.rescued[i] and result.done[i]
        assert float(result.verified.rho[i]) <= 1.0
        assert np.all(result.contact_error[i] <= 1e-4)  # fingertips on the surface (0.1 mm)
        assert np.all(result.q[i] >= hand.q_lower - 1e-12) and np.all(result.q[i] <= hand.q_upper + 1e-12)
    # The objective's history starts at the starting grasp's rho* (plus penalties).
    assert result.history_lp[0, 0] == pytest.approx(float(start.rho), rel=1e-6)


def test_every_result_agrees_with_an_independent_highs_solve(setup):
    hand, obj, _, result = setup
    for i in range(result.q.shape[0]):
        touch = contacts_lib.posture_contacts(hand, jnp.asarray(result.q[i]), obj, FINGERS, "fpc")
        again = solve(contacts_lib.grasp_problem(touch.contacts, hand, **SETTINGS))
        status = Status(int(again.status))
        assert status is result.verified.statuses[i]
        np.testing.assert_allclose(np.abs(np.asarray(touch.signed_distance)),
                                   result.contact_error[i], atol=1e-12)
        np.testing.assert_allclose(result.points[i], np.asarray(touch.contacts.position), atol=1e-12)
        np.testing.assert_allclose(result.normals[i], -np.asarray(touch.contacts.normal), atol=1e-12)
        if status in (Status.GRASPABLE, Status.CANNOT_GRASP):
            assert float(result.verified.rho[i]) == pytest.approx(float(again.rho), rel=1e-9)
            # The loop's own rho (PDHG, elastic LP with t* = 0) is the verified one.
            assert result.rho_search[i] == pytest.approx(float(again.rho), rel=1e-6)
        else:
            assert np.isnan(result.rho_search[i]) or not result.done[i]
        assert result.rescued[i] == (status is Status.GRASPABLE and float(again.rho) <= 1.0
                                     and np.all(result.contact_error[i] <= 1e-4)
                                     and result.clearance[i] >= 0)
    records = result.records(hand)
    assert all(r["rho"] is None or np.isfinite(r["rho"]) for r in records)


def test_new_step_limit_and_target_run_the_compiled_loop_again(setup):
    """steps and target are traced values of the jitted loop: a search with others
    compiles nothing new, and stops where they say."""
    hand, obj, q0, result = setup
    compiled = search._search_jit._cache_size()
    short = search.search(hand, obj, FINGERS, q0, SETTINGS,
                          search.SearchSettings(steps=2, target=1.2))
    assert search._search_jit._cache_size() == compiled
    # At target 1.2 the Table II grasp (rho* 1.09 at 1.8 N) is done where it starts;
    # no lane moves more than once in two evaluations.
    assert short.done[0] and short.steps[0] == 0
    assert float(short.verified.rho[0]) == pytest.approx(float(result.history_lp[0, 0]), rel=1e-6)
    assert np.all(short.steps <= 1) and short.history.shape == (2, q0.shape[0])
    # Lanes not done at the first evaluation took the long run's first step.
    for i in np.flatnonzero(~short.done | (short.steps > 0)):
        np.testing.assert_allclose(short.history[:, i], result.history[:2, i], rtol=1e-9)


def test_new_grasp_numbers_run_the_compiled_loop_again(setup):
    """The load, mu_s and P_max are traced data of the loop (`Target`): a search
    with others compiles nothing new, and its LP is theirs: at 1.0 N the Table
    II grasp is done where it starts, with the loop's rho* equal to HiGHS's on
    the grasp problem of those settings."""
    hand, obj, q0, result = setup
    compiled = search._search_jit._cache_size()
    lighter = {"model": "fpc", "load": 1.0, "mu_s": 0.35, "p_max_object": 0.002}
    short = search.search(hand, obj, FINGERS, q0, lighter, search.SearchSettings(steps=2))
    assert search._search_jit._cache_size() == compiled
    assert short.done[0] and short.steps[0] == 0 and short.rescued[0]
    rho = float(short.verified.rho[0])
    assert rho < 1.0 and rho != pytest.approx(float(result.history_lp[0, 0]), rel=1e-3)
    assert float(short.rho_search[0]) == pytest.approx(rho, rel=1e-6)


def test_unknown_grasp_setting_is_refused(setup):
    hand, obj, q0, _ = setup
    with pytest.raises(ValueError, match="problem_settings: unknown key 'lod'"):
        search.search(hand, obj, FINGERS, q0, {"model": "fpc", "lod": 1.0},
                      search.SearchSettings(steps=1))


def test_equal_structures_are_one_static_key():
    """Settings that spell one structure differently (defaults left out, enums
    or strings, 8.0 facets) give one static key of the compiled loop; another
    structure gives another."""
    from jaxgrasp.core.types import ContactModel

    short = search.Target.of(FINGERS, {"model": "fpc", "load": 1.8})
    spelled = search.Target.of(FINGERS, {"model": ContactModel.FPC, "formulation": "uncertain",
                                         "facets": 8.0, "nmu_friction": "equivalent",
                                         "mu_s": 0.4})
    assert short.structure == spelled.structure and hash(short.structure) == hash(spelled.structure)
    other = search.Target.of(FINGERS, {"model": "fpc", "facets": 6})
    assert other.structure != short.structure
    with pytest.raises(ValueError, match="not a valid ContactModel"):
        search.Target.of(FINGERS, {"model": "point"})


def test_a_step_limit_below_one_is_refused(setup):
    hand, obj, q0, _ = setup
    with pytest.raises(ValueError, match="settings.steps: expected an integer >= 1"):
        search.search(hand, obj, FINGERS, q0, SETTINGS, search.SearchSettings(steps=0))


def highs_objective(terms, variables, settings):
    """f of the search at `variables` with the elastic LP solved by HiGHS (float64)."""
    A, b, penalty, _, _, usable = terms(variables)
    assert bool(usable)
    c = search.elastic_objective(A.shape[1], settings.elastic_weight, A.dtype)
    lower = np.full(A.shape[1], -np.inf)
    lower[-1] = 0.0
    solution = HiGHS().solve(LP(c=np.asarray(c), A=np.asarray(A), b=np.asarray(b)), lower=lower)
    assert int(solution.status) == LPStatus.OPTIMAL
    return float(solution.objective) + float(penalty)


@pytest.fixture(scope="module")
def objective_functions(setup):
    """Jitted LP terms and objective value-and-gradient, shared by the gradient
    tests (one compilation per variable structure)."""
    hand, obj, _, _ = setup
    settings = search.SearchSettings()
    target = search.Target.of(FINGERS, SETTINGS)
    terms = jax.jit(lambda v: search.lane_terms(v, hand, obj, target, contacts_lib.IDENTITY,
                                                settings))
    value_and_grad = jax.jit(jax.value_and_grad(
        lambda v: search.objective(v, hand, obj, target, contacts_lib.IDENTITY, settings),
        has_aux=True))
    return settings, terms, value_and_grad


@pytest.mark.parametrize("lane, pose", [(1, False), (2, False), (3, False), (2, True)])
def test_objective_gradient_matches_finite_differences(setup, objective_functions, lane, pose):
    """Lane 1 is over the torque limit, lanes 2 and 3 friction-infeasible (t* > 0);
    with pose, the object's pose offset is a variable too. (Lane 0, the exact
    Table II posture, is a kink of rho*: its one-sided derivatives differ.)"""
    hand, obj, q0, _ = setup
    settings, terms, value_and_grad = objective_functions
    rng = np.random.default_rng(lane)
    variables = {"q": jnp.asarray(q0[lane])}
    direction = {"q": rng.normal(size=q0.shape[1])
                 * np.asarray(hand.finger_joints)[list(FINGERS)].any(axis=0)}  # moving joints
    if pose:
        variables["pose"] = jnp.asarray([0.0005, -0.0003, 0.0002, 0.01, -0.02, 0.005])
        direction["pose"] = rng.normal(size=6) * np.array([1e-2, 1e-2, 1e-2, 1.0, 1.0, 1.0])
    norm = np.sqrt(sum(np.sum(d ** 2) for d in direction.values()))
    direction = {k: d / norm for k, d in direction.items()}
    (value, _), grad = value_and_grad(variables)
    f0 = highs_objective(terms, variables, settings)
    assert float(value) == pytest.approx(f0, rel=1e-7)
    h = 1e-6

    def at(sign):
        moved = {k: jnp.asarray(np.asarray(v) + sign * h * direction[k]) for k, v in variables.items()}
        return highs_objective(terms, moved, settings)

    plus, minus = at(1.0), at(-1.0)
    fd = (plus - minus) / (2 * h)
    # A smooth point: both one-sided differences agree with the central one.
    assert (plus - f0) / h == pytest.approx(fd, rel=1e-2, abs=1e-3)
    assert (f0 - minus) / h == pytest.approx(fd, rel=1e-2, abs=1e-3)
    ad = sum(float(np.asarray(grad[k]) @ direction[k]) for k in variables)
    assert ad == pytest.approx(fd, rel=1e-5, abs=1e-6)


def test_search_command_writes_records_summary_and_plot(tmp_path, capsys):
    from jaxgrasp.cli import main

    assert main(["search", "--n", "8", "--seed", "5", "--steps", "4", "--load", "1.8",
                 "--simulate", "--sim-trials", "1", "--sim-engine", "c",
                 "--out", str(tmp_path)]) == 0
    rows = [json.loads(line) for line in (tmp_path / "search.jsonl").read_text().splitlines()]
    assert [r["index"] for r in rows] == list(range(8))
    searched = [r for r in rows if r["searched"]]
    assert searched and all(r["initial_status"] in ("friction_infeasible", "cannot_grasp")
                            for r in searched)
    assert all(r["rescued"] is None for r in rows if not r["searched"])
    summary = json.loads((tmp_path / "search_summary.json").read_text())
    assert summary["searched"] == len(searched)
    assert summary["rescued"] == sum(bool(r["rescued"]) for r in searched)
    assert (tmp_path / "search.png").read_bytes()[:4] == b"\x89PNG"
    # --simulate: exactly the rescued grasps carry a simulated outcome.
    for r in rows:
        assert (r["simulation"] is not None) == bool(r["rescued"])
        if r["simulation"] is not None:
            assert r["simulation"]["plan_rho"] == pytest.approx(r["rho"], rel=1e-9)
            assert r["simulation"]["group"] in "ABCD"
    assert summary["simulation"]["simulated"] == summary["rescued"]
    assert "searched" in capsys.readouterr().out
