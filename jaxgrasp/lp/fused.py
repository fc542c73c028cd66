"""The IPM in one fused kernel per block of LPs (Pallas).

The batched IPM (`ipm.py`) is a vmapped while loop: every iteration is a
sequence of XLA kernels, each of which reads its operands (A among them) from
memory and writes its result back, so that a grasp LP of 51 x 4 is read and
written dozens of times per iteration, and its Ruiz scaling and polish are
more XLA programs around the loop. Here one kernel runs a block of `block`
LPs:

- the whole-solve kernel (`solve_whole`, free LPs such as the grasp LP (29),
  of at most `WHOLE_MAX_ROWS` rows) reads each LP's A, b and c once, scales
  it (Ruiz, `scaling.prepare`), starts (`IPM.init`), iterates, unscales and
  polishes it (`polish.polish_once`: every active-set ratio, first by a
  Cholesky solve, then, for n <= `dense.JACOBI_MAX`, by the batched polish's
  Jacobi pseudo-inverse; each attempt after the first only in blocks that
  still have an unpolished lane), and writes x, y and the status once;
- the iteration kernel (`iterate`: bounded LPs, and larger ones) runs the
  Mehrotra iterations only, the scaling and the polish staying the batched
  IPM's (`IPM.start_lane`, `IPM.finish_lane`).

The method is the IPM's, step for step (`IPM._step`, `IPM.stopping`): the
same predictor-corrector, regularisation, step fraction and stopping tests.
The layout is the kernel's own: each LP's columns A[:, j] are rows of a
(block, rows) tile, the lanes of a block along its first axis, so that the
n x n algebra (`dense.cholesky_entries`, `dense.jacobi_sweep_entries`) is
elementwise on (block, 1) vectors. Rows are padded to a power of two
(Triton's tiles are), the padding rows masked: slack 1, multiplier 0, never
updated, never counted.

On a GPU the kernels are lowered by Pallas's Triton backend; elsewhere they
run in Pallas's interpret mode (the same kernel as JAX operations), which is
how the CPU test suite checks them against HiGHS.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp

import numpy as np

from jaxgrasp.core import dense
from jaxgrasp.core.types import LP, is_free
from jaxgrasp.runtime import lanes
from .ipm import IPM, IPMLane
from .polish import polish
from .scaling import safe_inv_sqrt as _safe_inv_sqrt
from .solution import LPSolution, LPStatus

# Per-lane scalars of the iterate, packed as the columns of one (lanes, 8) array.
_SCALARS = ("iterations", "status", "done", "primal_residual", "dual_residual", "gap",
            "a_max", "cap")


def next_power_of_two(k: int) -> int:
    return 1 << max(0, int(k) - 1).bit_length()


def kernel_shape(m: int, n: int) -> tuple[int, int]:
    """(rows, columns) of the kernel's tiles for an m x n LP: each a power of two."""
    return next_power_of_two(m), next_power_of_two(n)


def _column(tile, j):
    """Entry j of each lane of a (lanes, k) tile, as (lanes, 1) (a masked sum:
    Triton has no slicing of register tiles)."""
    iota = jax.lax.broadcasted_iota(jnp.int32, tile.shape, 1)
    return jnp.sum(jnp.where(iota == j, tile, 0.0), axis=1, keepdims=True)


def _tile(entries, width):
    """The (lanes, width) tile whose first len(entries) columns are the (lanes, 1) entries."""
    iota = jax.lax.broadcasted_iota(jnp.int32, (entries[0].shape[0], width), 1)
    out = jnp.zeros((entries[0].shape[0], width), entries[0].dtype)
    for j, e in enumerate(entries):
        out = out + jnp.where(iota == j, e, 0.0)
    return out


