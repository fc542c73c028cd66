"""The REWS capacity LP against independent routes: 1 / rho*(1 N), the Fig. 6 sweep, and
re-solving (29) at the found scale (rho* = 1 there, > 1 just beyond)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxgrasp import capacity
from jaxgrasp.capacity import CapacityStatus
from jaxgrasp.core.types import Status
from jaxgrasp.paper import fig6, table2
from jaxgrasp.solve import solve


@pytest.fixture(scope="module", params=["fpc", "soft"])
def problem(request):
    return table2.table2_problem(request.param, "uncertain")


def test_largest_load_is_one_over_rho(problem):
    result = capacity.solve_capacity(problem, *capacity.load_directions(problem.rews))
    assert CapacityStatus(int(result.status)) is CapacityStatus.OPTIMAL
    assert float(result.t) == pytest.approx(1.0 / float(solve(problem).rho), rel=1e-7)


def test_largest_cm_box_matches_the_fig6_sweep():
    sweep = fig6.sweep(models=("fpc",), p_max_mm=(3.0,), cm_max_mm=8.0, cm_points=3)
    load = float(sweep.load[0, 0, 1])  # the largest load with a 4 mm CM box
    base = table2.table2_problem("fpc", "uncertain")
    problem = base.replace(rews=jnp.asarray(fig6.rews_vertices(load, 0.0)[:2]))
    result = capacity.solve_capacity(problem, *capacity.cm_directions(problem.rews, (1e-3, 0, 1e-3)))
    assert float(result.t) == pytest.approx(4.0, rel=1e-6)  # mm


def test_largest_force_resolves_to_rho_one(problem):
    base, direction = capacity.force_directions(problem.rews, (0.0, 0.0, 1.0))
    result = capacity.solve_capacity(problem, base, direction)
    t = float(result.t)
    assert CapacityStatus(int(result.status)) is CapacityStatus.OPTIMAL and t > 0
    at = solve(problem.replace(rews=jnp.asarray(base + t * direction)))
    assert float(at.rho) == pytest.approx(1.0, abs=1e-7)
    beyond = solve(problem.replace(rews=jnp.asarray(base + 1.01 * t * direction)))
    assert Status(int(beyond.status)) in (Status.CANNOT_GRASP, Status.FRICTION_INFEASIBLE)


def test_statuses_and_batch(problem):
    rews = np.asarray(problem.rews)
    zero = capacity.solve_capacity(problem, rews, np.zeros_like(rews))
    assert CapacityStatus(int(zero.status)) is CapacityStatus.UNBOUNDED
    heavy = capacity.solve_capacity(problem, 1e3 * rews, rews)  # 1 kN is not supported
    assert CapacityStatus(int(heavy.status)) is CapacityStatus.INFEASIBLE_AT_ZERO
    assert np.isnan(float(heavy.t))
    batch = jax.tree_util.tree_map(lambda *x: jnp.stack(x), problem, problem)
    a, b = capacity.load_directions(rews)
    both = capacity.solve_capacity(batch, np.stack([a, a]), np.stack([b, 2 * b]))
    single = capacity.solve_capacity(problem, a, b)
    np.testing.assert_allclose(both.t, [float(single.t), float(single.t) / 2], rtol=1e-9)


def test_a_lift_that_rescues_an_unsupported_load_is_infeasible_at_zero(problem):
    """A load with rho* = 1.2 is not supported (rho* is homogeneous in the REWS),
    but a lift of t N against gravity (+y) supports it for t in an interval above
    0: the case's REWS itself is not supported, so infeasible_at_zero, not the
    interval's upper end."""
    rews = 1.2 / float(solve(problem).rho) * np.asarray(problem.rews)
    assert Status(int(solve(problem.replace(rews=jnp.asarray(rews))).status)) is (
        Status.CANNOT_GRASP)
    base, direction = capacity.force_directions(rews, (0.0, 1.0, 0.0))
    result = capacity.solve_capacity(problem, base, direction)
    assert CapacityStatus(int(result.status)) is CapacityStatus.INFEASIBLE_AT_ZERO
    assert np.isnan(float(result.t))
    # Without the base check the LP gives the interval's upper end, which is supported.
    upper = capacity.solve_capacity(problem, base, direction, check_base=False)
    t = float(upper.t)
    assert CapacityStatus(int(upper.status)) is CapacityStatus.OPTIMAL and t > 0
    assert float(solve(problem.replace(rews=jnp.asarray(base + t * direction))).rho) == (
        pytest.approx(1.0, abs=1e-7))


def test_no_robust_internal_force_is_friction_infeasible(problem):
    """C1 on a 1.8 mm radius: P° = 3 mm gives theta_max > atan mu_s, mu_eq <= 0 (19),
    so `solve` says friction_infeasible, and so does the capacity LP (not
    invalid_input); a positive load would give t = 0.0, never -0.0."""
    contacts = problem.contacts
    small = problem.replace(contacts=contacts.replace(
        curvature=contacts.curvature.at[0].set(1.0 / 0.0018)))
    assert Status(int(solve(small).status)) is Status.FRICTION_INFEASIBLE
    result = capacity.solve_capacity(small, *capacity.load_directions(small.rews))
    assert CapacityStatus(int(result.status)) is CapacityStatus.FRICTION_INFEASIBLE
    assert np.isnan(float(result.t))


def test_capacity_command(capsys):
    import json

    from jaxgrasp.cli import main

    case = "configs/cases/table2_fpc_uncertain.json"
    assert main(["capacity", case, "--load", "--json"]) == 0
    record = json.loads(capsys.readouterr().out)
    expected = 1.0 / float(solve(table2.table2_problem("fpc", "uncertain")).rho)
    assert record["status"] == "optimal" and record["t"] == pytest.approx(expected, rel=1e-7)
    assert main(["capacity", case, "--load", "--force", "1,0,0"]) == 2
    assert "exactly one of" in capsys.readouterr().err
    assert main(["capacity", case, "--force", "0,0,0"]) == 2
    assert "--force: expected a nonzero direction" in capsys.readouterr().err
    assert main(["capacity", case, "--cm-box", "0,0,0"]) == 2
    assert "--cm-box: expected half-widths >= 0, not all 0" in capsys.readouterr().err


def test_capacity_jsonl_gives_every_line_a_record(tmp_path, capsys):
    """With --json, a bad line of a .jsonl gets its own invalid_input record
    (line number and error) in order among the good ones, as in `solve`;
    the good lines' t are those of each case alone; exit 1."""
    import json

    from jaxgrasp.cli import main

    good = open("configs/cases/table2_fpc_uncertain.json").read().replace("\n", " ")
    bad = json.loads(good)
    bad["mu_s"] = "high"
    path = tmp_path / "mixed.jsonl"
    path.write_text("\n".join([good, json.dumps(bad), "", good]) + "\n")
    assert main(["capacity", str(path), "--load", "--json"]) == 1
    records = [json.loads(r) for r in capsys.readouterr().out.splitlines()]
    assert [r["line"] for r in records] == [1, 2, 4]
    assert records[1]["status"] == "invalid_input" and records[1]["t"] is None
    assert "line 2" in records[1]["error"] and "field 'mu_s'" in records[1]["error"]
    expected = 1.0 / float(solve(table2.table2_problem("fpc", "uncertain")).rho)
    for r in (records[0], records[2]):
        assert r["status"] == "optimal" and r["t"] == pytest.approx(expected, rel=1e-7)
