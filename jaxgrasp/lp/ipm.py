"""Batched dense primal-dual interior-point method (Mehrotra predictor-corrector).

For min c.x s.t. A x <= b (bounds l <= x <= u, where given, become rows; a
free LP such as (29) gets none), with slacks
s = b - A x >= 0 and multipliers y >= 0. Each iteration solves the n x n
normal equations A^T (Y/S) A dx = rhs by Cholesky: for grasp LPs n is small
(4 to 20) while m is tens to thousands, so an iteration costs about m n^2
flops and 20-40 iterations reach 1e-10, where PDHG needs thousands of
iterations of 4 m n flops. The end point lies near the analytic centre of the
optimal face (strictly complementary), which is exactly what the active-set
polish (`polish.py`) needs to return the exact vertex and duals.

Termination uses the relative KKT criterion of `pdhg.kkt` with eps_abs,
eps_rel; primal infeasibility is certified by a Farkas test on y / max(y)
(y >= 0, A^T y ~ 0, b.y < 0), dual infeasibility by a ray test on x.
Kernels are for one LP, vmapped; lanes freeze when done, masked and
non-finite lanes never start, and `IPM.solve` runs in rounds of `round_iters`
iterations, after each of which the lanes still running continue in a
smaller (compacted) batch. The n x n algebra is unrolled into
elementwise arithmetic (`dense.py`; `fused=False`: library calls).
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from jaxgrasp.core import dense
from jaxgrasp.core.types import LP, Array, filled_bounds, is_free, pytree_dataclass
from jaxgrasp.runtime import lanes
from .polish import RATIOS, polish
from .scaling import prepare
from .solution import LPSolution, LPStatus


@pytree_dataclass
class IPMState:
    x: Array
    s: Array
    y: Array
    iterations: Array
    status: Array
    done: Array
    primal_residual: Array
    dual_residual: Array
    gap: Array
    Ax: Array  # A x and A^T y at (x, y), from the last evaluation
    ATy: Array


def with_bound_rows(lp: LP, lower, upper):
    """The LP with finite bounds as extra rows (-x <= -l, x <= u); infinite ones are 0 <= 1."""
    n = lp.c.shape[-1]
    eye = jnp.eye(n, dtype=lp.A.dtype)
    has_l, has_u = jnp.isfinite(lower), jnp.isfinite(upper)
    A = jnp.concatenate([lp.A, -eye * has_l[:, None], eye * has_u[:, None]])
    b = jnp.concatenate([lp.b, jnp.where(has_l, -lower, 1.0), jnp.where(has_u, upper, 1.0)])
    return LP(c=lp.c, A=A, b=b)


@dataclasses.dataclass(frozen=True)
class IPM:
    """Mehrotra predictor-corrector IPM, batched; immutable configuration.

    eps_abs, eps_rel: KKT tolerances (of the Ruiz-scaled LP, as PDHG's are of
    the unscaled one); max_iters; round_iters: iterations per round, after
    which the unfinished lanes are compacted and continue (`solve`); step_fraction: fraction to the boundary;
    ruiz_iters: equilibration passes before solving; mu_floor: stop (and
    polish) once the mean complementarity s.y/m falls below it (relative); regularization: relative diagonal added to the normal matrix;
    polish: finish with the active-set polish; polish_ratios: its active-set
    thresholds, tried in order (`polish.polish`; `solve` tries the first on the
    batch and the rest on the lanes it leaves); dtype: "float64"/"float32";
    fused: the n x n algebra unrolled into elementwise arithmetic (`dense`; the
    polish's eigendecomposition too, for n <= `dense.JACOBI_MAX`), else batched
    library calls (cholesky, cho_solve, dot, eigh): the same method, kept for
    the side-by-side benchmark.
    """

    eps_abs: float | None = None  # default 1e-9 (float64), 1e-5 (float32)
    eps_rel: float | None = None
    max_iters: int = 80
    round_iters: int = 12
    mu_floor: float | None = None  # default 1e-13 (float64), 1e-6 (float32)
    step_fraction: float = 0.995
    ruiz_iters: int = 10
    regularization: float = 1e-13
    polish: bool = True
    polish_tol: float | None = None
    polish_ratios: tuple[float, ...] = RATIOS
    dtype: str | None = None
    eps_infeasible: float = 1e-8
    fused: bool = True
    name: str = "ipm"

    def tolerances(self, dtype):
        """(eps_abs, eps_rel, mu_floor, polish_tol) for a dtype, defaults filled in."""
        wide = jnp.dtype(dtype) == jnp.float64
        pick = lambda v, d64, d32: v if v is not None else (d64 if wide else d32)  # noqa: E731
        return (pick(self.eps_abs, 1e-9, 1e-5), pick(self.eps_rel, 1e-9, 1e-5),
                pick(self.mu_floor, 1e-13, 1e-6), pick(self.polish_tol, 1e-9, 1e-5))

    def init(self, lp: LP) -> IPMState:
        """Mehrotra-style start: x = 0, slacks shifted positive, then balanced."""
        A, b = lp.A, lp.b
        m, n = A.shape
        x = jnp.zeros(n, A.dtype)
        s = b + jnp.maximum(-1.5 * jnp.min(b), 0.0)
        y = jnp.ones(m, A.dtype)
        s = s + 0.5 * (s @ y) / jnp.sum(y) + 1e-2
        y = y + 0.5 * (s @ y) / jnp.sum(s)
        big = jnp.full((), jnp.inf, A.dtype)
        return IPMState(x=x, s=s, y=y, iterations=jnp.zeros((), jnp.int32),
                        status=jnp.asarray(int(LPStatus.NOT_CONVERGED), jnp.int32),
                        done=jnp.zeros((), bool), primal_residual=big, dual_residual=big, gap=big,
                        Ax=jnp.zeros(m, A.dtype), ATy=jnp.zeros(n, A.dtype))

    def _newton(self, lp, st, L, rp, rd, rc):
        """Solve the reduced Newton system for a complementarity right-hand side rc
        (rp = A x + s - b, rd = c + A^T y: the primal and dual residuals)."""
        rhs = -rd - dense.rmatvec(lp.A, (rc + st.y * rp) / st.s, self.fused)
        dx = dense.cho_solve(L, rhs)
        ds = -rp - dense.matvec(lp.A, dx, self.fused)
        dy = (rc - st.y * ds) / st.s
        return dx, ds, dy

    def _max_step(self, v, dv):
        ratio = jnp.where(dv < 0, -v / jnp.where(dv < 0, dv, -1.0), jnp.inf)
        return jnp.minimum(1.0, jnp.min(ratio))

    def _step(self, lp: LP, st: IPMState) -> IPMState:
        A = lp.A
        m, n = A.shape
        M = dense.weighted_gram(A, st.y / st.s, self.fused)
        M = M + (self.regularization * jnp.trace(M) / n + jnp.finfo(A.dtype).tiny) * jnp.eye(
            n, dtype=A.dtype)
        L = dense.cholesky(M, self.fused)
        rp, rd = st.Ax + st.s - lp.b, lp.c + st.ATy
        mu = st.s @ st.y / m
        # Predictor (affine scaling).
        dx, ds, dy = self._newton(lp, st, L, rp, rd, -st.s * st.y)
        a_p, a_d = self._max_step(st.s, ds), self._max_step(st.y, dy)
        mu_aff = (st.s + a_p * ds) @ (st.y + a_d * dy) / m
        sigma = (mu_aff / mu) ** 3
        # Corrector.
        rc = -st.s * st.y + sigma * mu - ds * dy
        dx, ds, dy = self._newton(lp, st, L, rp, rd, rc)
        a_p = self.step_fraction * self._max_step(st.s, ds)
        a_d = self.step_fraction * self._max_step(st.y, dy)
        x, s, y = st.x + a_p * dx, st.s + a_p * ds, st.y + a_d * dy
        s = jnp.maximum(s, jnp.finfo(A.dtype).tiny)
        y = jnp.maximum(y, jnp.finfo(A.dtype).tiny)
        return st.replace(x=x, s=s, y=y, iterations=st.iterations + 1)

    def _evaluate(self, lp, st, a_max):
        """Termination and infeasibility tests at st; caches A x and A^T y in the state.

        lp has no bounds (they are rows), so the KKT residuals of `pdhg.kkt`
        reduce to |max(A x - b, 0)|, |c + A^T y| and |c.x + b.y|. a_max: max |A|.
        """
        Ax, ATy = dense.matvec(lp.A, st.x, self.fused), dense.rmatvec(lp.A, st.y, self.fused)
        primal = jnp.linalg.norm(jnp.maximum(Ax - lp.b, 0.0))
        dual = jnp.linalg.norm(lp.c + ATy)
        pobj, dobj = lp.c @ st.x, -lp.b @ st.y
        status, done = self.stopping(
            lp.A.dtype, primal=primal, dual=dual, pobj=pobj, dobj=dobj,
            b_norm=jnp.linalg.norm(lp.b), c_norm=jnp.linalg.norm(lp.c), y_max=jnp.max(st.y),
            aty_max=jnp.max(jnp.abs(ATy)), x_max=jnp.max(jnp.abs(st.x)), ax_max=jnp.max(Ax),
            a_max=a_max, b_max=jnp.max(jnp.abs(lp.b)), c_max=jnp.max(jnp.abs(lp.c)),
            mean_sy=st.s @ st.y / st.s.shape[0])
        return st.replace(status=status, done=done, primal_residual=primal, dual_residual=dual,
                          gap=jnp.abs(pobj - dobj), Ax=Ax, ATy=ATy)

    def stopping(self, dtype, *, primal, dual, pobj, dobj, b_norm, c_norm, y_max, aty_max,
                 x_max, ax_max, a_max, b_max, c_max, mean_sy):
        """(status, done) of a lane from its reduced KKT quantities: the primal
        and dual residual norms, the objectives c.x and -b.y, the norms and
        largest entries of b, c, y, A^T y, x, A x and A, and the mean
        complementarity s.y / m (shared by `_evaluate` and the fused kernel,
        `lp/fused.py`, which reduce them over their own layouts)."""
        eps_abs, eps_rel, mu_floor, _ = self.tolerances(dtype)
        converged = ((primal <= eps_abs + eps_rel * b_norm)
                     & (dual <= eps_abs + eps_rel * c_norm)
                     & (jnp.abs(pobj - dobj) <= eps_abs + eps_rel * (jnp.abs(pobj) + jnp.abs(dobj))))
        # Farkas ray from y, primal ray from x (both grow without bound on infeasible LPs).
        b_yn = dobj / -y_max
        farkas = ((b_yn < -self.eps_infeasible)
                  & (aty_max / y_max <= self.eps_infeasible * (1 + jnp.abs(b_yn)) * a_max)
                  & (y_max > 1e6 * (1 + c_max)))
        x_scale = jnp.where(x_max > 0, x_max, 1.0)
        ray = ((pobj / x_scale < -self.eps_infeasible)
               & (ax_max / x_scale <= self.eps_infeasible * a_max)
               & (x_max > 1e6 * (1 + b_max)))
        status = jnp.where(converged, int(LPStatus.OPTIMAL),
                           jnp.where(farkas, int(LPStatus.PRIMAL_INFEASIBLE),
                                     jnp.where(ray, int(LPStatus.DUAL_INFEASIBLE),
                                               int(LPStatus.NOT_CONVERGED))))
        # Past this complementarity the normal equations are too ill-conditioned
        # to improve the point; stop and let the polish take the exact vertex.
        stalled = mean_sy <= mu_floor * (1.0 + jnp.abs(pobj))
        return status, converged | farkas | ray | stalled

    def start_lane(self, lp: LP, lower=None, upper=None, active=True) -> "IPMLane":
        """Scale one LP, add its bounds as rows and evaluate the starting point.

        lower, upper: bounds on x, or both None: x free (the grasp LP (29)),
        and the LP gets no bound rows (else 2 n rows, 0 <= 1 for an infinite
        bound, that every iteration would carry); the lane's lower and upper
        stay None. An inactive lane (active False) and a lane whose LP has
        non-finite entries start done, so that they never iterate.
        """
        n = lp.c.shape[-1]
        dtype = jnp.dtype(self.dtype) if self.dtype else jnp.result_type(lp.A)
        lp = LP(c=jnp.asarray(lp.c, dtype), A=jnp.asarray(lp.A, dtype), b=jnp.asarray(lp.b, dtype))
        bounded = not is_free(lower, upper)  # static
        lower, upper = filled_bounds(lower, upper, (n,), dtype)
        scaled = prepare(lp, lower, upper, ruiz_iters=self.ruiz_iters, power_iters=0)
        ext = LP(c=scaled.c, A=scaled.A, b=scaled.b)
        if bounded:
            ext = with_bound_rows(ext, scaled.lower, scaled.upper)
        else:
            lower = upper = None
        a_max = jnp.max(jnp.abs(ext.A))
        finite = jnp.all(jnp.isfinite(ext.A)) & jnp.all(jnp.isfinite(ext.b)) & jnp.all(
            jnp.isfinite(ext.c))
        st = self._evaluate(ext, self.init(ext), a_max)
        active = jnp.asarray(active)
        st = st.replace(done=st.done | ~finite | ~active)
        return IPMLane(lp=lp, lower=lower, upper=upper, row_scale=scaled.row_scale,
                       col_scale=scaled.col_scale, ext=ext, a_max=a_max, finite=finite,
                       active=active, state=st)

    def iterate_lane(self, lane: "IPMLane", cap) -> "IPMLane":
        """Iterate until done or until the lane's iteration count reaches cap
        (a traced integer: one compilation serves every round)."""
        def body(st):
            new = self._evaluate(lane.ext, self._step(lane.ext, st), lane.a_max)
            return jax.tree_util.tree_map(lambda o, nw: jnp.where(st.done, o, nw), st, new)

        st = jax.lax.while_loop(lambda st: (~st.done) & (st.iterations < cap), body, lane.state)
        return lane.replace(state=st)

    def finish_lane(self, lane: "IPMLane", ratios=None) -> LPSolution:
        """Unscale, polish and report one lane; ratios: the polish's active-set
        thresholds, tried in order (default polish_ratios)."""
        ratios = self.polish_ratios if ratios is None else ratios
        st, lp = lane.state, lane.lp
        m = lp.b.shape[-1]
        x, y = st.x * lane.col_scale, st.y[:m] * lane.row_scale
        status, polished = st.status, jnp.zeros((), bool)
        if self.polish:
            xp, yp, ok = polish(lp, x, y, lane.lower, lane.upper,
                                self.tolerances(lp.A.dtype)[3], ratios, fused=self.fused)
            ok = ok & ((status == int(LPStatus.OPTIMAL)) | (status == int(LPStatus.NOT_CONVERGED)))
            x, y = jnp.where(ok, xp, x), jnp.where(ok, yp, y)
            status, polished = jnp.where(ok, int(LPStatus.OPTIMAL), status), ok
        finite = lane.finite
        status = jnp.where(finite, status, int(LPStatus.NOT_CONVERGED))
        x, y = jnp.where(finite, x, jnp.nan), jnp.where(finite, y, jnp.nan)
        status = jnp.where(lane.active, status, int(LPStatus.SKIPPED))
        return LPSolution(x=x, y=y, objective=lp.c @ x, status=status, iterations=st.iterations,
                          primal_residual=st.primal_residual, dual_residual=st.dual_residual,
                          gap=st.gap, polished=polished)

    def solve_lane(self, lp: LP, lower=None, upper=None, max_iters=None, active=True):
        """Pure-JAX solve of one LP (jit/vmap-able); max_iters: default self.max_iters.

        An inactive lane (active False: status SKIPPED) and a lane whose LP has
        non-finite entries (NOT_CONVERGED) do not iterate, so that they do not
        hold up the batch.
        """
        max_iters = self.max_iters if max_iters is None else max_iters
        lane = self.start_lane(lp, lower, upper, active)
        return self.finish_lane(self.iterate_lane(lane, max_iters))

    def solve(self, lp: LP, mask=None, x0=None, y0=None, lower=None, upper=None) -> LPSolution:
        """Solve one LP or a batch (leading axis), vmapped, in rounds with lane compaction.

        A vmapped while loop runs until its slowest lane stops, and the lanes
        of a batch need from 5 to 20 iterations (near-infeasible or degenerate
        LPs more). So the batch runs in rounds of `round_iters` iterations;
        after each round the lanes still running are gathered into a
        sub-batch, smaller by steps of 8 (`lanes.next_size`: each size is a
        compilation), which continues from where they stopped. A lane's
        iterations are those of one uncompacted run.
        mask: lanes to solve (others SKIPPED); x0, y0: ignored (IPMs start from
        an interior point); lower, upper: bounds on x.
        """
        single = np.ndim(lp.c) == 1
        lp = jax.tree_util.tree_map(jnp.asarray, lp)
        if single:
            lp = jax.tree_util.tree_map(lambda a: a[None], lp)
        batch, n = lp.c.shape
        if not is_free(lower, upper):  # a free x gets no bound rows
            lower, upper = filled_bounds(lower, upper, (batch, n), lp.A.dtype)
        mask = np.ones(batch, bool) if mask is None else np.asarray(mask, bool).reshape(batch)
        lane = self._iterate(_start_batch(self, lp, lower, upper, jnp.asarray(mask)))
        out = self._finish_staged(lane)
        if single:
            out = jax.tree_util.tree_map(lambda a: a[0], out)
        return out

    def _iterate(self, lane: "IPMLane") -> "IPMLane":
        """Iterate a started batch in rounds of `round_iters`, compacting the
        lanes still running after each round (`solve`)."""
        batch = lane.state.done.shape[0]
        cap = min(self.round_iters, self.max_iters)
        lane = _iterate_batch(self, lane, jnp.asarray(cap, jnp.int32))
        size = batch
        while cap < self.max_iters:
            running = ~np.asarray(lane.state.done)
            if not running.any():
                break
            cap = min(cap + self.round_iters, self.max_iters)
            picked = np.flatnonzero(running)
            size = lanes.next_size(picked.size, size)
            if size == batch:
                lane = _iterate_batch(self, lane, jnp.asarray(cap, jnp.int32))
                continue
            padded = np.resize(picked, size)
            sub = _iterate_batch(self, lanes.take(lane, padded), jnp.asarray(cap, jnp.int32))
            lane = lane.replace(state=lanes.put(lane.state, sub.state, picked))
        return lane

    def _finish_staged(self, lane: "IPMLane") -> LPSolution:
        """`finish_lane` over the batch, the polish staged: the first ratio on
        every lane, the others only on the lanes it did not finish.

        The polish keeps the first ratio whose point is accepted, and on grasp
        LPs the first is accepted on nearly every lane (FPC, 4096 benchmark
        LPs: every polished lane), so the batch pays one polish attempt instead
        of len(polish_ratios); the few lanes left (still optimal or unconverged, and
        unpolished) are compacted and polished with the remaining ratios. The
        result equals `finish_lane` with every ratio, lane by lane.
        """
        first, rest = self.polish_ratios[:1], self.polish_ratios[1:]
        out = _finish_batch(self, lane, first)
        if not self.polish or not rest:
            return out
        status = np.asarray(out.status)
        retry = (~np.asarray(out.polished) & np.asarray(lane.finite) & np.asarray(lane.active)
                 & np.isin(status, (int(LPStatus.OPTIMAL), int(LPStatus.NOT_CONVERGED))))
        if not retry.any():
            return out
        picked, padded = lanes.pick(retry)
        sub = _finish_batch(self, lanes.take(lane, padded), rest)
        return lanes.put(out, sub, picked)


@pytree_dataclass
class IPMLane:
    """One LP being solved: the LP, its scaled form with bounds as rows (ext),
    and the iterate (a batch of them has a leading axis on every leaf)."""

    lp: LP
    lower: Array | None  # None: x free (no bound rows in ext)
    upper: Array | None
    row_scale: Array
    col_scale: Array
    ext: LP
    a_max: Array
    finite: Array
    active: Array
    state: IPMState


@functools.partial(jax.jit, static_argnums=0)
def _start_batch(cfg: IPM, lp, lower, upper, active):
    return jax.vmap(cfg.start_lane)(lp, lower, upper, active)


@functools.partial(jax.jit, static_argnums=0)
def _iterate_batch(cfg: IPM, lane, cap):
    return jax.vmap(cfg.iterate_lane, in_axes=(0, None))(lane, cap)


@functools.partial(jax.jit, static_argnums=(0, 2))
def _finish_batch(cfg: IPM, lane, ratios):
    return jax.vmap(lambda one: cfg.finish_lane(one, ratios))(lane)