class _Block:
    """The tiles of one block of LPs and the IPM's algebra on them: A as n
    column tiles (block, rows), b (block, rows), c as n (block, 1) entries,
    the padding rows masked (`live`). Shared by the iteration kernel and the
    whole-solve kernel."""

    def __init__(self, cfg: IPM, m: int, n: int, A, b, c):
        self.cfg, self.m, self.n, self.A, self.b, self.c = cfg, m, n, A, b, c
        self.dtype = b.dtype
        self.tiny = jnp.finfo(self.dtype).tiny
        self.live = jax.lax.broadcasted_iota(jnp.int32, b.shape, 1) < m

    def rsum(self, v):
        return jnp.sum(jnp.where(self.live, v, 0.0), axis=1, keepdims=True)

    def rmax(self, v):
        return jnp.max(jnp.where(self.live, v, -jnp.inf), axis=1, keepdims=True)

    def rmin(self, v):
        return jnp.min(jnp.where(self.live, v, jnp.inf), axis=1, keepdims=True)

    def matvec(self, x, A=None):
        A = self.A if A is None else A
        return sum((A[j] * x[j] for j in range(1, self.n)), A[0] * x[0])

    def rmatvec(self, v, A=None):
        A = self.A if A is None else A
        return [self.rsum(A[j] * v) for j in range(self.n)]

    def max_step(self, v, dv):
        ratio = jnp.where(self.live & (dv < 0), -v / jnp.where(dv < 0, dv, -1.0), jnp.inf)
        return jnp.minimum(1.0, jnp.min(ratio, axis=1, keepdims=True))

    def step(self, x, s, y, Ax, ATy):
        """One Mehrotra predictor-corrector step (`IPM._step`)."""
        cfg, A, n, m, live, tiny = self.cfg, self.A, self.n, self.m, self.live, self.tiny
        rsum, c = self.rsum, self.c
        d = jnp.where(live, y / s, 0.0)
        M = [[rsum(A[i] * d * A[j]) for j in range(i + 1)] for i in range(n)]
        trace = sum((M[i][i] for i in range(1, n)), M[0][0])
        shift = cfg.regularization * trace / n + tiny
        L = dense.cholesky_entries([[M[i][j] + (shift if i == j else 0.0) for j in range(i + 1)]
                                    for i in range(n)], tiny)
        rp = jnp.where(live, Ax + s - self.b, 0.0)
        rd = [c[j] + ATy[j] for j in range(n)]
        mu = rsum(s * y) / m

        def newton(rc):
            w = (rc + y * rp) / s
            rhs = [-rd[j] - r for j, r in enumerate(self.rmatvec(w))]
            dx = dense.cho_solve_entries(L, rhs)
            ds = jnp.where(live, -rp - self.matvec(dx), 0.0)
            dy = jnp.where(live, (rc - y * ds) / s, 0.0)
            return dx, ds, dy

        dx, ds, dy = newton(-s * y)  # predictor (affine scaling)
        a_p, a_d = self.max_step(s, ds), self.max_step(y, dy)
        mu_aff = rsum((s + a_p * ds) * (y + a_d * dy)) / m
        sigma = (mu_aff / mu) ** 3
        dx, ds, dy = newton(-s * y + sigma * mu - ds * dy)  # corrector
        a_p = cfg.step_fraction * self.max_step(s, ds)
        a_d = cfg.step_fraction * self.max_step(y, dy)
        x = [x[j] + a_p * dx[j] for j in range(n)]
        s = jnp.where(live, jnp.maximum(s + a_p * ds, tiny), 1.0)
        y = jnp.where(live, jnp.maximum(y + a_d * dy, tiny), 0.0)
        return x, s, y

    def evaluate(self, x, s, y, a_max):
        """(A x, A^T y, status, done, primal, dual, gap) at a point (`IPM._evaluate`)."""
        b, c, n, rsum = self.b, self.c, self.n, self.rsum
        zero = jnp.zeros_like(c[0])
        Ax, ATy = self.matvec(x), self.rmatvec(y)
        primal = jnp.sqrt(rsum(jnp.maximum(Ax - b, 0.0) ** 2))
        dual = jnp.sqrt(sum(((c[j] + ATy[j]) ** 2 for j in range(n)), zero))
        pobj = sum((c[j] * x[j] for j in range(n)), zero)
        dobj = -rsum(b * y)
        status, done = self.cfg.stopping(
            self.dtype, primal=primal, dual=dual, pobj=pobj, dobj=dobj,
            b_norm=jnp.sqrt(rsum(b * b)), c_norm=jnp.sqrt(sum((cj * cj for cj in c), zero)),
            y_max=self.rmax(y), aty_max=_max_abs(ATy), x_max=_max_abs(x), ax_max=self.rmax(Ax),
            a_max=a_max, b_max=self.rmax(jnp.abs(b)), c_max=_max_abs(c), mean_sy=rsum(s * y) / self.m)
        return Ax, ATy, status, done, primal, dual, jnp.abs(pobj - dobj)

    def iterate(self, carry, a_max, cap):
        """Iterate every lane until it is done or at cap (the block's while
        loop runs until its slowest lane stops; finished lanes keep their
        point). carry: (x, s, y, Ax, ATy, iterations, status, done, primal,
        dual, gap)."""
        dtype = self.dtype

        def running(carry):
            it, done = carry[5], carry[7]
            return (done == 0) & (it < cap)

        def cond(carry):
            return jnp.max(jnp.where(running(carry), 1, 0)) > 0

        def body(carry):
            x, s, y, Ax, ATy = carry[:5]
            x1, s1, y1 = self.step(x, s, y, Ax, ATy)
            Ax1, ATy1, status1, done1, primal1, dual1, gap1 = self.evaluate(x1, s1, y1, a_max)
            new = (x1, s1, y1, Ax1, ATy1, carry[5] + 1, status1.astype(dtype),
                   done1.astype(dtype), primal1, dual1, gap1)
            keep = running(carry)
            return jax.tree_util.tree_map(lambda nw, old: jnp.where(keep, nw, old), new, carry)

        return jax.lax.while_loop(cond, body, carry)


