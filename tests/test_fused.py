"""The fused IPM kernels (lp/fused.py): interpreted here, the whole-solve
kernel solves every lane as the batched IPM does (same iterations, same
statuses, the same point to rounding, HiGHS's optimal values), the iteration
kernel iterates as the batched IPM's while loop, and both lower for CUDA
through Pallas's Triton backend, the path they take on a GPU."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxgrasp.core import dense
from jaxgrasp.core.program import build_program
from jaxgrasp.core.types import LP
from jaxgrasp.lp import IPM, HiGHS, LPStatus
from jaxgrasp.lp import fused
from jaxgrasp.lp.fused import FusedIPM
from jaxgrasp.lp.ipm import _start_batch
from jaxgrasp.lp.polish import polish_once

from conftest import infeasible_lps, random_grasp_batch


@pytest.fixture(scope="module")
def grasp_lps():
    """24 FPC and 12 soft-finger grasp LPs (graspable, over the limits and
    friction-infeasible ones, so optimal and infeasible LPs)."""
    build = jax.jit(jax.vmap(build_program))
    lps = {model: build(random_grasp_batch(model, 3, count, 300)).lp
           for model, count in (("fpc", 24), ("soft", 12))}
    lps["fpc4"] = build(random_grasp_batch("fpc", 4, 16, 301)).lp
    return lps


@pytest.mark.parametrize("model", ["fpc", "soft"])
def test_fused_iterations_equal_the_batched_ipm_lane_by_lane(grasp_lps, model):
    """FPC LPs run the whole-solve kernel, soft-finger ones (above
    WHOLE_MAX_ROWS) the iteration kernel (FPC LPs of four contacts, 60 x 7,
    go through the whole-solve kernel in test_solver_accuracy.py)."""
    lp = grasp_lps[model]
    mask = np.ones(lp.c.shape[0], bool)
    mask[3] = False  # a skipped lane
    ref = IPM().solve(lp, mask=mask)
    got = FusedIPM(block=8).solve(lp, mask=mask)  # several blocks, the last one padded
    np.testing.assert_array_equal(np.asarray(got.status), np.asarray(ref.status))
    np.testing.assert_array_equal(np.asarray(got.iterations), np.asarray(ref.iterations))
    np.testing.assert_array_equal(np.asarray(got.polished), np.asarray(ref.polished))
    assert int(got.status[3]) == LPStatus.SKIPPED
    optimal = np.asarray(ref.status) == LPStatus.OPTIMAL
    assert optimal.sum() >= 6 and (np.asarray(ref.status) == LPStatus.PRIMAL_INFEASIBLE).any()
    np.testing.assert_allclose(np.asarray(got.x)[optimal], np.asarray(ref.x)[optimal],
                               rtol=1e-9, atol=1e-12)
    # And HiGHS, the reference: the same statuses and optimal values.
    highs = HiGHS().solve(jax.tree_util.tree_map(np.asarray, lp))
    solved = mask & (np.asarray(highs.status) == LPStatus.OPTIMAL)
    np.testing.assert_array_equal(np.asarray(got.status)[mask], np.asarray(highs.status)[mask])
    np.testing.assert_allclose(np.asarray(got.objective)[solved],
                               np.asarray(highs.objective)[solved], rtol=1e-9, atol=1e-12)


def test_whole_solve_kernel_retries_the_polish_where_the_first_ratio_fails(grasp_lps):
    """A first active-set ratio that takes every row (1e-30: the projection
    onto all of them fails, as the batched polish shows) leaves every lane to
    the kernel's later attempts, in its branches (Cholesky, then Jacobi's
    pseudo-inverse): the statuses and optimal values are HiGHS's, every
    optimal lane polished."""
    ratios = (1e-30, 1.0)
    lp = grasp_lps["fpc"]
    m, n = lp.A.shape[1:]
    assert fused.kernel_shape(m, n)[0] <= fused.WHOLE_MAX_ROWS and n <= dense.JACOBI_MAX
    highs = HiGHS().solve(jax.tree_util.tree_map(np.asarray, lp))
    optimal = np.asarray(highs.status) == LPStatus.OPTIMAL
    assert optimal.sum() >= 6
    point = IPM(polish=False).solve(lp)  # the interior point the polish starts from
    first = jax.vmap(lambda one, x, y: polish_once(one, x, y, None, None, 1e-9, ratios[0])[2])(
        lp, point.x, point.y)
    assert not np.asarray(first)[optimal].any()
    got = FusedIPM(block=8, polish_ratios=ratios).solve(lp)
    np.testing.assert_array_equal(np.asarray(got.status), np.asarray(highs.status))
    assert np.asarray(got.polished)[optimal].all()
    np.testing.assert_allclose(np.asarray(got.objective)[optimal],
                               np.asarray(highs.objective)[optimal], rtol=1e-9, atol=1e-12)


def test_fused_state_after_a_cap_equals_the_vmapped_loop(grasp_lps):
    """Stopped at 4 iterations, every lane's iterate (x, s, y and the residuals)
    equals the vmapped while loop's: the kernel is the same method, its sums
    taken in another order (rounding that the normal equations, whose
    condition grows as the iterate nears the boundary, amplify to about 1e-7)."""
    lp = grasp_lps["fpc"]
    cfg = FusedIPM()
    lane = _start_batch(cfg, lp, None, None, jnp.ones(lp.c.shape[0], bool))
    ref = jax.jit(jax.vmap(cfg.iterate_lane, in_axes=(0, None)))(lane, jnp.int32(4)).state
    got = fused.iterate(cfg, lane, jnp.int32(4), block=16, num_warps=4, interpret=True).state
    np.testing.assert_array_equal(np.asarray(got.iterations), np.asarray(ref.iterations))
    np.testing.assert_array_equal(np.asarray(got.done), np.asarray(ref.done))
    for name in ("x", "s", "y", "Ax", "ATy", "primal_residual", "dual_residual", "gap"):
        want = np.asarray(getattr(ref, name))
        np.testing.assert_allclose(np.asarray(getattr(got, name)), want, rtol=1e-6,
                                   atol=1e-9 * np.max(np.abs(want)), err_msg=name)


def test_fused_bounds_and_infeasible_lps_match_the_ipm():
    primal, dual = infeasible_lps()
    for lp, status in ((primal, LPStatus.PRIMAL_INFEASIBLE), (dual, LPStatus.DUAL_INFEASIBLE)):
        assert int(FusedIPM().solve(lp).status) == status == int(IPM().solve(lp).status)
    # A bounded LP: the bounds become rows (2 n more), solved in the kernel.
    lp = LP(c=jnp.array([1.0, -1.0]), A=jnp.array([[1.0, 1.0]]), b=jnp.array([1.0]))
    got = FusedIPM().solve(lp, lower=jnp.array([-2.0, 0.0]), upper=jnp.array([2.0, 0.5]))
    assert int(got.status) == LPStatus.OPTIMAL
    np.testing.assert_allclose(np.asarray(got.x), [-2.0, 0.5], atol=1e-9)
    # A non-finite LP never iterates.
    bad = lp.replace(b=jnp.array([np.nan]))
    assert int(FusedIPM().solve(bad).status) == LPStatus.NOT_CONVERGED


def test_lps_beyond_the_kernel_run_the_ipm_rounds():
    assert fused.fits(51, 4) and fused.fits(1024, 8)
    assert not fused.fits(1025, 4) and not fused.fits(60, 9)
    rng = np.random.default_rng(0)
    A = rng.normal(size=(3, 40, 9))
    lp = LP(c=jnp.asarray(rng.normal(size=(3, 9))), A=jnp.asarray(A),
            b=jnp.asarray(np.abs(rng.normal(size=(3, 40))) + 1.0))
    got, ref = FusedIPM().solve(lp), IPM().solve(lp)
    np.testing.assert_array_equal(np.asarray(got.status), np.asarray(ref.status))
    np.testing.assert_array_equal(np.asarray(got.x), np.asarray(ref.x))


@pytest.mark.parametrize("model", ["fpc", "fpc4", "soft"])
def test_fused_kernels_lower_for_cuda_through_triton(grasp_lps, model):
    """The GPU path: lowered for CUDA (no GPU needed), each kernel becomes one
    Triton custom call; an operation Pallas's Triton backend lacks fails here."""
    lp = jax.tree_util.tree_map(lambda a: a[:8], grasp_lps[model])
    cfg = FusedIPM()
    rows, _ = fused.kernel_shape(*lp.A.shape[1:])
    block = fused.default_block(rows, False)
    lane = _start_batch(cfg, lp, None, None, jnp.ones(8, bool))

    def iterations(lane):
        return fused.iterate(cfg, lane, jnp.int32(cfg.max_iters), block=block, num_warps=4,
                             interpret=False)

    def whole(lp):
        return fused.solve_whole(cfg, lp, jnp.ones(8, bool), block=block, num_warps=4,
                                 interpret=False)

    for fn, arg, name in ((iterations, lane, "fused_ipm"), (whole, lp, "fused_ipm_solve")):
        exported = jax.export.export(
            jax.jit(fn), platforms=["cuda"],
            disabled_checks=[jax.export.DisabledSafetyCheck.custom_call("__gpu$xla.gpu.triton")])(arg)
        text = exported.mlir_module()
        assert text.count("__gpu$xla.gpu.triton") == 1
        assert name in text and (name == "fused_ipm_solve") == ("fused_ipm_solve" in text)
