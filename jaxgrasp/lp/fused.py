"""The IPM's iterations in one fused kernel per block of LPs (Pallas).

The batched IPM (`ipm.py`) is a vmapped while loop: every iteration is a
sequence of XLA kernels, each of which reads its operands (A among them) from
memory and writes its result back, so that a grasp LP of 51 x 4 is read and
written dozens of times per iteration. Here one kernel runs the whole loop
for a block of `block` LPs: A, b, c and the iterate are read from memory
once, the Mehrotra iterations run on them in registers (or the cache), and
the iterate is written once, when the slowest LP of the block is done.

The method is the IPM's, step for step (`IPM._step`, `IPM.stopping`): the
same predictor-corrector, regularisation, step fraction and stopping tests;
the starting point, the Ruiz scaling and the polish stay the batched IPM's
(`IPM.start_lane`, `IPM.finish_lane`), run by XLA around the kernel. The
layout is the kernel's own: each LP's columns A[:, j] are rows of a
(block, rows) tile, the lanes of a block along its first axis, so that the
n x n algebra (`dense.cholesky_entries`) is elementwise on (block, 1)
vectors. Rows are padded to a power of two (Triton's tiles are), the padding
rows masked: slack 1, multiplier 0, never updated, never counted.

On a GPU the kernel is lowered by Pallas's Triton backend; elsewhere it runs
in Pallas's interpret mode (the same kernel as JAX operations), which is how
the CPU test suite checks it against HiGHS.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp

from jaxgrasp.core import dense
from .ipm import IPM, IPMLane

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


def _iterate_kernel(cfg: IPM, m: int, n: int, *refs):
    """Kernel body: iterate the lanes of one block until each is done or at its cap.

    refs: n column tiles A[:, j] (block, rows), b (block, rows), c (block, cols),
    then the iterate x (block, cols), s, y, Ax (block, rows), ATy (block, cols),
    scalars (block, 8); then the same six outputs.
    """
    cols, (b_ref, c_ref, x_ref, s_ref, y_ref, ax_ref, aty_ref, sc_ref), outs = (
        refs[:n], refs[n:n + 8], refs[n + 8:])
    A = [r[...] for r in cols]
    b, c_tile = b_ref[...], c_ref[...]
    dtype = b.dtype
    tiny = jnp.finfo(dtype).tiny
    live = jax.lax.broadcasted_iota(jnp.int32, b.shape, 1) < m
    c = [_column(c_tile, j) for j in range(n)]

    def rsum(v):
        return jnp.sum(jnp.where(live, v, 0.0), axis=1, keepdims=True)

    def rmax(v):
        return jnp.max(jnp.where(live, v, -jnp.inf), axis=1, keepdims=True)

    def matvec(x):
        return sum((A[j] * x[j] for j in range(1, n)), A[0] * x[0])

    def rmatvec(v):
        return [rsum(A[j] * v) for j in range(n)]

    def max_step(v, dv):
        ratio = jnp.where(live & (dv < 0), -v / jnp.where(dv < 0, dv, -1.0), jnp.inf)
        return jnp.minimum(1.0, jnp.min(ratio, axis=1, keepdims=True))

    def step(x, s, y, Ax, ATy):
        d = jnp.where(live, y / s, 0.0)
        M = [[rsum(A[i] * d * A[j]) for j in range(i + 1)] for i in range(n)]
        trace = sum((M[i][i] for i in range(1, n)), M[0][0])
        shift = cfg.regularization * trace / n + tiny
        L = dense.cholesky_entries([[M[i][j] + (shift if i == j else 0.0) for j in range(i + 1)]
                       for i in range(n)], tiny)
        rp = jnp.where(live, Ax + s - b, 0.0)
        rd = [c[j] + ATy[j] for j in range(n)]
        mu = rsum(s * y) / m

        def newton(rc):
            w = (rc + y * rp) / s
            rhs = [-rd[j] - r for j, r in enumerate(rmatvec(w))]
            dx = dense.cho_solve_entries(L, rhs)
            ds = jnp.where(live, -rp - matvec(dx), 0.0)
            dy = jnp.where(live, (rc - y * ds) / s, 0.0)
            return dx, ds, dy

        dx, ds, dy = newton(-s * y)  # predictor (affine scaling)
        a_p, a_d = max_step(s, ds), max_step(y, dy)
        mu_aff = rsum((s + a_p * ds) * (y + a_d * dy)) / m
        sigma = (mu_aff / mu) ** 3
        dx, ds, dy = newton(-s * y + sigma * mu - ds * dy)  # corrector
        a_p = cfg.step_fraction * max_step(s, ds)
        a_d = cfg.step_fraction * max_step(y, dy)
        x = [x[j] + a_p * dx[j] for j in range(n)]
        s = jnp.where(live, jnp.maximum(s + a_p * ds, tiny), 1.0)
        y = jnp.where(live, jnp.maximum(y + a_d * dy, tiny), 0.0)
        return x, s, y

    def evaluate(x, s, y, a_max):
        Ax, ATy = matvec(x), rmatvec(y)
        primal = jnp.sqrt(rsum(jnp.maximum(Ax - b, 0.0) ** 2))
        dual = jnp.sqrt(sum(((c[j] + ATy[j]) ** 2 for j in range(n)), jnp.zeros_like(c[0])))
        pobj = sum((c[j] * x[j] for j in range(n)), jnp.zeros_like(c[0]))
        dobj = -rsum(b * y)
        status, done = cfg.stopping(
            dtype, primal=primal, dual=dual, pobj=pobj, dobj=dobj, b_norm=jnp.sqrt(rsum(b * b)),
            c_norm=jnp.sqrt(sum((cj * cj for cj in c), jnp.zeros_like(c[0]))), y_max=rmax(y),
            aty_max=_max_abs(ATy), x_max=_max_abs(x), ax_max=rmax(Ax), a_max=a_max,
            b_max=rmax(jnp.abs(b)), c_max=_max_abs(c), mean_sy=rsum(s * y) / m)
        return Ax, ATy, status, done, primal, dual, jnp.abs(pobj - dobj)

    sc = sc_ref[...]
    scalars = [_column(sc, k) for k in range(len(_SCALARS))]
    it, status, done, primal, dual, gap, a_max, cap = scalars
    x_tile, aty_tile = x_ref[...], aty_ref[...]
    carry = ([_column(x_tile, j) for j in range(n)], s_ref[...], y_ref[...], ax_ref[...],
             [_column(aty_tile, j) for j in range(n)], it, status, done, primal, dual, gap)

    def running(carry):
        it, done = carry[5], carry[7]
        return (done == 0) & (it < cap)

    def cond(carry):
        return jnp.max(jnp.where(running(carry), 1, 0)) > 0

    def body(carry):
        x, s, y, Ax, ATy = carry[:5]
        x1, s1, y1 = step(x, s, y, Ax, ATy)
        Ax1, ATy1, status1, done1, primal1, dual1, gap1 = evaluate(x1, s1, y1, a_max)
        new = (x1, s1, y1, Ax1, ATy1, carry[5] + 1, status1.astype(dtype),
               done1.astype(dtype), primal1, dual1, gap1)
        keep = running(carry)
        return jax.tree_util.tree_map(lambda nw, old: jnp.where(keep, nw, old), new, carry)

    x, s, y, Ax, ATy, it, status, done, primal, dual, gap = jax.lax.while_loop(cond, body, carry)
    x_out, s_out, y_out, ax_out, aty_out, sc_out = outs
    x_out[...] = _tile(x, x_tile.shape[1])
    s_out[...] = s
    y_out[...] = y
    ax_out[...] = Ax
    aty_out[...] = _tile(ATy, aty_tile.shape[1])
    sc_out[...] = _tile([it, status, done, primal, dual, gap, a_max, cap], sc.shape[1])


def _max_abs(entries):
    out = jnp.abs(entries[0])
    for e in entries[1:]:
        out = jnp.maximum(out, jnp.abs(e))
    return out



# Largest tiles the kernel takes: beyond them the LP's columns do not fit a
# block's registers and cache, and `FusedIPM` runs the batched IPM's rounds.
MAX_ROWS = 1024
MAX_COLUMNS = 8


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
    from jax.experimental import pallas as pl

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
    tile = lambda k: pl.BlockSpec((block, k), lambda i: (i, 0))  # noqa: E731
    widths = [rows] * n + [rows, width, width, rows, rows, rows, width, len(_SCALARS)]
    out_widths = [width, rows, rows, rows, width, len(_SCALARS)]
    params = {}
    if not interpret:
        from jax.experimental.pallas import triton as pl_triton
        params["compiler_params"] = pl_triton.CompilerParams(num_warps=num_warps, num_stages=1)
    x, s, y, Ax, ATy, sc = pl.pallas_call(
        functools.partial(_iterate_kernel, cfg, m, n),
        grid=(padded // block,),
        in_specs=[tile(w) for w in widths],
        out_specs=[tile(w) for w in out_widths],
        out_shape=[jax.ShapeDtypeStruct((padded, w), dtype) for w in out_widths],
        interpret=interpret, name="fused_ipm", **params)(*inputs)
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
    """The batched IPM (`IPM`, its options the same but two) whose iterations
    run in the fused kernel (module docstring): one launch for the whole
    solve, each block of `block` LPs iterating until its slowest LP is done,
    so that no rounds or compaction are needed (`round_iters` is unused) and
    the kernel's n x n algebra is always unrolled (`fused=False` applies to
    the start and the polish only). LPs too large for the kernel (`fits`)
    run the IPM's rounds. block: LPs per block (default `default_block`);
    num_warps: Triton's warps per block; interpret: None (default) runs the
    kernel interpreted on every backend but the GPU."""

    block: int | None = None
    num_warps: int = 4
    interpret: bool | None = None
    name: str = "fused-ipm"

    def _iterate(self, lane: IPMLane) -> IPMLane:
        m, n = lane.ext.A.shape[-2:]
        if not fits(m, n):
            return super()._iterate(lane)
        interpret = (jax.default_backend() != "gpu") if self.interpret is None else self.interpret
        rows, _ = kernel_shape(m, n)
        block = self.block or default_block(rows, interpret)
        if interpret:
            block = min(block, next_power_of_two(lane.ext.A.shape[0]))
        return iterate(self, lane, jnp.asarray(self.max_iters, jnp.int32), block=block,
                       num_warps=self.num_warps, interpret=interpret)