def _iterate_kernel(cfg: IPM, m: int, n: int, *refs):
    """Kernel body: iterate the lanes of one block until each is done or at its cap.

    refs: n column tiles A[:, j] (block, rows), b (block, rows), c (block, cols),
    then the iterate x (block, cols), s, y, Ax (block, rows), ATy (block, cols),
    scalars (block, 8); then the same six outputs.
    """
    cols, (b_ref, c_ref, x_ref, s_ref, y_ref, ax_ref, aty_ref, sc_ref), outs = (
        refs[:n], refs[n:n + 8], refs[n + 8:])
    c_tile = c_ref[...]
    ops = _Block(cfg, m, n, [r[...] for r in cols], b_ref[...],
                 [_column(c_tile, j) for j in range(n)])
    sc = sc_ref[...]
    it, status, done, primal, dual, gap, a_max, cap = [_column(sc, k) for k in range(len(_SCALARS))]
    x_tile, aty_tile = x_ref[...], aty_ref[...]
    carry = ([_column(x_tile, j) for j in range(n)], s_ref[...], y_ref[...], ax_ref[...],
             [_column(aty_tile, j) for j in range(n)], it, status, done, primal, dual, gap)
    x, s, y, Ax, ATy, it, status, done, primal, dual, gap = ops.iterate(carry, a_max, cap)
    x_out, s_out, y_out, ax_out, aty_out, sc_out = outs
    x_out[...] = _tile(x, x_tile.shape[1])
    s_out[...] = s
    y_out[...] = y
    ax_out[...] = Ax
    aty_out[...] = _tile(ATy, aty_tile.shape[1])
    sc_out[...] = _tile([it, status, done, primal, dual, gap, a_max, cap], sc.shape[1])


def _scale(raw: _Block, ruiz_iters: int):
    """(row scale (block, rows), column scales [(block, 1)] * n) of the Ruiz
    equilibrations and the Pock-Chambolle step (`scaling.prepare`, its power
    iteration left out: the IPM takes no step size)."""
    A, n = raw.A, raw.n
    row = jnp.ones_like(raw.b)
    col = [jnp.ones_like(raw.c[0]) for _ in range(n)]

    def ruiz(_, scales):
        row, col = scales
        As = [jnp.abs(A[j]) * row * col[j] for j in range(n)]
        row_max = functools.reduce(jnp.maximum, As)
        return (row * _safe_inv_sqrt(row_max),
                [col[j] * _safe_inv_sqrt(jnp.max(As[j], axis=1, keepdims=True)) for j in range(n)])

    row, col = jax.lax.fori_loop(0, ruiz_iters, ruiz, (row, col))
    As = [jnp.abs(A[j]) * row * col[j] for j in range(n)]
    row_sum = functools.reduce(jnp.add, As)
    col = [col[j] * _safe_inv_sqrt(raw.rsum(As[j])) for j in range(n)]
    return row * _safe_inv_sqrt(row_sum), col


def _start(ops: _Block):
    """The IPM's starting point (`IPM.init`): x = 0, slacks shifted positive,
    then balanced; padding rows s 1, y 0."""
    live, b, m = ops.live, ops.b, ops.m
    s = b + jnp.maximum(-1.5 * ops.rmin(b), 0.0)
    y = jnp.where(live, 1.0, 0.0).astype(ops.dtype)
    s = s + 0.5 * ops.rsum(s * y) / m + 1e-2
    y = y + 0.5 * ops.rsum(s * y) / ops.rsum(s)
    x = [jnp.zeros_like(ops.c[0]) for _ in range(ops.n)]
    return x, jnp.where(live, s, 1.0), jnp.where(live, y, 0.0)


