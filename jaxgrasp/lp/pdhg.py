"""Batched restarted Halpern PDHG for dense LPs  min c.x  s.t.  A x <= b,  l <= x <= u.

One lane is one LP; kernels are written for one lane and vmapped. The method
is the one of PDLP / cuPDLPx / MPAX's r2HPDHG:

- Diagonal preconditioning: `ruiz_iters` Ruiz equilibrations (inf-norm) and one
  Pock-Chambolle step (alpha = 1); then the LP is solved in scaled variables
  x = D_c x~, y = D_r y~.
- Step sizes tau = eta / omega, sigma = eta omega with eta = 0.998 / ||A~||_2
  (power iteration) and omega the primal weight.
- Reflected Halpern iteration on the PDHG operator T:
  z_{k+1} = (k+1)/(k+2) ((1 + r) T(z_k) - r z_k) + 1/(k+2) z_anchor.
- Adaptive restarts on the fixed-point residual ||z - T(z)|| (weighted by omega):
  sufficient decay (beta 0.2), necessary decay (0.8) with no progress, or an
  artificial restart after 36 % of the iterations; at a restart the anchor
  moves to T(z) and omega <- exp(0.5 log(dy/dx) + 0.5 log omega).
- Termination, every `check_every` iterations, on the relative KKT error of
  the *unscaled* LP at T(z):
    ||(A x - b)+||_2 <= eps_abs + eps_rel ||b||_2,
    ||c + A^T y - lambda||_2 <= eps_abs + eps_rel ||c||_2   (lambda: the part of the
        reduced cost that the finite bounds absorb),
    |c.x - dual objective| <= eps_abs + eps_rel (|c.x| + |dual objective|).
- Infeasibility: the drift since the last restart is tested as a Farkas ray
  (dy >= 0, A^T dy ~ 0, b.dy < 0: primal infeasible) and as a primal ray
  (A dx <= 0, c.dx < 0: dual infeasible, unbounded).
- A converged lane is frozen (no further update changes it). `PDHG.solve`
  runs rounds of `round_iters` iterations and compacts the unfinished lanes
  between rounds, so a slow lane does not keep the whole batch busy.
- Polish (`polish.py`): from the PDHG point, the rows with dual > slack are
  taken as active; x is projected onto them and y solved from A_S^T y = -c;
  the point is kept when primal and dual feasible within tolerance (the exact
  vertex and duals), else the PDHG point is returned and `polished` says so.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from jaxgrasp.core.types import LP, Array, filled_bounds, is_free, pytree_dataclass
from jaxgrasp.runtime import devices, lanes
from .ipm import IPM
from .polish import polish
from .scaling import Scaled, prepare
from .solution import LPSolution, LPStatus


@pytree_dataclass
class State:
    """One lane's iterate (scaled variables) and restart bookkeeping."""

    x: Array
    y: Array
    x_anchor: Array
    y_anchor: Array
    x_last: Array  # T(z) at the last evaluation, unscaled-ready
    y_last: Array
    inner: Array  # iterations since the last restart
    iterations: Array  # total
    omega: Array  # primal weight
    residual_restart: Array  # fixed-point residual at the last restart
    residual_prev: Array  # at the previous evaluation
    status: Array  # LPStatus as int; NOT_CONVERGED while running
    done: Array  # bool
    primal_residual: Array
    dual_residual: Array
    gap: Array
    polished: Array  # bool: x_last, y_last are an accepted polished vertex


def _operator(s: Scaled, x, y, omega):
    """One PDHG step T(z) in scaled variables."""
    tau, sigma = s.step / omega, s.step * omega
    x1 = jnp.clip(x - tau * (s.c + s.A.T @ y), s.lower, s.upper)
    y1 = jnp.maximum(y + sigma * (s.A @ (2.0 * x1 - x) - s.b), 0.0)
    return x1, y1


def reduced_cost_parts(c, A, y, lower, upper):
    """(residual, bound objective) of the dual: lambda = c + A^T y minus what the
    finite bounds absorb, and the bound terms of the dual objective."""
    lam = c + A.T @ y
    pos, neg = jnp.maximum(lam, 0.0), jnp.minimum(lam, 0.0)
    has_lower, has_upper = jnp.isfinite(lower), jnp.isfinite(upper)
    residual = lam - jnp.where(has_lower, pos, 0.0) - jnp.where(has_upper, neg, 0.0)
    bound_obj = (jnp.sum(jnp.where(has_lower, pos * jnp.where(has_lower, lower, 0.0), 0.0))
                 + jnp.sum(jnp.where(has_upper, neg * jnp.where(has_upper, upper, 0.0), 0.0)))
    return residual, bound_obj


