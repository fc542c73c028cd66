"""PDHG and IPM on generic LPs: optimality against HiGHS, bounds, infeasibility
certificates, warm starts, frozen and masked lanes."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxgrasp.core.types import LP
from jaxgrasp.lp import IPM, PDHG, HiGHS, LPStatus

from conftest import infeasible_lps


def random_lp(seed, m=30, n=6, batch=None):
    """Feasible, bounded LP: b = A x0 + slack, c = -A^T y0 with y0 >= 0 on a few rows."""
    rng = np.random.default_rng(seed)
    shape = () if batch is None else (batch,)
    A = rng.normal(size=shape + (m, n))
    x0 = rng.normal(size=shape + (n,))
    b = np.einsum("...mn,...n->...m", A, x0) + rng.uniform(0.05, 1.0, shape + (m,))
    y0 = rng.uniform(0.5, 1.5, shape + (m,)) * (rng.uniform(size=shape + (m,)) < 0.3)
    c = -np.einsum("...mn,...m->...n", A, y0)
    return LP(c=jnp.asarray(c), A=jnp.asarray(A), b=jnp.asarray(b))


SOLVERS = [PDHG(crossover=False), IPM()]


@pytest.mark.parametrize("solver", SOLVERS, ids=["pdhg", "ipm"])
def test_optimal_value_and_duals_match_highs(solver):
    lp = random_lp(0, batch=16)
    ref = HiGHS().solve(lp)
    out = solver.solve(lp)
    assert np.all(np.asarray(out.status) == LPStatus.OPTIMAL)
    assert np.all(np.asarray(out.polished))
    np.testing.assert_allclose(out.objective, ref.objective, rtol=1e-9, atol=1e-9)
    y = np.asarray(out.y)
    assert y.min() >= 0
    stationarity = np.asarray(lp.c) + np.einsum("bmn,bm->bn", np.asarray(lp.A), y)
    np.testing.assert_allclose(stationarity, 0.0, atol=1e-9)
    assert np.max(np.einsum("bmn,bn->bm", np.asarray(lp.A), np.asarray(out.x)) - np.asarray(lp.b)) <= 1e-9


@pytest.mark.parametrize("solver", SOLVERS, ids=["pdhg", "ipm"])
def test_bounds(solver):
    lp = random_lp(1, m=12, n=5, batch=4)
    lower = jnp.asarray(np.tile([-0.2, -np.inf, 0.0, -1.0, -np.inf], (4, 1)))
    upper = jnp.asarray(np.tile([0.3, 0.5, np.inf, 1.0, np.inf], (4, 1)))
    ref = HiGHS().solve(lp, lower=lower, upper=upper)
    out = solver.solve(lp, lower=lower, upper=upper)
    assert np.all(np.asarray(out.status) == LPStatus.OPTIMAL)
    np.testing.assert_allclose(out.objective, ref.objective, rtol=1e-8, atol=1e-9)
    x = np.asarray(out.x)
    assert np.all(x >= np.asarray(lower) - 1e-9) and np.all(x <= np.asarray(upper) + 1e-9)


@pytest.mark.parametrize("solver", SOLVERS, ids=["pdhg", "ipm"])
def test_infeasibility_certificates(solver):
    primal, dual = infeasible_lps()
    assert int(HiGHS().solve(primal).status) == LPStatus.PRIMAL_INFEASIBLE
    assert int(solver.solve(primal).status) == LPStatus.PRIMAL_INFEASIBLE
    assert int(HiGHS().solve(dual).status) == LPStatus.DUAL_INFEASIBLE
    assert int(solver.solve(dual).status) == LPStatus.DUAL_INFEASIBLE


@pytest.mark.parametrize("polish_every,factor", [(4, 5), (0, 2)])
def test_pdhg_warm_start_from_a_nearby_solution_is_much_faster(polish_every, factor):
    """Default (early polish): the warm lane is polished at its first check. Pure
    PDHG iterations (no polish until the end) gain less, but still >= 2x."""
    lp = random_lp(2, m=150, n=12)
    rng = np.random.default_rng(3)
    nearby = lp.replace(b=lp.b + 1e-4 * jnp.asarray(rng.normal(size=lp.b.shape)))
    solver = PDHG(crossover=False, polish_every=polish_every)
    previous = solver.solve(nearby)
    cold = solver.solve(lp)
    warm = solver.solve(lp, x0=previous.x, y0=previous.y)
    assert int(cold.status) == int(warm.status) == LPStatus.OPTIMAL
    assert float(warm.objective) == pytest.approx(float(cold.objective), rel=1e-8)
    assert int(warm.iterations) * factor <= int(cold.iterations)


def test_pdhg_lanes_are_independent_and_frozen():
    easy = random_lp(4, m=10, n=3)
    hard = random_lp(5, m=80, n=8)
    pad = lambda lp: LP(c=jnp.pad(lp.c, (0, 5)), A=jnp.pad(lp.A, ((0, 70), (0, 5))),  # noqa: E731
                        b=jnp.pad(lp.b, (0, 70)))
    lower = jnp.concatenate([jnp.full(3, -jnp.inf), jnp.zeros(5)])
    upper = jnp.concatenate([jnp.full(3, jnp.inf), jnp.zeros(5)])
    solver = PDHG(crossover=False, polish_every=0)
    alone = solver.solve(pad(easy), lower=lower, upper=upper)
    batch = jax.tree_util.tree_map(lambda a, b: jnp.stack([a, b]), pad(easy), hard)
    together = solver.solve(batch, lower=jnp.stack([lower, jnp.full(8, -jnp.inf)]),
                            upper=jnp.stack([upper, jnp.full(8, jnp.inf)]))
    assert int(together.iterations[0]) == int(alone.iterations)
    assert int(together.iterations[1]) != int(alone.iterations)
    np.testing.assert_allclose(together.x[0], alone.x, rtol=1e-10, atol=1e-12)
    assert float(alone.objective) == pytest.approx(float(HiGHS().solve(easy).objective), rel=1e-9)


@pytest.mark.parametrize("solver", SOLVERS, ids=["pdhg", "ipm"])
def test_masked_lanes_are_skipped(solver):
    lp = random_lp(6, batch=3)
    out = solver.solve(lp, mask=np.array([True, False, True]))
    assert [int(s) for s in out.status] == [LPStatus.OPTIMAL, LPStatus.SKIPPED, LPStatus.OPTIMAL]


def test_pure_jax_lane_solve_under_jit_matches_batch():
    lp = random_lp(7)
    for solver in SOLVERS:
        lane = jax.jit(solver.solve_lane)(lp)
        assert float(lane.objective) == pytest.approx(float(HiGHS().solve(lp).objective), rel=1e-9)


def test_float32_pdhg_accuracy():
    lp = random_lp(8, batch=8)
    ref = HiGHS().solve(lp)
    out = PDHG(dtype="float32").solve(lp)
    assert out.x.dtype == jnp.float32
    rel = np.abs(np.asarray(out.objective) - np.asarray(ref.objective)) / np.maximum(
        1, np.abs(np.asarray(ref.objective)))
    assert rel.max() <= 1e-4


def test_configs_are_immutable():
    with pytest.raises(dataclasses.FrozenInstanceError):
        PDHG().max_iters = 3
    with pytest.raises(dataclasses.FrozenInstanceError):
        IPM().eps_rel = 1e-3


def test_auto_picks_the_measured_solver_per_shape_and_matches_highs():
    import jax.numpy as jnp

    from jaxgrasp.paper import table2
    from jaxgrasp.lp import IPM, Auto, HiGHS
    from jaxgrasp.solve import _build_one  # solve()'s compiled builder
    from jaxgrasp.solve import solve as solve_grasp

    from jaxgrasp.lp import FusedIPM

    for model, chosen in (("fpc", IPM), ("soft", HiGHS)):
        problem = table2.table2_problem(model, "uncertain")
        lp = _build_one(problem).lp
        assert isinstance(Auto().choose(lp), chosen), model
        # On a GPU, the fused kernel for both (they fit its tiles); past them, as here.
        assert type(Auto().choose(lp, backend="gpu")) is FusedIPM, model
        wide = LP(c=jnp.zeros(4), A=jnp.zeros((1100, 4)), b=jnp.ones(1100))
        assert type(Auto().choose(wide, backend="gpu")) is HiGHS
        assert type(Auto().choose(LP(c=lp.c, A=lp.A[:200], b=lp.b[:200]), backend="gpu")) \
            is FusedIPM
        auto, reference = solve_grasp(problem, solver=Auto()), solve_grasp(problem)
        assert auto.statuses == reference.statuses
        assert float(auto.rho) == pytest.approx(float(reference.rho), rel=1e-10)
        assert jnp.ndim(lp.A) == 2


def test_auto_settles_the_lanes_a_batched_solver_leaves_with_highs():
    """Lanes the batched solver stops on (an IPM held to 3 iterations) are solved
    again by HiGHS: every status final and HiGHS's, the settled lanes marked,
    the others untouched; masked lanes stay skipped."""
    from jaxgrasp.lp import auto

    lp = random_lp(4, batch=12)
    mask = np.arange(12) != 5
    rough = IPM(max_iters=3, round_iters=3).solve(lp, mask=mask)
    left = mask & (np.asarray(rough.status) == LPStatus.NOT_CONVERGED)
    assert left.sum() >= 3  # the case under test
    settled = auto.settle(lp, rough, mask)
    reference = HiGHS().solve(lp, mask=mask)
    np.testing.assert_array_equal(np.asarray(settled.settled), left)
    np.testing.assert_array_equal(np.asarray(settled.status)[mask],
                                  np.asarray(reference.status)[mask])
    np.testing.assert_allclose(np.asarray(settled.objective)[left],
                               np.asarray(reference.objective)[left], rtol=1e-12)
    kept = mask & ~left
    np.testing.assert_array_equal(np.asarray(settled.x)[kept], np.asarray(rough.x)[kept])
    assert np.asarray(settled.status)[5] == np.asarray(rough.status)[5]
    finished = IPM().solve(lp, mask=mask)  # nothing left: nothing changes
    again = auto.settle(lp, finished, mask)
    assert not np.any(again.settled)
    np.testing.assert_array_equal(np.asarray(again.x), np.asarray(finished.x))


def test_ipm_fused_and_library_linear_algebra_agree():
    lp = random_lp(11, batch=16)
    fused, library = IPM().solve(lp), IPM(fused=False).solve(lp)
    ref = HiGHS().solve(lp)
    np.testing.assert_array_equal(fused.status, library.status)
    np.testing.assert_allclose(fused.objective, ref.objective, rtol=1e-9)
    np.testing.assert_allclose(library.objective, ref.objective, rtol=1e-9)


def test_ipm_non_finite_and_masked_lanes_do_not_hold_up_the_batch():
    lp = random_lp(12, batch=6)
    A = np.array(lp.A)
    A[1, 0, 0] = np.nan
    lp = LP(c=lp.c, A=jnp.asarray(A), b=lp.b)
    mask = np.array([True, True, False, True, True, True])
    out = IPM().solve(lp, mask=mask)
    status = [int(s) for s in out.status]
    assert status == [LPStatus.OPTIMAL, LPStatus.NOT_CONVERGED, LPStatus.SKIPPED] + [
        LPStatus.OPTIMAL] * 3
    assert np.all(np.isnan(np.asarray(out.x[1])))
    assert int(out.iterations[1]) == int(out.iterations[2]) == 0
    good = np.array([0, 3, 4, 5])
    ref = HiGHS().solve(jax.tree_util.tree_map(lambda a: a[good], lp))
    np.testing.assert_allclose(np.asarray(out.objective)[good], ref.objective, rtol=1e-9)
    # The reference gives the non-finite lane the same status, never an answer.
    whole = HiGHS().solve(lp, mask=mask)
    assert [int(s) for s in whole.status] == status
    assert np.all(np.isnan(whole.x[1])) and np.isnan(whole.objective[1])


@pytest.mark.parametrize("floor, sizes", [(1, [64, 8, 1]), (None, [64, 64, 64])])
def test_ipm_lane_compaction_gives_the_uncompacted_answers(monkeypatch, floor, sizes):
    """Lanes still running after a round of round_iters go on from where they
    stopped in a compacted sub-batch: the same points as one uncompacted run
    (here round_iters = 2 stops every lane several times). Without a floor on
    the sub-batch (1), the sub-batches shrink by eights to one lane; with the
    default floor (lanes.MIN_SUB_BATCH = 64) they stop at 64."""
    from jaxgrasp.lp import ipm as ipm_module
    if floor is not None:
        monkeypatch.setattr(ipm_module.lanes, "MIN_SUB_BATCH", floor)
    gathered = []
    take = ipm_module.lanes.take
    monkeypatch.setattr(ipm_module.lanes, "take",
                        lambda tree, idx: gathered.append(len(idx)) or take(tree, idx))
    lp = random_lp(14, batch=512)  # 7 to 11 iterations: the last rounds have few lanes running
    compacted, whole = IPM(round_iters=2).solve(lp), IPM(round_iters=80).solve(lp)
    assert gathered == sizes  # the rounds after the first ran compacted
    np.testing.assert_array_equal(compacted.status, whole.status)
    np.testing.assert_array_equal(compacted.iterations, whole.iterations)
    np.testing.assert_allclose(compacted.x, whole.x, rtol=1e-12, atol=1e-14)
    assert int(np.min(whole.iterations)) > 2


def test_ipm_staged_polish_equals_every_ratio_on_every_lane(monkeypatch):
    """`IPM.solve` polishes the batch with the first ratio and only the lanes it
    leaves with the rest: lane by lane the answer of `solve_lane`, which tries
    every ratio in order. A first ratio of 1e30 takes almost no row as active,
    so its polish fails and the second stage must do the work."""
    from jaxgrasp.lp import ipm as ipm_module
    gathered = []
    take = ipm_module.lanes.take
    monkeypatch.setattr(ipm_module.lanes, "take",
                        lambda tree, idx: gathered.append(len(idx)) or take(tree, idx))
    lp = random_lp(15, batch=12)
    for ratios in ((1e30, 1.0, 1e2), (1.0, 1e2)):
        gathered.clear()
        solver = IPM(polish_ratios=ratios)
        staged = solver.solve(lp)
        lanewise = jax.jit(jax.vmap(solver.solve_lane))(lp)
        assert np.all(np.asarray(staged.polished)), ratios
        np.testing.assert_array_equal(staged.status, lanewise.status)
        np.testing.assert_array_equal(staged.polished, lanewise.polished)
        np.testing.assert_allclose(staged.x, lanewise.x, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(staged.objective, HiGHS().solve(lp).objective, rtol=1e-9)
        # 1e30: every lane goes on to the second stage (a sub-batch of the
        # batch's own 12 lanes: `lanes.sub_batch_size`); 1.0: none needs it.
        assert gathered == ([12] if ratios[0] == 1e30 else []), ratios


def test_ipm_free_lp_carries_no_bound_rows_and_matches_infinite_bounds():
    """Without bounds (x free, as in (29)) the IPM adds no rows to A; given
    infinite bounds it adds 2 n rows 0 <= 1. Both reach HiGHS's optimum, and
    the polish of a free LP equals the polish with infinite bounds."""
    from jaxgrasp.lp.polish import polish
    lp = random_lp(16, m=25, n=5, batch=8)
    solver = IPM()
    inf = np.full((8, 5), np.inf)
    free_lane = jax.jit(jax.vmap(solver.start_lane))(lp)
    bounded_lane = jax.jit(jax.vmap(solver.start_lane))(lp, -inf, inf)
    assert free_lane.ext.A.shape == (8, 25, 5) and free_lane.lower is None
    assert bounded_lane.ext.A.shape == (8, 35, 5)
    ref = HiGHS().solve(lp)
    free, bounded = solver.solve(lp), solver.solve(lp, lower=-inf, upper=inf)
    for out in (free, bounded):
        assert np.all(np.asarray(out.status) == LPStatus.OPTIMAL) and np.all(np.asarray(out.polished))
        np.testing.assert_allclose(out.objective, ref.objective, rtol=1e-9, atol=1e-9)
    # The polish alone, from the same approximate point (HiGHS's, perturbed).
    rng = np.random.default_rng(3)
    x = np.asarray(ref.x) + 1e-9 * rng.normal(size=(8, 5))
    y = np.maximum(np.asarray(ref.y) + 1e-9 * rng.normal(size=(8, 25)), 0.0)
    tol = solver.tolerances(jnp.float64)[3]
    x_free, y_free, ok_free = jax.jit(jax.vmap(lambda *a: polish(*a, None, None, tol)))(lp, x, y)
    x_inf, y_inf, ok_inf = jax.jit(jax.vmap(lambda *a: polish(*a, tol)))(lp, x, y, -inf, inf)
    assert np.all(np.asarray(ok_free)) and np.all(np.asarray(ok_inf))
    np.testing.assert_allclose(x_free, x_inf, rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(y_free, y_inf, rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(x_free, ref.x, rtol=1e-9, atol=1e-9)


def test_pdhg_polishes_a_free_lp_without_bound_rows(monkeypatch):
    """The PDHG fills missing bounds with -inf / +inf for its own steps, but a
    free LP's polish (in the loop, at the end) gets no bounds, so no bound
    rows; given bounds reach it. Either way the answer is HiGHS's."""
    from jaxgrasp.lp import pdhg, polish as polish_module
    seen = []

    def spy(lp, x, y, lower, upper, tol, *args, **kwargs):
        seen.append(lower is None and upper is None)
        return polish_module.polish(lp, x, y, lower, upper, tol, *args, **kwargs)

    monkeypatch.setattr(pdhg, "polish", spy)
    jax.clear_caches()  # so that the solver's jitted batch functions are traced anew
    lp = random_lp(17, m=25, n=5, batch=8)
    ref = HiGHS().solve(lp)
    inf = np.full((8, 5), np.inf)
    solver = PDHG(crossover=False, polish_every=2)
    free = solver.solve(lp)
    assert seen and all(seen)  # traced calls: in the loop and at the end
    seen.clear()
    bounded = solver.solve(lp, lower=-inf, upper=inf)
    assert seen and not any(seen)
    for out in (free, bounded):
        assert np.all(np.asarray(out.status) == LPStatus.OPTIMAL) and np.all(np.asarray(out.polished))
        np.testing.assert_allclose(out.objective, ref.objective, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(free.x, bounded.x, rtol=1e-7, atol=1e-8)