def _gram_pinv_apply(ops: _Block, M, rcond, jacobi: bool):
    """v -> (M^T M)^+ v for lists of n (block, 1) entries. jacobi: by Jacobi's
    eigendecomposition, eigenvalues below rcond^2 max cut, as the batched
    polish (`polish._gram_pinv`; n <= dense.JACOBI_MAX); else by a Cholesky
    factor of the Gram matrix with the IPM's relative shift: about 30 times
    fewer operations, the same where the active rows determine x (the
    polished point is verified either way)."""
    n, rsum = ops.n, ops.rsum
    G = [[rsum(M[i] * M[j]) for j in range(i + 1)] for i in range(n)]
    if not jacobi:
        trace = sum((G[i][i] for i in range(1, n)), G[0][0])
        shift = ops.cfg.regularization * trace / n + ops.tiny
        L = dense.cholesky_entries([[G[i][j] + (shift if i == j else 0.0) for j in range(i + 1)]
                                    for i in range(n)], ops.tiny)
        return lambda v: dense.cho_solve_entries(L, v)
    S = [[G[max(i, j)][min(i, j)] for j in range(n)] for i in range(n)]
    one, zero = jnp.ones_like(G[0][0]), jnp.zeros_like(G[0][0])
    V = [[one if i == j else zero for j in range(n)] for i in range(n)]
    # The sweeps looped, one traced (a smaller kernel to compile).
    S, V = jax.lax.fori_loop(0, dense.jacobi_sweeps(n),
                             lambda _, SV: dense.jacobi_sweep_entries(*SV), (S, V))
    w = [S[k][k] for k in range(n)]
    top = functools.reduce(jnp.maximum, w)
    keep = [wk > (rcond ** 2) * top for wk in w]
    w_inv = [jnp.where(kk, 1.0 / jnp.where(kk, wk, 1.0), 0.0) for kk, wk in zip(keep, w)]

    def apply(v):
        t = [w_inv[k] * sum((V[j][k] * v[j] for j in range(1, n)), V[0][k] * v[0])
             for k in range(n)]
        return [sum((V[i][k] * t[k] for k in range(1, n)), V[i][0] * t[0]) for i in range(n)]

    return apply


def _polish(raw: _Block, x, y, tol, ratio, jacobi: bool):
    """One active-set polish attempt (`polish.polish_once`, x free: no bound
    rows) on the unscaled LP of the block: (x_p, y_p, accepted); ratio: the
    active-set threshold (a (block, 1) entry or a number); jacobi: the
    pseudo-inverse's method (`_gram_pinv_apply`)."""
    A, b, c, n, live = raw.A, raw.b, raw.c, raw.n, raw.live
    row_norm = jnp.sqrt(functools.reduce(jnp.add, [A[j] * A[j] for j in range(n)]))
    safe_norm = jnp.where(row_norm > 0, row_norm, 1.0)
    slack = (b - raw.matvec(x)) / safe_norm
    active = live & (row_norm > 0) & (y * safe_norm > ratio * slack)
    M = [jnp.where(active, A[j], 0.0) for j in range(n)]
    rcond = 1e-7 if raw.dtype == jnp.float64 else 1e-3
    pinv = _gram_pinv_apply(raw, M, rcond, jacobi)
    residual = jnp.where(active, raw.matvec(x, M) - b, 0.0)
    dx = pinv(raw.rmatvec(residual, M))
    x_p = [x[j] - dx[j] for j in range(n)]
    y_s = jnp.where(active, y, 0.0)
    t = pinv([c[j] + r for j, r in enumerate(raw.rmatvec(y_s, M))])
    y_p = y_s - raw.matvec(t, M)
    scale_b = 1.0 + raw.rmax(jnp.abs(b))
    scale_c = 1.0 + _max_abs(c)
    primal_ok = raw.rmax(raw.matvec(x_p) - b) <= tol * scale_b
    dual_ok = raw.rmin(y_p) >= -tol * (1.0 + raw.rmax(jnp.abs(y_p)))
    y_p = jnp.where(live, jnp.maximum(y_p, 0.0), 0.0)
    stationary = _max_abs([c[j] + r for j, r in enumerate(raw.rmatvec(y_p))]) <= tol * scale_c
    zero = jnp.zeros_like(c[0])
    pobj = sum((c[j] * x_p[j] for j in range(n)), zero)
    gap_ok = jnp.abs(pobj + raw.rsum(b * y_p)) <= tol * (1.0 + jnp.abs(pobj))
    finite = functools.reduce(jnp.logical_and, [jnp.isfinite(xj) for xj in x_p])
    return x_p, y_p, primal_ok & dual_ok & stationary & gap_ok & finite


