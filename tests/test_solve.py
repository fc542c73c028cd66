"""solve(): phase 1 on the compacted lanes, statuses and the hidden fields of
unsolved grasps; lanes.py, the compaction helpers."""

import jax
import numpy as np
import pytest

from jaxgrasp.core.types import LP, Status
from jaxgrasp.lp import IPM, PDHG, HiGHS, LPStatus
from jaxgrasp.runtime import lanes
from jaxgrasp.solve import _build_batch, feasibility_lp, grasp_status, phase_one, solve

from conftest import random_grasp_batch


def test_bucket_and_pick():
    assert [lanes.bucket(n) for n in (0, 1, 2, 3, 5, 64, 65)] == [1, 1, 2, 4, 8, 64, 128]
    assert lanes.bucket(5, multiple=3) == 9
    # A batch smaller than 2 MIN_SUB_BATCH: the sub-batch has the batch's size
    # (its programs are the batch's).
    picked, padded = lanes.pick(np.array([False, True, False, True, True]))
    np.testing.assert_array_equal(picked, [1, 3, 4])
    np.testing.assert_array_equal(padded, [1, 3, 4, 1, 3])
    assert lanes.sub_batch_size(3, 100) == 100 and lanes.sub_batch_size(3, 128) == 64
    assert lanes.sub_batch_size(70, 100) == 100 and lanes.sub_batch_size(3, 99, multiple=4) == 64
    # A batch that a compiled program runs: its bucket, at least the smallest size.
    assert [lanes.batch_size(n) for n in (1, 64, 65, 200)] == [64, 64, 128, 256]
    assert lanes.batch_size(3, smallest=8) == 8 and lanes.batch_size(9, 4, 8) == 16
    assert lanes.batch_size(1, 3, 8) == 9  # a multiple of the device count
    rows = lanes.take({"a": np.arange(10.0).reshape(5, 2)}, padded)["a"]
    np.testing.assert_array_equal(rows[:4], [[2, 3], [6, 7], [8, 9], [2, 3]])
    # A large batch: 3 lanes are padded to MIN_SUB_BATCH, 100 to their bucket.
    few = np.zeros(5000, bool)
    few[[7, 70, 4999]] = True
    picked, padded = lanes.pick(few)
    assert padded.size == lanes.MIN_SUB_BATCH == 64
    np.testing.assert_array_equal(padded[:6], [7, 70, 4999, 7, 70, 4999])
    few[:100] = True
    assert lanes.pick(few)[1].size == 128
    assert lanes.sub_batch_size(3, 5000, multiple=3) == 66


def test_next_size_shrinks_by_eights_down_to_the_floor():
    assert lanes.next_size(5000, 5000) == 5000
    assert lanes.next_size(1000, 5000) == 5000  # 1024 lanes would not hold 1000
    assert lanes.next_size(100, 5000) == 128  # 8192 / 8 / 8
    assert lanes.next_size(3, 5000) == 128  # not 16: under the floor
    assert lanes.next_size(3, 512) == 64
    assert lanes.next_size(3, 100) == 100  # 16 is under the floor
    assert lanes.next_size(1, 64) == 64


@pytest.fixture(scope="module")
def batch():
    return random_grasp_batch("fpc", 3, 24, 777)


def test_phase_one_solves_only_the_chosen_lanes(batch):
    lp = _build_batch(batch).lp  # solve()'s own compiled builder
    chosen = np.zeros(24, bool)
    chosen[[1, 4, 5, 17, 23]] = True
    got = phase_one(IPM(), lp, chosen)
    assert np.all(np.isnan(got[~chosen]))
    # Each chosen lane alone, by HiGHS, in the textbook form (the friction and
    # normal rows only, minus t, and a bound t >= 0): the same violation t*.
    for i in np.flatnonzero(chosen):
        A, b = np.asarray(lp.A[i]), np.asarray(lp.b[i])
        rows = A[:, -1] == 0
        A_f = np.concatenate([A[rows, :-1], -np.ones((rows.sum(), 1))], axis=1)
        c = np.zeros(A.shape[1])
        c[-1] = 1.0
        lower = np.full(A.shape[1], -np.inf)
        lower[-1] = 0.0
        ref = HiGHS().solve(LP(c=c, A=A_f, b=b[rows]), lower=lower)
        assert int(ref.status) == LPStatus.OPTIMAL
        np.testing.assert_allclose(got[i], float(ref.objective), rtol=1e-7, atol=1e-9)