def kkt(lp: LP, x, y, lower, upper):
    """(primal residual, dual residual, gap, primal obj, dual obj) of the unscaled LP."""
    primal = jnp.linalg.norm(jnp.maximum(lp.A @ x - lp.b, 0.0))
    residual, bound_obj = reduced_cost_parts(lp.c, lp.A, y, lower, upper)
    pobj = lp.c @ x
    dobj = -lp.b @ y + bound_obj
    return primal, jnp.linalg.norm(residual), jnp.abs(pobj - dobj), pobj, dobj


@dataclasses.dataclass(frozen=True)
class PDHG:
    """Batched restarted Halpern PDHG (see the module docstring). Immutable.

    eps_abs, eps_rel: termination tolerances on the relative KKT error;
    max_iters: per lane; check_every: iterations between evaluations
    (termination, restarts, infeasibility); round_iters: iterations between
    lane compactions in `solve`; reflection r of the Halpern step; polish:
    try the active-set polish at the end, and every `polish_every`
    evaluations while iterating (0: only at the end; a lane whose polish is
    accepted stops there); polish_tol: its acceptance tolerance (default
    1e-9 float64, 1e-5 float32); dtype: "float64" or "float32" (default: the
    LP's own); eps_infeasible: tolerance of the ray tests; crossover: lanes
    that end without an accepted polish (iteration limit) are re-solved by the
    interior-point method (`ipm.IPM`, in float64 when enabled) and polished, and
    `crossover` says which. shard: split the batch over all local devices
    (`devices.batch_mesh`; no-op with one device).
    """

    eps_abs: float = 1e-9
    eps_rel: float = 1e-9
    max_iters: int = 5000
    check_every: int = 32
    round_iters: int = 512
    reflection: float = 1.0
    restart_sufficient: float = 0.2
    restart_necessary: float = 0.8
    restart_artificial: float = 0.36
    primal_weight_smoothing: float = 0.5
    ruiz_iters: int = 10
    power_iters: int = 40
    polish: bool = True
    polish_every: int = 4
    polish_tol: float | None = None
    dtype: str | None = None
    eps_infeasible: float = 1e-7
    crossover: bool = True
    shard: bool = True
    name: str = "pdhg"

    # ---- one lane -------------------------------------------------------
    def init(self, lp: LP, s: Scaled, x0, y0) -> State:
        x = jnp.clip(x0 / s.col_scale, s.lower, s.upper)
        y = jnp.maximum(y0 / s.row_scale, 0.0)
        b_norm = jnp.linalg.norm(s.b)
        c_norm = jnp.linalg.norm(s.c)
        omega = jnp.where((b_norm > 0) & (c_norm > 0), c_norm / jnp.where(b_norm > 0, b_norm, 1.0),
                          1.0)
        zero = jnp.zeros((), lp.A.dtype)
        big = jnp.full((), jnp.inf, lp.A.dtype)
        return State(x=x, y=y, x_anchor=x, y_anchor=y, x_last=x, y_last=y,
                     inner=jnp.zeros((), jnp.int32), iterations=jnp.zeros((), jnp.int32),
                     omega=omega, residual_restart=big, residual_prev=big,
                     status=jnp.asarray(int(LPStatus.NOT_CONVERGED), jnp.int32),
                     done=jnp.zeros((), bool), primal_residual=big, dual_residual=big, gap=big,
                     polished=jnp.zeros((), bool))

    def _halpern_steps(self, s: Scaled, st: State, count: int) -> State:
        r = self.reflection

        def body(_, carry):
            x, y, k = carry
            x1, y1 = _operator(s, x, y, st.omega)
            w = (k + 1.0) / (k + 2.0)
            x = w * ((1 + r) * x1 - r * x) + (1 - w) * st.x_anchor
            y = w * ((1 + r) * y1 - r * y) + (1 - w) * st.y_anchor
            return x, y, k + 1

        x, y, k = jax.lax.fori_loop(0, count, body, (st.x, st.y, st.inner.astype(st.x.dtype)))
        return st.replace(x=x, y=y, inner=k.astype(jnp.int32),
                          iterations=st.iterations + count)

    def _evaluate(self, lp: LP, s: Scaled, st: State, lower, upper, free=False) -> State:
        x1, y1 = _operator(s, st.x, st.y, st.omega)
        dx, dy = x1 - st.x, y1 - st.y
        residual = jnp.sqrt(st.omega * dx @ dx + dy @ dy / st.omega)
        xu, yu = x1 * s.col_scale, y1 * s.row_scale
        primal, dual, gap, pobj, dobj = kkt(lp, xu, yu, lower, upper)
        converged = ((primal <= self.eps_abs + self.eps_rel * s.b_norm)
                     & (dual <= self.eps_abs + self.eps_rel * s.c_norm)
                     & (gap <= self.eps_abs + self.eps_rel * (jnp.abs(pobj) + jnp.abs(dobj))))
        # Ray tests on the drift since the last restart (unscaled).
        ray_y = (y1 - st.y_anchor) * s.row_scale
        ray_x = (x1 - st.x_anchor) * s.col_scale
        primal_infeasible = self._farkas(lp, ray_y, lower, upper)
        dual_infeasible = self._primal_ray(lp, ray_x, lower, upper)
        status = jnp.where(converged, int(LPStatus.OPTIMAL),
                           jnp.where(primal_infeasible, int(LPStatus.PRIMAL_INFEASIBLE),
                                     jnp.where(dual_infeasible, int(LPStatus.DUAL_INFEASIBLE),
                                               int(LPStatus.NOT_CONVERGED))))
        finished = converged | primal_infeasible | dual_infeasible
        # Restart decision (cuPDLPx criteria).
        first = ~jnp.isfinite(st.residual_restart)
        restart = (first
                   | (residual <= self.restart_sufficient * st.residual_restart)
                   | ((residual <= self.restart_necessary * st.residual_restart)
                      & (residual > st.residual_prev))
                   | (st.inner >= self.restart_artificial * jnp.maximum(st.iterations, 1)))
        move_x = jnp.linalg.norm(x1 - st.x_anchor)
        move_y = jnp.linalg.norm(y1 - st.y_anchor)
        tiny = jnp.finfo(st.x.dtype).eps
        theta = self.primal_weight_smoothing
        new_omega = jnp.where(
            (move_x > tiny) & (move_y > tiny) & ~first,
            jnp.exp(theta * jnp.log(jnp.maximum(move_y, tiny) / jnp.maximum(move_x, tiny))
                    + (1 - theta) * jnp.log(st.omega)),
            st.omega)
        restarted = st.replace(x=x1, y=y1, x_anchor=x1, y_anchor=y1, inner=jnp.zeros_like(st.inner),
                               omega=new_omega, residual_restart=residual)
        new = jax.tree_util.tree_map(lambda a, b: jnp.where(restart, a, b), restarted, st)
        new = new.replace(residual_prev=residual, x_last=xu, y_last=yu, status=status,
                          done=finished, primal_residual=primal, dual_residual=dual, gap=gap)
        if self.polish and self.polish_every:
            # Try the exact vertex early: once the active set is right, we are done.
            # Windows 1, 1 + polish_every, ...: a warm start is polished at once.
            window = st.iterations // self.check_every
            attempt = (window % self.polish_every == 1 % self.polish_every) & ~finished

            def try_polish(new):
                xp, yp, ok = polish(lp, xu, yu, *_polish_bounds(lower, upper, free),
                                    self._polish_tol(lp))
                return new.replace(
                    x_last=jnp.where(ok, xp, xu), y_last=jnp.where(ok, yp, yu),
                    status=jnp.where(ok, int(LPStatus.OPTIMAL), new.status),
                    done=new.done | ok, polished=ok)

            new = jax.lax.cond(attempt, try_polish, lambda new: new, new)
        return new

    def _polish_tol(self, lp):
        if self.polish_tol is not None:
            return self.polish_tol
        return 1e-9 if lp.A.dtype == jnp.float64 else 1e-5

    def _farkas(self, lp, dy, lower, upper):
        scale = jnp.max(jnp.abs(dy))
        d = dy / jnp.where(scale > 0, scale, 1.0)
        residual, bound_obj = reduced_cost_parts(jnp.zeros_like(lp.c), lp.A, d, lower, upper)
        value = lp.b @ d - bound_obj  # < 0 certifies infeasibility
        a_norm = jnp.max(jnp.abs(lp.A))
        return ((scale > 0) & (value < -self.eps_infeasible)
                & (jnp.max(jnp.abs(residual)) <= self.eps_infeasible * a_norm * (1 + jnp.abs(value)))
                & (jnp.min(d) >= -self.eps_infeasible))

    def _primal_ray(self, lp, dx, lower, upper):
        scale = jnp.max(jnp.abs(dx))
        d = dx / jnp.where(scale > 0, scale, 1.0)
        value = lp.c @ d
        ok_bounds = jnp.all(jnp.where(jnp.isfinite(lower), d >= -self.eps_infeasible, True)
                            & jnp.where(jnp.isfinite(upper), d <= self.eps_infeasible, True))
        a_norm = jnp.max(jnp.abs(lp.A))
        return ((scale > 0) & (value < -self.eps_infeasible) & ok_bounds
                & (jnp.max(lp.A @ d) <= self.eps_infeasible * a_norm))

    def _window(self, lp, s, st, lower, upper, free=False):
        """check_every steps then an evaluation; a finished lane is left unchanged."""
        new = self._evaluate(lp, s, self._halpern_steps(s, st, self.check_every), lower, upper,
                             free)
        return jax.tree_util.tree_map(lambda old, nw: jnp.where(st.done, old, nw), st, new)

    def _run(self, lp, s, st, lower, upper, budget, free=False):
        """Windows until the lane finishes, hits max_iters or spends `budget` iterations."""
        start = st.iterations

        def cond(st):
            return (~st.done) & (st.iterations < self.max_iters) & (st.iterations - start < budget)

        return jax.lax.while_loop(
            cond, lambda st: self._window(lp, s, st, lower, upper, free), st)

    def _finish(self, lp, st, lower, upper, free=False):
        x, y = st.x_last, st.y_last
        optimal = st.status == int(LPStatus.OPTIMAL)
        if self.polish:
            # Polish also lanes that ran out of iterations: an exact vertex is
            # accepted only if it passes the optimality checks.
            try_it = (optimal | (st.status == int(LPStatus.NOT_CONVERGED))) & ~st.polished
            xp, yp, ok = polish(lp, x, y, *_polish_bounds(lower, upper, free),
                                self._polish_tol(lp))
            ok = ok & try_it
            x, y = jnp.where(ok, xp, x), jnp.where(ok, yp, y)
            status = jnp.where(ok, int(LPStatus.OPTIMAL), st.status)
            ok = ok | st.polished
        else:
            ok, status = jnp.zeros((), bool), st.status
        return x, y, lp.c @ x, status, ok

    def solve_lane(self, lp: LP, x0=None, y0=None, lower=None, upper=None):
        """Pure-JAX solve of one LP (jit/vmap-able, no compaction)."""
        free = is_free(lower, upper)
        lp, lower, upper, x0, y0 = self._defaults(lp, lower, upper, x0, y0)
        s = prepare(lp, lower, upper, self.ruiz_iters, self.power_iters)
        st = self._run(lp, s, self.init(lp, s, x0, y0), lower, upper, self.max_iters, free)
        x, y, obj, status, polished = self._finish(lp, st, lower, upper, free)
        return _solution(x, y, obj, status, st, polished)

    def _defaults(self, lp, lower, upper, x0, y0):
        dtype = jnp.dtype(self.dtype) if self.dtype else jnp.result_type(lp.A)
        lp = LP(c=jnp.asarray(lp.c, dtype), A=jnp.asarray(lp.A, dtype), b=jnp.asarray(lp.b, dtype))
        n, m = lp.c.shape[-1], lp.b.shape[-1]
        batch = lp.c.shape[:-1]

        def start(v, size):
            return jnp.zeros(batch + (size,), dtype) if v is None else jnp.broadcast_to(
                jnp.asarray(v, dtype), batch + (size,))

        return (lp, *filled_bounds(lower, upper, batch + (n,), dtype), start(x0, n),
                start(y0, m))

    # ---- the batch ------------------------------------------------------
    def solve(self, lp: LP, mask=None, x0=None, y0=None, lower=None, upper=None) -> LPSolution:
        """Solve one LP or a batch (leading axis) with lane compaction between rounds.

        mask (B,) bool: lanes to solve (others: status SKIPPED). x0 (B, n), y0
        (B, m): warm start (returned solutions can be passed back). lower, upper
        (B, n) or (n,): bounds on x (default free).
        """
        single = np.ndim(lp.c) == 1
        if single:
            lp = jax.tree_util.tree_map(lambda a: jnp.asarray(a)[None], lp)
            x0, y0, lower, upper = (None if v is None else jnp.asarray(v)[None]
                                    for v in (x0, y0, lower, upper))
        free = is_free(lower, upper)  # static: the polish adds no bound rows
        lp, lower, upper, x0, y0 = self._defaults(lp, lower, upper, x0, y0)
        n_in = lp.c.shape[0]
        mask = np.ones(n_in, bool) if mask is None else np.asarray(mask, bool).reshape(n_in)
        # Sharding: the batch and every sub-batch are multiples of the device
        # count (padding lanes repeat lane 0 and are masked out).
        mesh = devices.batch_mesh() if self.shard else None
        k = devices.multiple(mesh)
        (lp, lower, upper, x0, y0), _ = devices.pad_batch((lp, lower, upper, x0, y0), k)
        batch = lp.c.shape[0]
        mask = np.concatenate([mask, np.zeros(batch - n_in, bool)])
        lp, lower, upper, x0, y0 = devices.shard((lp, lower, upper, x0, y0), mesh)
        scaled = _prepare_batch(self, lp, lower, upper)
        state = _init_batch(self, lp, scaled, x0, y0)
        # Lanes that are skipped start done.
        state = state.replace(done=state.done | devices.shard(jnp.asarray(~mask), mesh))
        active = np.flatnonzero(mask)
        size = lanes.sub_batch_size(active.size, batch, k)
        while active.size:
            size = lanes.next_size(active.size, size, k)
            idx = np.resize(active, size)  # padding lanes repeat running ones
            sub = _run_batch(self, free, *devices.shard(
                lanes.take((lp, scaled, state, lower, upper), idx), mesh))
            state = lanes.put(state, sub, active)
            running = (~np.asarray(state.done)) & (np.asarray(state.iterations) < self.max_iters)
            active = np.flatnonzero(running & mask)
        x, y, obj, status, polished = _finish_batch(self, free, lp, state, lower, upper)
        crossed = np.zeros(batch, bool)
        if self.crossover:
            crossed = mask & ~np.asarray(polished) & (
                np.asarray(status) == int(LPStatus.NOT_CONVERGED))
        if crossed.any():
            # The rescue runs in the widest float available: an IPM squares
            # condition numbers, and float32 is not enough for it.
            wide = jnp.float64 if jax.config.jax_enable_x64 else jnp.float32
            picked, padded = lanes.pick(crossed)
            # The rescue keeps the bound rows (0 <= 1 where a bound is infinite)
            # also for a free LP: on the LPs of the float32 PDHG, rounded to
            # float32, the free form stalled on 2 of 200 soft-finger LPs of
            # the accuracy test that this form solves (equal on float64 LPs).
            sub = IPM(dtype=jnp.dtype(wide).name).solve(
                lanes.take(lp, padded), lower=lanes.take(lower, padded),
                upper=lanes.take(upper, padded))
            x, y, obj, status, polished = lanes.put(
                (x, y, obj, status, polished),
                (sub.x, sub.y, sub.objective, sub.status, sub.polished), picked)
        status = jnp.where(jnp.asarray(mask), status, int(LPStatus.SKIPPED))
        out = _solution(x, y, obj, status, state, polished).replace(
            crossover=jnp.asarray(crossed))
        out = devices.unpad(out, n_in)
        if single:
            out = jax.tree_util.tree_map(lambda a: a[0], out)
        return out