def _polish_attempts(raw: _Block, x, y, eligible, tol, ratios):
    """The polish of the block's eligible lanes (optimal or unconverged,
    finite, active): each ratio by the Cholesky solve, then (n <=
    dense.JACOBI_MAX) each ratio by Jacobi's pseudo-inverse, the batched
    polish's; every attempt but the first only where a lane of the block is
    still unpolished (a branch: the block skips it otherwise), and the first
    accepted point kept. Returns (x, y, polished)."""
    x_p, y_p, ok = _polish(raw, x, y, tol, ratios[0], jacobi=False)
    ok = ok & eligible
    best = ([jnp.where(ok, a, b) for a, b in zip(x_p, x)], jnp.where(ok, y_p, y), ok)

    def attempts(first, jacobi, best):
        def body(k, best):
            def attempt(best):
                xb, yb, okb = best
                ratio = sum(((k == i).astype(raw.dtype) * r for i, r in enumerate(ratios)),
                            jnp.zeros((), raw.dtype))  # ratios[k] (no scalar select in Triton)
                xp, yp, okp = _polish(raw, x, y, tol, ratio, jacobi)
                take = okp & eligible & ~okb
                return ([jnp.where(take, a, b) for a, b in zip(xp, xb)],
                        jnp.where(take, yp, yb), okb | take)

            needed = jnp.max(jnp.where(eligible & ~best[2], 1, 0)) > 0
            return jax.lax.cond(needed, attempt, lambda best: best, best)

        return jax.lax.fori_loop(first, len(ratios), body, best)

    best = attempts(1, False, best)
    if raw.n <= dense.JACOBI_MAX:
        best = attempts(0, True, best)
    return best


# Per-lane results of the whole-solve kernel, the columns of one (lanes, 8) array.
_RESULTS = ("iterations", "status", "primal_residual", "dual_residual", "gap", "polished",
            "objective", "finite")


def _solve_kernel(cfg: IPM, m: int, n: int, *refs):
    """Kernel body: the whole solve of one block of free LPs (min c.x, A x <= b):
    scale, start, iterate, unscale, polish (the first active-set ratio), each
    LP read once and its answer written once (`solve`).

    refs: n column tiles A[:, j] (block, rows), b (block, rows), c (block,
    cols), active (block, 8: column 0); outputs x (block, cols), y (block,
    rows), results (block, 8: `_RESULTS`).
    """
    cols, b_ref, c_ref, act_ref, x_out, y_out, res_out = (
        refs[:n], refs[n], refs[n + 1], refs[n + 2], refs[n + 3], refs[n + 4], refs[n + 5])
    c_tile = c_ref[...]
    raw = _Block(cfg, m, n, [r[...] for r in cols], b_ref[...],
                 [_column(c_tile, j) for j in range(n)])
    dtype = raw.dtype
    active = _column(act_ref[...], 0) > 0
    row, col = _scale(raw, cfg.ruiz_iters)
    ops = _Block(cfg, m, n, [raw.A[j] * row * col[j] for j in range(n)], raw.b * row,
                 [raw.c[j] * col[j] for j in range(n)])
    a_max = _max_abs([jnp.max(jnp.abs(Aj), axis=1, keepdims=True) for Aj in ops.A])
    finite = functools.reduce(jnp.logical_and, [
        jnp.min(jnp.where(jnp.isfinite(t), 1.0, 0.0), axis=1, keepdims=True) > 0
        for t in [*ops.A, ops.b, *ops.c]])
    x, s, y = _start(ops)
    Ax, ATy, status, done, primal, dual, gap = ops.evaluate(x, s, y, a_max)
    done = done | ~finite | ~active
    zero = jnp.zeros_like(a_max)
    carry = (x, s, y, Ax, ATy, zero, status.astype(dtype), done.astype(dtype), primal, dual, gap)
    x, s, y, Ax, ATy, it, status, done, primal, dual, gap = ops.iterate(carry, a_max,
                                                                        cfg.max_iters)
    x = [x[j] * col[j] for j in range(n)]
    y = jnp.where(raw.live, y * row, 0.0)
    polished = jnp.zeros_like(active)
    if cfg.polish:
        eligible = (status == int(LPStatus.OPTIMAL)) | (status == int(LPStatus.NOT_CONVERGED))
        x, y, polished = _polish_attempts(raw, x, y, eligible & finite & active,
                                          cfg.tolerances(dtype)[3], cfg.polish_ratios)
        status = jnp.where(polished, int(LPStatus.OPTIMAL), status)
    status = jnp.where(finite, status, int(LPStatus.NOT_CONVERGED))
    x = [jnp.where(finite, xj, jnp.nan) for xj in x]
    y = jnp.where(finite, y, jnp.nan)
    status = jnp.where(active, status, int(LPStatus.SKIPPED))
    objective = sum((raw.c[j] * x[j] for j in range(n)), zero)
    x_out[...] = _tile(x, c_tile.shape[1])
    y_out[...] = y
    res_out[...] = _tile([it, status.astype(dtype), primal, dual, gap, polished.astype(dtype),
                          objective, finite.astype(dtype)], len(_RESULTS))