def test_phase_one_runs_the_programs_of_the_grasp_lps(batch):
    """The phase-1 LP has the grasp LP's shape and free variables: after the
    grasp LPs of a batch, phase 1 of 5 of them (a sub-batch of the size the
    solve's first round ran) compiles no new PDHG loop."""
    from jaxgrasp.lp import pdhg

    lp = _build_batch(batch).lp  # solve()'s own compiled builder
    one = feasibility_lp(jax.tree_util.tree_map(lambda a: a[0], lp))
    assert one.A.shape == lp.A.shape[1:]
    torque = np.asarray(lp.A[0, :, -1]) != 0
    first = np.flatnonzero(torque)[0]
    np.testing.assert_array_equal(np.asarray(one.A[first]), np.eye(lp.A.shape[2])[-1] * -1.0)
    assert float(one.b[first]) == 0.0 and not np.any(np.asarray(one.A[torque][1:]))
    PDHG().solve(lp)
    compiled = pdhg._run_batch._cache_size()
    chosen = np.zeros(24, bool)
    chosen[[1, 4, 5, 17, 23]] = True
    got = phase_one(PDHG(), lp, chosen)
    assert pdhg._run_batch._cache_size() == compiled
    np.testing.assert_allclose(got[chosen], phase_one(IPM(), lp, chosen)[chosen],
                               rtol=1e-6, atol=1e-7)


def test_solve_batch_matches_single_grasps_and_hides_unsolved(batch):
    out = solve(batch, solver=IPM())
    status = np.asarray(out.status)
    assert np.sum(status == Status.FRICTION_INFEASIBLE) >= 2  # phase 1 ran on some lanes
    solved = np.isin(status, [Status.GRASPABLE, Status.CANNOT_GRASP])
    wrenches = np.asarray(out.readout.contact_wrenches)
    assert np.all(np.isfinite(wrenches[solved])) and np.all(np.isnan(wrenches[~solved]))
    for i in (0, 3, 11, 20):
        one = solve(jax.tree_util.tree_map(lambda a: a[i], batch))  # HiGHS, one grasp
        assert int(one.status) == status[i]
        if solved[i]:
            np.testing.assert_allclose(float(out.rho[i]), float(one.rho), rtol=1e-7)
        else:
            assert np.isnan(float(out.rho[i])) and np.isnan(float(one.rho))
        if not np.isnan(float(one.violation)):
            np.testing.assert_allclose(out.violation[i], float(one.violation), rtol=1e-6,
                                       atol=1e-9)


def test_step_seconds_times_each_step_and_changes_nothing(batch):
    plain = solve(batch, solver=IPM())
    seconds = {}
    timed = solve(batch, solver=IPM(), step_seconds=seconds)
    assert list(seconds) == ["program", "solve", "phase 1", "readout", "status"]
    assert all(v >= 0.0 for v in seconds.values())
    np.testing.assert_array_equal(timed.status, plain.status)
    np.testing.assert_array_equal(np.asarray(timed.rho), np.asarray(plain.rho))


