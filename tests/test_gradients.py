"""d rho* / d(problem data) by the envelope theorem against central finite
differences of HiGHS-solved rho*, on non-degenerate cases."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxgrasp.lp import HiGHS, IPM, PDHG
from jaxgrasp.lp.solution import LPStatus
from jaxgrasp.lp.value import optimal_value, optimal_value_and_status
from jaxgrasp.sensitivity import (rho_star, rho_star_with_status, sensitivity,
                                  sensitivity_at, sensitivity_at_batch)
from jaxgrasp.solve import _build_one, solve  # solve()'s compiled builder
from jaxgrasp.core.types import LP, Status

from conftest import infeasible_lps, random_problem


def non_degenerate(problem):
    """Unique primal and dual solution: exactly n active rows, all with positive duals."""
    lp = _build_one(problem).lp
    out = HiGHS().solve(lp)
    if int(out.status) != 0:
        return False
    slack = np.asarray(lp.b) - np.asarray(lp.A) @ np.asarray(out.x)
    active = slack <= 1e-9 * (1 + np.abs(np.asarray(lp.b)))
    n = lp.c.shape[0]
    return active.sum() == n and np.all(np.asarray(out.y)[active] > 1e-7) and np.linalg.matrix_rank(
        np.asarray(lp.A)[active]) == n


def cases():
    found = []
    for model in ("fpc", "soft"):
        seed = 0
        count = 0
        while count < 1:
            p = random_problem(100 + seed, model=model, p_max=0.002)
            seed += 1
            if non_degenerate(p):
                found.append(pytest.param(p, id=f"{model}-{99 + seed}"))
                count += 1
    return found


CASES = cases()

FIELDS = {  # name: (getter, setter, finite-difference step)
    "position": (lambda p: p.contacts.position,
                 lambda p, v: p.replace(contacts=p.contacts.replace(position=v)), 1e-7),
    "normal": (lambda p: p.contacts.normal,
               lambda p, v: p.replace(contacts=p.contacts.replace(normal=v)), 1e-6),
    "jacobian": (lambda p: p.contacts.jacobian,
                 lambda p, v: p.replace(contacts=p.contacts.replace(jacobian=v)), 1e-7),
    "jacobian_dq": (lambda p: p.contacts.jacobian_dq,
                    lambda p, v: p.replace(contacts=p.contacts.replace(jacobian_dq=v)), 1e-6),
    "mu_s": (lambda p: p.mu_s, lambda p, v: p.replace(mu_s=v), 1e-6),
    "p_max_object": (lambda p: p.p_max_object, lambda p, v: p.replace(p_max_object=v), 1e-8),
    "p_max_finger": (lambda p: p.p_max_finger, lambda p, v: p.replace(p_max_finger=v), 1e-8),
    "rews": (lambda p: p.rews, lambda p, v: p.replace(rews=v), 1e-6),
    "tau_max": (lambda p: p.tau_max, lambda p, v: p.replace(tau_max=v), 1e-6),
}


def highs_rho(problem):
    return float(solve(problem).rho)


@pytest.mark.parametrize("problem", CASES)
@pytest.mark.parametrize("field", sorted(FIELDS))
def test_directional_derivative_matches_finite_differences(problem, field):
    get, put, h = FIELDS[field]
    value = get(problem)
    direction = jnp.asarray(np.random.default_rng(0).normal(size=np.shape(value)))
    _, jvp = jax.jvp(lambda v: rho_star(put(problem, v)), (value,), (direction,))
    fd = (highs_rho(put(problem, value + h * direction))
          - highs_rho(put(problem, value - h * direction))) / (2 * h)
    assert float(jvp) == pytest.approx(fd, rel=1e-5, abs=1e-9)


def test_gradient_of_mu_m_soft():
    problem = [c.values[0] for c in CASES if c.id.startswith("soft")][0]
    grad = jax.grad(lambda v: rho_star(problem.replace(mu_m=v)))(problem.mu_m)
    h = 1e-8
    fd = (highs_rho(problem.replace(mu_m=problem.mu_m + h))
          - highs_rho(problem.replace(mu_m=problem.mu_m - h))) / (2 * h)
    assert float(grad) == pytest.approx(fd, rel=1e-5, abs=1e-9)


def test_full_gradient_and_solver_independence():
    problem = CASES[0].values[0]
    f = lambda pos: rho_star(problem.replace(contacts=problem.contacts.replace(position=pos)))  # noqa
    g_ipm = jax.grad(f)(problem.contacts.position)
    g_pdhg = jax.grad(lambda pos: rho_star(problem.replace(
        contacts=problem.contacts.replace(position=pos)), solver=PDHG()))(problem.contacts.position)
    g_highs = jax.grad(lambda pos: rho_star(problem.replace(
        contacts=problem.contacts.replace(position=pos)), solver=HiGHS()))(problem.contacts.position)
    np.testing.assert_allclose(g_pdhg, g_ipm, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(g_highs, g_ipm, rtol=1e-6, atol=1e-9)


def test_lp_value_gradient_in_lp_data():
    """d v/d b = -y, d v/d c = x, d v/d A = y x^T at a non-degenerate optimum."""
    lp = _build_one(CASES[0].values[0]).lp
    out = HiGHS().solve(lp)
    gc, gA, gb = jax.grad(lambda c, A, b: optimal_value(lp.replace(c=c, A=A, b=b), IPM()),
                          argnums=(0, 1, 2))(lp.c, lp.A, lp.b)
    np.testing.assert_allclose(gb, -np.asarray(out.y), atol=1e-8)
    np.testing.assert_allclose(gc, out.x, atol=1e-8)
    np.testing.assert_allclose(gA, np.outer(out.y, out.x), atol=1e-8)


@pytest.mark.parametrize("solver", [IPM(), PDHG(), HiGHS()], ids=["ipm", "pdhg", "highs"])
def test_lp_value_and_gradient_are_nan_without_an_optimum(solver):
    """An infeasible or unbounded LP has no value: NaN and a NaN gradient (the
    batched solvers' c.x of their last iterate would be a meaningless number),
    also beside a solved lane in one vmapped batch."""
    infeasible, unbounded = infeasible_lps()
    solved = infeasible.replace(c=jnp.array([1.0, 1.0]), b=jnp.array([2.0, -1.0, 3.0, -0.5]))

    def value(c, A, b):
        return optimal_value(LP(c=c, A=A, b=b), solver)

    one, gradient = jax.jit(value), jax.jit(jax.grad(value, argnums=(0, 1, 2)))
    for lp in (infeasible, unbounded):
        assert np.isnan(float(one(lp.c, lp.A, lp.b)))
        for g in gradient(lp.c, lp.A, lp.b):
            assert np.all(np.isnan(np.asarray(g)))
    batch = jax.tree_util.tree_map(lambda *a: jnp.stack(a), solved, infeasible)
    values = jax.jit(jax.vmap(value))(batch.c, batch.A, batch.b)
    grads = jax.jit(jax.vmap(jax.grad(value)))(batch.c, batch.A, batch.b)
    # min x1 + x2 s.t. 1 <= x1 <= 2, 0.5 <= x2 <= 3: 1.5 at (1, 0.5), d v / d c = x*.
    np.testing.assert_allclose(values[0], 1.5, rtol=1e-8)
    np.testing.assert_allclose(grads[0], [1.0, 0.5], rtol=1e-7)
    assert np.isnan(float(values[1])) and np.all(np.isnan(np.asarray(grads[1])))


def status_cases():
    """One grasp of each status; the NaN sits off every contact's chain, so the
    LP never reads it (its solver answers OPTIMAL), but the input is invalid."""
    good = random_problem(101, p_max=0.002)
    jacobian_dq = good.contacts.jacobian_dq.at[0, 0, 5, 5].set(jnp.nan)  # contact 0: joints 0-2
    return {
        Status.CANNOT_GRASP: good,
        Status.GRASPABLE: random_problem(102, p_max=0.001, load=0.2),
        Status.INVALID_INPUT: good.replace(contacts=good.contacts.replace(jacobian_dq=jacobian_dq)),
        # P_max above the object's radius of curvature x 2: no margins (invalid).
        "p_max": good.replace(p_max_object=jnp.asarray(0.09)),
        Status.FRICTION_INFEASIBLE: good.replace(mu_s=jnp.asarray(0.01)),  # mu_eq <= 0 (19)
        "lp infeasible": good.replace(p_max_object=jnp.asarray(0.076)),  # mu_eq > 0, LP infeasible
    }


@pytest.mark.parametrize("solver", [IPM(), HiGHS()], ids=["ipm", "highs"])
def test_rho_star_with_status_matches_solve_and_keeps_the_solved_lanes(solver):
    """Statuses and rho* as `solve` gives them (HiGHS, phase 1), in one vmapped
    jit of value_and_grad; the unsolved lanes have NaN gradients, and the solved
    lanes' gradients equal those of each grasp alone."""
    cases = status_cases()
    problems = list(cases.values())
    batch = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *problems)
    reference = solve(batch)
    assert list(cases)[:2] == reference.statuses[:2]
    assert reference.statuses[2:] == [Status.INVALID_INPUT, Status.INVALID_INPUT,
                                      Status.FRICTION_INFEASIBLE, Status.FRICTION_INFEASIBLE]
    # The NaN the LP never reads: its LP alone has an optimum.
    lp = _build_one(cases[Status.INVALID_INPUT]).lp
    assert int(optimal_value_and_status(lp, solver)[1]) == LPStatus.OPTIMAL

    put_position = FIELDS["position"][1]

    def rho_of_positions(position, problem):
        return rho_star_with_status(put_position(problem, position), solver)

    (rho, status), grad = jax.jit(jax.vmap(jax.value_and_grad(rho_of_positions, has_aux=True)))(
        batch.contacts.position, batch)
    np.testing.assert_array_equal(np.asarray(status), np.asarray(reference.status))
    solved = np.isin(np.asarray(status), [Status.GRASPABLE, Status.CANNOT_GRASP])
    np.testing.assert_allclose(np.asarray(rho)[solved], np.asarray(reference.rho)[solved],
                               rtol=1e-8)
    assert np.all(np.isnan(np.asarray(rho)[~solved]))
    assert np.all(np.isnan(np.asarray(grad)[~solved]))
    for i in np.flatnonzero(solved):
        alone = jax.grad(lambda pos: rho_star(put_position(problems[i], pos), solver))(
            problems[i].contacts.position)
        assert np.all(np.isfinite(np.asarray(alone)))
        np.testing.assert_allclose(np.asarray(grad[i]), np.asarray(alone), rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("problem", CASES)
def test_sensitivity_matches_central_differences_of_highs(problem):
    """Each field of `sensitivity` against central differences of HiGHS-solved
    rho* (arrays along a random direction), with HiGHS and the IPM inside, and
    of `sensitivity_at` from the x*, y* of `solve` (HiGHS, solved once)."""
    got = {type(s).__name__: sensitivity(problem, s) for s in (HiGHS(), IPM())}
    solution = solve(problem)
    got["solve"] = sensitivity_at(problem, solution.lp.x, solution.lp.y, solution.status)
    assert int(got["solve"].status) == int(solution.status)
    np.testing.assert_allclose(float(got["solve"].rho), highs_rho(problem), rtol=1e-10)
    assert int(got["HiGHS"].status) == int(solve(problem).status)
    np.testing.assert_allclose(float(got["HiGHS"].rho), highs_rho(problem), rtol=1e-10)
    fields = {name: FIELDS[name] for name in ("p_max_object", "p_max_finger", "mu_s", "rews",
                                              "tau_max", "position")}
    fields["mu_m"] = (lambda p: p.mu_m, lambda p, v: p.replace(mu_m=v), 1e-8)
    rng = np.random.default_rng(0)
    for name, (get, put, step) in fields.items():
        value = np.asarray(get(problem), float)
        direction = rng.normal(size=value.shape)
        fd = (highs_rho(put(problem, jnp.asarray(value + step * direction)))
              - highs_rho(put(problem, jnp.asarray(value - step * direction)))) / (2 * step)
        for solver, sens in got.items():
            grad = np.asarray(getattr(sens, name))
            assert grad.shape == value.shape, name
            np.testing.assert_allclose(np.sum(grad * direction), fd, rtol=1e-5, atol=1e-6,
                                       err_msg=f"{name} ({solver})")
    if problem.model.value == "fpc":
        assert float(got["HiGHS"].mu_m) == 0.0  # mu_m is not in the FPC LP
    # rho* is homogeneous of degree 1 in the REWS (scaling every vertex scales
    # rho*): Euler's identity sum(w_vl . d rho*/d w_vl) = rho*.
    for sens in got.values():
        np.testing.assert_allclose(float(jnp.sum(sens.rews * problem.rews)), float(sens.rho),
                                   rtol=1e-10)


def test_sensitivity_at_batch_keeps_each_grasps_status_and_hides_the_unsolved():
    """`sensitivity_at_batch` from one batched `solve` (IPM): where solved, equal
    to `sensitivity` of that grasp alone with HiGHS inside (its own LP solve);
    a friction-infeasible grasp (mu_eq <= 0) keeps solve's status and has NaN
    in every field, without touching the others."""
    from jaxgrasp.sensitivity import derivative_fields

    problems = [random_problem(100 + k, p_max=0.002) for k in range(3)]
    problems[1] = problems[1].replace(mu_s=jnp.asarray(0.01))
    batch = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *problems)
    solution = solve(batch, IPM())
    got = sensitivity_at_batch(batch, solution.lp.x, solution.lp.y, jnp.asarray(solution.status))
    np.testing.assert_array_equal(np.asarray(got.status), solution.status)
    assert solution.status[1] == Status.FRICTION_INFEASIBLE
    for name in ("rho",) + derivative_fields():
        assert np.all(np.isnan(np.asarray(getattr(got, name))[1])), name
    for k in (0, 2):
        assert solution.status[k] in (Status.GRASPABLE, Status.CANNOT_GRASP)
        alone = sensitivity(problems[k], HiGHS())
        np.testing.assert_allclose(float(got.rho[k]), float(alone.rho), rtol=1e-9)
        for name in derivative_fields():
            np.testing.assert_allclose(np.asarray(getattr(got, name))[k],
                                       np.asarray(getattr(alone, name)), rtol=1e-6, atol=1e-8,
                                       err_msg=name)