def _launch_blocks(kernel, inputs, widths, out_widths, *, block, num_warps, interpret, name):
    """One pallas_call of `kernel` over the blocks of `block` lanes: inputs
    (padded, widths[i]) arrays, outputs of out_widths, the dtype of the first
    input; Triton's compiler parameters on a GPU."""
    from jax.experimental import pallas as pl

    padded, dtype = inputs[0].shape[0], inputs[0].dtype
    tile = lambda k: pl.BlockSpec((block, k), lambda i: (i, 0))  # noqa: E731
    params = {}
    if not interpret:
        from jax.experimental.pallas import triton as pl_triton
        params["compiler_params"] = pl_triton.CompilerParams(num_warps=num_warps, num_stages=1)
    return pl.pallas_call(
        kernel, grid=(padded // block,), in_specs=[tile(w) for w in widths],
        out_specs=[tile(w) for w in out_widths],
        out_shape=[jax.ShapeDtypeStruct((padded, w), dtype) for w in out_widths],
        interpret=interpret, name=name, **params)(*inputs)


@functools.partial(jax.jit, static_argnames=("cfg", "block", "num_warps", "interpret"))
def solve_whole(cfg: IPM, lp: LP, active, *, block: int, num_warps: int, interpret: bool):
    """The whole solve of a batch of free LPs in the kernel (`_solve_kernel`):
    (LPSolution, retry), retry marking the lanes left unpolished that a
    polish might still finish (optimal or unconverged, finite, active);
    `FusedIPM.solve` gives them the batched polish where the kernel had no
    pseudo-inverse (n > dense.JACOBI_MAX)."""
    dtype = jnp.dtype(cfg.dtype) if cfg.dtype else jnp.result_type(lp.A)
    A, b, c = (jnp.asarray(a, dtype) for a in (lp.A, lp.b, lp.c))
    lanes_count, m, n = A.shape
    rows, width = kernel_shape(m, n)
    padded = -(-lanes_count // block) * block

    def pad(a, width_to):  # (B, k) -> (padded, width_to)
        return jnp.pad(a, ((0, padded - a.shape[0]), (0, width_to - a.shape[1])))

    flags = pad(jnp.asarray(active, dtype)[:, None], len(_RESULTS))  # padding lanes inactive
    inputs = [pad(A[:, :, j], rows) for j in range(n)] + [pad(b, rows), pad(c, width), flags]
    x, y, res = _launch_blocks(
        functools.partial(_solve_kernel, cfg, m, n), inputs,
        [rows] * n + [rows, width, len(_RESULTS)], [width, rows, len(_RESULTS)],
        block=block, num_warps=num_warps, interpret=interpret, name="fused_ipm_solve")
    k = lambda name: res[:lanes_count, _RESULTS.index(name)]  # noqa: E731
    status = k("status").astype(jnp.int32)
    polished = k("polished") > 0
    solution = LPSolution(
        x=x[:lanes_count, :n], y=y[:lanes_count, :m], objective=k("objective"), status=status,
        iterations=k("iterations").astype(jnp.int32), primal_residual=k("primal_residual"),
        dual_residual=k("dual_residual"), gap=k("gap"), polished=polished)
    retry = (~polished & (k("finite") > 0) & jnp.asarray(active, bool)
             & ((status == int(LPStatus.OPTIMAL)) | (status == int(LPStatus.NOT_CONVERGED))))
    return solution, retry


@functools.partial(jax.jit, static_argnames=("cfg", "ratios"))
def _polish_lanes(cfg: IPM, lp: LP, solution: LPSolution, ratios) -> LPSolution:
    """The batched polish with `ratios` on lanes the kernel's polish left."""
    tol = cfg.tolerances(lp.A.dtype)[3]
    xp, yp, ok = jax.vmap(lambda one, x, y: polish(one, x, y, None, None, tol, ratios,
                                                   fused=cfg.fused))(lp, solution.x, solution.y)
    x = jnp.where(ok[:, None], xp, solution.x)
    return solution.replace(
        x=x, y=jnp.where(ok[:, None], yp, solution.y),
        objective=jnp.sum(lp.c * x, axis=1),
        status=jnp.where(ok, int(LPStatus.OPTIMAL), solution.status),
        polished=ok)


def _max_abs(entries):
    out = jnp.abs(entries[0])
    for e in entries[1:]:
        out = jnp.maximum(out, jnp.abs(e))
    return out



# Largest tiles the kernel takes: beyond them the LP's columns do not fit a
# block's registers and cache, and `FusedIPM` runs the batched IPM's rounds.
MAX_ROWS = 1024
MAX_COLUMNS = 8


# Largest tiles the whole-solve kernel takes (`FusedIPM.whole`): it holds the
# unscaled columns beside the scaled ones, and it was measured on a GPU for
# tiles of 64 rows (FPC LPs of three and four contacts); larger LPs (the soft
# finger's 579 rows) run the iteration kernel.
WHOLE_MAX_ROWS = 64


def fits(m: int, n: int) -> bool:
    """Whether an m x n LP (with its bound rows) runs in the kernel."""
    rows, cols = kernel_shape(m, n)
    return rows <= MAX_ROWS and cols <= MAX_COLUMNS


def default_block(rows: int, interpret: bool) -> int:
    """LPs per block: on a GPU about 256 tile entries per block (a power of
    two: 4 LPs of 64 rows; 1 above 256 rows), which keeps a block's tiles in
    the registers of its warps (H100, 51 x 4 and 60 x 7 LPs, bench_pipeline:
    blocks of 4 ran 7x faster than of 32); interpreted, 256 lanes (fewer grid
    steps)."""
    if interpret:
        return 256
    return int(min(64, max(1, 256 // rows)))


@functools.partial(jax.jit, static_argnames=("cfg", "block", "num_warps", "interpret"))
def iterate(cfg: IPM, lane: IPMLane, cap, *, block: int, num_warps: int,
            interpret: bool) -> IPMLane:
    """`IPM.iterate_lane` of every lane of a batch, in the fused kernel.

    lane: a batch of started lanes (`IPM.start_lane`, vmapped); cap: iterations
    at most (a traced integer). Returns the lanes with their iterates advanced
    until each is done or at cap, as the vmapped loop leaves them.
    """
    ext, st = lane.ext, lane.state
    lanes_count, m, n = ext.A.shape
    rows, width = kernel_shape(m, n)
    padded = -(-lanes_count // block) * block
    dtype = ext.A.dtype

    def pad(a, width_to, fill=0.0):  # (B, k) -> (padded, width_to)
        a = jnp.asarray(a, dtype)
        return jnp.pad(a, ((0, padded - a.shape[0]), (0, width_to - a.shape[1])),
                       constant_values=fill)

    columns = [pad(ext.A[:, :, j], rows) for j in range(n)]
    cap = jnp.broadcast_to(jnp.asarray(cap, dtype), (lanes_count,))
    scalars = jnp.stack([st.iterations.astype(dtype), st.status.astype(dtype),
                         st.done.astype(dtype), st.primal_residual, st.dual_residual, st.gap,
                         lane.a_max.astype(dtype), cap], axis=1)
    # Padding lanes start done (they never iterate); padding rows: s 1, y 0.
    scalars = jnp.pad(scalars, ((0, padded - lanes_count), (0, 0)))
    scalars = scalars.at[lanes_count:, _SCALARS.index("done")].set(1.0)
    inputs = columns + [pad(ext.b, rows), pad(ext.c, width), pad(st.x, width),
                        pad(st.s, rows, 1.0), pad(st.y, rows), pad(st.Ax, rows),
                        pad(st.ATy, width), scalars]
    x, s, y, Ax, ATy, sc = _launch_blocks(
        functools.partial(_iterate_kernel, cfg, m, n), inputs,
        [rows] * n + [rows, width, width, rows, rows, rows, width, len(_SCALARS)],
        [width, rows, rows, rows, width, len(_SCALARS)],
        block=block, num_warps=num_warps, interpret=interpret, name="fused_ipm")
    k = lambda name: sc[:lanes_count, _SCALARS.index(name)]  # noqa: E731
    state = st.replace(
        x=x[:lanes_count, :n], s=s[:lanes_count, :m], y=y[:lanes_count, :m],
        Ax=Ax[:lanes_count, :m], ATy=ATy[:lanes_count, :n],
        iterations=k("iterations").astype(st.iterations.dtype),
        status=k("status").astype(st.status.dtype), done=k("done") > 0,
        primal_residual=k("primal_residual"), dual_residual=k("dual_residual"), gap=k("gap"))
    return lane.replace(state=state)


@dataclasses.dataclass(frozen=True)
class FusedIPM(IPM):
    """The batched IPM (`IPM`, its options the same but two) in a fused kernel
    (module docstring): one launch for the whole solve, each block of `block`
    LPs iterating until its slowest LP is done, so that no rounds or
    compaction are needed (`round_iters` is unused) and the kernel's n x n
    algebra is always unrolled (`fused=False` applies to the batched polish
    only).

    whole: for free LPs (no bounds: the grasp LP (29)) the kernel runs the
    whole solve, scaling, start, iterations, unscaling and the first polish
    attempt, each LP read once and its answer written once (`solve_whole`);
    the lanes whose polish it did not accept are polished with the other
    ratios by the batched polish. With bounds, or whole=False, the kernel
    runs the iterations only, the scaling and the polish staying XLA
    programs around it (`iterate`). LPs too large for the kernel (`fits`)
    run the IPM's rounds. block: LPs per block (default `default_block`);
    num_warps: Triton's warps per block; interpret: None (default) runs the
    kernel interpreted on every backend but the GPU."""

    block: int | None = None
    num_warps: int = 4
    interpret: bool | None = None
    whole: bool = True
    name: str = "fused-ipm"

    def _launch(self, m: int, n: int, batch: int) -> tuple[int, bool]:
        """(block, interpret) for a batch of m x n LPs."""
        interpret = (jax.default_backend() != "gpu") if self.interpret is None else self.interpret
        rows, _ = kernel_shape(m, n)
        block = self.block or default_block(rows, interpret)
        if interpret:
            block = min(block, next_power_of_two(batch))
        return block, interpret

    def solve(self, lp: LP, mask=None, x0=None, y0=None, lower=None, upper=None) -> LPSolution:
        """As `IPM.solve` (mask: lanes to solve; x0, y0 ignored; lower, upper:
        bounds on x), free LPs that fit in one kernel launch (`whole`)."""
        m, n = np.shape(lp.A)[-2:]
        if not (self.whole and is_free(lower, upper) and fits(m, n)
                and kernel_shape(m, n)[0] <= WHOLE_MAX_ROWS):
            return super().solve(lp, mask=mask, x0=x0, y0=y0, lower=lower, upper=upper)
        single = np.ndim(lp.c) == 1
        lp = jax.tree_util.tree_map(jnp.asarray, lp)
        if single:
            lp = jax.tree_util.tree_map(lambda a: a[None], lp)
        batch = lp.c.shape[0]
        mask = np.ones(batch, bool) if mask is None else np.asarray(mask, bool).reshape(batch)
        block, interpret = self._launch(m, n, batch)
        out, retry = solve_whole(self, lp, jnp.asarray(mask), block=block,
                                 num_warps=self.num_warps, interpret=interpret)
        # For n <= JACOBI_MAX the kernel tried every attempt of the batched
        # polish; above, the Cholesky solve only, so the lanes it left get
        # the batched polish's pseudo-inverse (a host round trip).
        if self.polish and n > dense.JACOBI_MAX and (retry := np.asarray(retry)).any():
            picked, padded = lanes.pick(retry)
            sub_lp, sub = lanes.take((lp, out), padded)
            out = lanes.put(out, _polish_lanes(self, sub_lp.replace(
                c=sub_lp.c.astype(sub.x.dtype), A=sub_lp.A.astype(sub.x.dtype),
                b=sub_lp.b.astype(sub.x.dtype)), sub, self.polish_ratios), picked)
        if single:
            out = jax.tree_util.tree_map(lambda a: a[0], out)
        return out

    def _iterate(self, lane: IPMLane) -> IPMLane:
        m, n = lane.ext.A.shape[-2:]
        if not fits(m, n):
            return super()._iterate(lane)
        block, interpret = self._launch(m, n, lane.ext.A.shape[0])
        return iterate(self, lane, jnp.asarray(self.max_iters, jnp.int32), block=block,
                       num_warps=self.num_warps, interpret=interpret)