# (valid, mu_eq > 0, LP status, rho*, phase-1 violation) -> status with certificates
# (rho_star_with_status, no phase 1), and without (solve: phase 1 alone decides).
STATUS_RULES = [
    (False, True, LPStatus.OPTIMAL, 0.5, 0.0, Status.INVALID_INPUT),
    (True, False, LPStatus.SKIPPED, np.nan, np.nan, Status.FRICTION_INFEASIBLE),
    (True, True, LPStatus.DUAL_INFEASIBLE, np.nan, np.nan, Status.INVALID_INPUT),
    (True, True, LPStatus.OPTIMAL, 1.0, 0.0, Status.GRASPABLE),
    (True, True, LPStatus.OPTIMAL, 1.0 + 1e-12, 0.0, Status.CANNOT_GRASP),
    (True, True, LPStatus.NOT_CONVERGED, np.nan, 0.3, Status.FRICTION_INFEASIBLE),
    (True, True, LPStatus.NOT_CONVERGED, np.nan, 1e-9, Status.NOT_CONVERGED),
    (True, True, LPStatus.NOT_CONVERGED, np.nan, np.nan, Status.NOT_CONVERGED),
    (True, True, LPStatus.PRIMAL_INFEASIBLE, np.nan, 0.3, Status.FRICTION_INFEASIBLE),
    # Phase 1's feasible point outranks a certificate (an iterative solver's false
    # one on an ill-conditioned LP: rho* ~ 1e3, HiGHS cannot_grasp).
    (True, True, LPStatus.PRIMAL_INFEASIBLE, np.nan, 0.0, Status.NOT_CONVERGED),
]
# Where phase 1 measured nothing, the certificate stands only with certificates=True.
UNMEASURED = (True, True, LPStatus.PRIMAL_INFEASIBLE, np.nan, np.nan)


@pytest.mark.parametrize("traced", [False, True])
@pytest.mark.parametrize("certificates", [True, False])
def test_grasp_status_rules(traced, certificates):
    unmeasured = Status.FRICTION_INFEASIBLE if certificates else Status.NOT_CONVERGED
    rules = STATUS_RULES + [UNMEASURED + (unmeasured,)]
    *inputs, expected = [np.array(c) for c in zip(*rules)]
    inputs = [inputs[0].astype(bool), inputs[1].astype(bool),
              np.array([int(s) for s in inputs[2]]), inputs[3].astype(float),
              inputs[4].astype(float)]

    def status(*a):
        return grasp_status(*a, 1e-7, certificates=certificates)

    got = jax.jit(status)(*inputs) if traced else status(*inputs)
    assert [Status(int(s)) for s in np.asarray(got)] == list(expected)


def test_not_converged_advice_fits_the_solver_that_ran():
    """HiGHS has no iteration limit to raise: its not_converged record says so."""
    from jaxgrasp.io.case import load_case

    problem = load_case("configs/cases/table2_fpc_uncertain.json")
    for solver, name in ((None, "highs"), (IPM(), "ipm")):
        solution = solve(problem, solver=solver)
        assert solution.solver == name
        record = solution.replace(status=np.asarray(int(Status.NOT_CONVERGED))).to_dict()
        assert record["status"] == "not_converged"
        if name == "highs":
            assert record["message"].startswith("HiGHS stopped without an optimum")
            assert "max_iters" not in record["message"]
        else:
            assert record["message"] == Status.NOT_CONVERGED.message
            assert "max_iters" in record["message"]


class _Liar:
    """A batched solver that claims lane 2 of every batch infeasible (phase 1
    then finds it feasible): what `settle` exists for."""

    name, settle, answers_are_final = "liar", True, False

    def solve(self, lp, mask=None, **kwargs):
        import dataclasses

        out = IPM().solve(lp, mask=mask, **kwargs)
        status = np.array(out.status)
        if status.shape[0] > 2:
            status[2] = LPStatus.PRIMAL_INFEASIBLE
        return dataclasses.replace(out, status=status)


def test_a_solver_that_settles_leaves_no_grasp_not_converged(batch):
    """Where phase 1 contradicts a batched solver's claim, a settling solver's
    grasps are solved again by HiGHS: the statuses and rho* of HiGHS, the lane
    marked; without settling the same lane is not_converged."""
    reference = solve(batch)
    assert reference.statuses[2] in (Status.GRASPABLE, Status.CANNOT_GRASP)  # the case tested
    settled = solve(batch, solver=_Liar())
    unsettled = solve(batch, solver=type("Plain", (_Liar,), {"settle": False})())
    assert unsettled.statuses[2] is Status.NOT_CONVERGED
    assert settled.statuses == reference.statuses
    np.testing.assert_allclose(np.asarray(settled.rho), np.asarray(reference.rho), rtol=1e-7)
    assert settled.lane_solvers == ["liar"] * 2 + ["highs"] + ["liar"] * 21