def _solution(x, y, obj, status, st, polished):
    return LPSolution(x=x, y=y, objective=obj, status=status, iterations=st.iterations,
                      primal_residual=st.primal_residual, dual_residual=st.dual_residual,
                      gap=st.gap, polished=polished, crossover=jnp.zeros_like(polished))




@functools.partial(jax.jit, static_argnums=0)
def _prepare_batch(cfg: PDHG, lp, lower, upper):
    return jax.vmap(lambda l, lo, up: prepare(l, lo, up, cfg.ruiz_iters, cfg.power_iters))(
        lp, lower, upper)


@functools.partial(jax.jit, static_argnums=0)
def _init_batch(cfg: PDHG, lp, scaled, x0, y0):
    return jax.vmap(cfg.init)(lp, scaled, x0, y0)


@functools.partial(jax.jit, static_argnums=(0, 1))
def _run_batch(cfg: PDHG, free: bool, lp, scaled, state, lower, upper):
    return jax.vmap(lambda l, s, st, lo, up: cfg._run(l, s, st, lo, up, cfg.round_iters, free))(
        lp, scaled, state, lower, upper)


@functools.partial(jax.jit, static_argnums=(0, 1))
def _finish_batch(cfg: PDHG, free: bool, lp, state, lower, upper):
    return jax.vmap(lambda l, st, lo, up: cfg._finish(l, st, lo, up, free))(
        lp, state, lower, upper)


def _polish_bounds(lower, upper, free):
    """The bounds the polish sees: none for a free LP (no bound rows), else the
    filled ones (a bound of +-inf gets a disabled row)."""
    return (None, None) if free else (lower, upper)
