"""solve(problem, solver) -> GraspSolution: LP (29) / (6) for one grasp or a batch.

The pipeline: `program.build_program` (JAX, vmapped over a batch) builds the
collapsed LP; the solver returns x = [gamma*; rho*]; `read_solution` (JAX)
turns it into internal wrenches E gamma*, total contact wrenches per REWS
vertex, joint torques and the desired posture offset of (30); `grasp_status`
assigns each grasp its Status.
"""

from __future__ import annotations

import dataclasses
import time
import warnings

import jax
import jax.numpy as jnp
import numpy as np

from jaxgrasp.core import margins as margins_lib
from jaxgrasp.core.program import GraspProgram, build_program
from jaxgrasp.core.types import LP, Array, GraspProblem, Status, pytree_dataclass, static_field
from jaxgrasp.lp import HiGHS, LPSolution, LPStatus
from jaxgrasp.lp import base as lp_base
from jaxgrasp.runtime import lanes as lane_lib
from jaxgrasp.runtime import programs

# Traced once per shape and kept on disk while the program cache is on (programs.py).
_build_one = programs.cached("build_program")(build_program)
_build_batch = programs.cached("build_program_batch")(jax.vmap(build_program))


@pytree_dataclass
class Readout:
    """Physical quantities from x = [gamma; rho] for one grasp."""

    gamma: Array  # (nc r - 6,)
    rho: Array  # ()
    internal_wrenches: Array  # (nc, r) E gamma per contact
    contact_wrenches: Array  # (nv, nc, r) -G+ w_vl + E gamma
    joint_torques: Array  # (nq,) J^T E gamma: the grasp input
    vertex_joint_torques: Array  # (nv, nq) J^T w_c(l)
    torque_ratio: Array  # (nv, nq) (|tau| + Delta tau bound) / tau_max
    desired_posture_offset: Array | None  # (nq,) K^-1 J^T E gamma of (30)


def read_solution(problem: GraspProblem, program: GraspProgram, x) -> Readout:
    """Internal and total wrenches, torques and (30) from an LP point x."""
    gamma, rho = x[:-1], x[-1]
    contacts = problem.contacts
    nc, r = contacts.num_contacts, problem.model.wrench_dim
    internal = (program.null_basis @ gamma).reshape(nc, r)
    total = program.external_wrenches + internal
    internal_tau = margins_lib.joint_torques(contacts, internal)
    offset = None if problem.stiffness is None else internal_tau / problem.stiffness
    return Readout(
        gamma=gamma,
        rho=rho,
        internal_wrenches=internal,
        contact_wrenches=total,
        joint_torques=internal_tau,
        vertex_joint_torques=margins_lib.joint_torques(contacts, total),
        torque_ratio=margins_lib.torque_ratio(problem, program.margins, total),
        desired_posture_offset=offset,
    )


def _read_finite(problem: GraspProblem, program: GraspProgram, x) -> Readout:
    """`read_solution` of x with its NaNs (unsolved lanes) set to 0; the
    unsolved grasps' fields are hidden again after the status is known."""
    return read_solution(problem, program, jnp.nan_to_num(x))


_read_one = programs.cached("read_solution")(_read_finite)
_read_batch = programs.cached("read_solution_batch")(jax.vmap(_read_finite))


# A phase-1 violation above VIOLATION_TOL * (1 + max|b|) means friction-infeasible.
VIOLATION_TOL = 1e-7


def feasibility_lp(lp: LP) -> LP:
    """Phase 1 of a grasp LP: min t s.t. A_f gamma - t <= b_f, -t <= 0, x free.

    A_f are the friction and normal-force rows, recognised by their zero
    coefficient on rho (the last variable), which t replaces. The torque rows
    (always satisfiable by a larger rho) are switched off (0 <= 0), and the
    first of them carries t >= 0 as the row -t <= 0. t* is the smallest
    uniform violation [N] of the (shifted) friction and normal rows: 0 when
    (29) has a solution, > 0 when it has none.

    The phase-1 LP has the shape of the grasp LP and, like it, free variables,
    so that a solver runs it with the programs it compiled for the grasp LPs
    (a bound t >= 0 would be another program). Every grasp LP (29) / (6) has
    torque rows (two per joint); without one, t would be unbounded below.
    Empty rows (0 <= b_pad, the padding of a grasp family) stay as they are.
    """
    empty = jnp.all(lp.A == 0, axis=-1)
    rows = (lp.A[..., :, -1] == 0) & ~empty
    torque = ~rows & ~empty
    first_torque = torque & (jnp.cumsum(torque, axis=-1) == 1)
    A = jnp.where(rows[..., None], lp.A, 0.0)
    A = A.at[..., :, -1].set(jnp.where(rows | first_torque, -1.0, 0.0))
    b = jnp.where(rows | empty, lp.b, 0.0)
    c = jnp.zeros_like(lp.c).at[..., -1].set(1.0)
    return LP(c=c, A=A, b=b)


# One compilation per sub-batch shape (op by op, each of its ~15 operations
# would be one).
_feasibility_lp = programs.cached("feasibility_lp")(feasibility_lp)


def grasp_status(valid, friction_feasible, lp_status, rho, violation, violation_tol,
                 certificates=True):
    """Status per grasp (int32) from the validity flags, the LP status, rho*
    and the phase-1 violation (NaN where phase 1 was not run or did not
    converge). Traceable: `solve` calls it on host arrays, and
    `sensitivity.rho_star_with_status` inside jit, vmap and grad.

    The first condition that holds decides: invalid input; mu_eq <= 0 (19);
    an unbounded LP (invalid data); no optimum and a phase-1 violation above
    the tolerance, or, with `certificates` and where phase 1 gave no
    violation, the solver's infeasibility certificate (friction-infeasible);
    rho* <= 1 (graspable); any other optimum (cannot grasp); else not converged.

    `solve` runs phase 1 on every lane without an optimum and passes
    certificates=False: phase 1 alone decides there, and a lane whose phase 1
    did not converge is not_converged. An iterative solver can claim a false
    certificate on an ill-conditioned LP (rho* ~ 1e3-1e5; HiGHS cannot_grasp),
    and phase 1 either finds the feasible point or fails to converge too.
    """
    # numpy on host arrays (solve: exact float64 comparisons whatever JAX's
    # precision), jax.numpy under tracing.
    xp = jnp if any(isinstance(a, jax.Array) for a in (
        valid, friction_feasible, lp_status, rho, violation, violation_tol)) else np
    lp_status = xp.asarray(lp_status)
    optimal = lp_status == int(LPStatus.OPTIMAL)
    # Phase 1's violation, where it was measured, outranks the certificate.
    violation = xp.asarray(violation)
    infeasible = violation > violation_tol  # False where NaN
    if certificates:
        infeasible = xp.where(xp.isnan(violation),
                              lp_status == int(LPStatus.PRIMAL_INFEASIBLE), infeasible)
    no_optimum_infeasible = ~optimal & infeasible
    rules = [
        (~xp.asarray(valid, bool), Status.INVALID_INPUT),
        (~xp.asarray(friction_feasible, bool), Status.FRICTION_INFEASIBLE),
        (lp_status == int(LPStatus.DUAL_INFEASIBLE), Status.INVALID_INPUT),
        (no_optimum_infeasible, Status.FRICTION_INFEASIBLE),
        (optimal & (xp.asarray(rho) <= 1.0), Status.GRASPABLE),
        (optimal, Status.CANNOT_GRASP),
    ]
    conditions = [xp.broadcast_to(cond, lp_status.shape) for cond, _ in rules]
    return xp.select(conditions, [xp.int32(status) for _, status in rules],
                     xp.int32(Status.NOT_CONVERGED))


def phase_one(solver, lp: LP, lanes) -> np.ndarray:
    """Phase-1 violation t* (`feasibility_lp`) of the grasp LPs where `lanes` is
    True (NaN elsewhere, and where phase 1 did not converge).

    In a batch, only those lanes are solved, gathered into a padded
    sub-batch (`lanes.pick`): they are usually a few per cent of it.
    """
    lanes = np.asarray(lanes, bool)
    batched = lanes.ndim == 1
    if batched:
        picked, padded = lane_lib.pick(lanes)
        lp = lane_lib.take(lp, padded)
        mask = np.arange(padded.size) < picked.size
    else:
        mask = lanes
    phase1 = _feasibility_lp(lp)
    p1 = solver.solve(phase1, mask=mask)
    p1_status, p1_value = np.asarray(p1.status), np.asarray(p1.objective, dtype=float)
    # Phase 1 is feasible and bounded by construction: a lane the solver did
    # not finish (or, in float32, misread as infeasible) is re-solved by the
    # float64 IPM.
    again = mask & (p1_status != LPStatus.OPTIMAL)
    if np.any(again) and not getattr(lp_base.chosen(solver, phase1), "answers_are_final", False):
        from jaxgrasp.lp import IPM
        p2 = IPM().solve(jax.tree_util.tree_map(lambda a: jnp.asarray(a, float), phase1),
                         mask=again)
        p1_status = np.where(again, np.asarray(p2.status), p1_status)
        p1_value = np.where(again, np.asarray(p2.objective), p1_value)
    p1_value = np.where(p1_status == LPStatus.OPTIMAL, p1_value, np.nan)
    if not batched:
        return p1_value
    out = np.full(lanes.shape, np.nan)
    out[picked] = p1_value[:picked.size]
    return out


@programs.cached("row_scale")
def _row_scale(b):
    """max |b| per LP: the scale of the phase-1 violation tolerance."""
    return jnp.max(jnp.abs(b), axis=-1)


@programs.cached("hide_unsolved")
def _hide_unsolved(readout: Readout, solved):
    """NaN in every field of the grasps without a solution (on the device)."""
    def hide(a):
        shape = solved.shape + (1,) * (a.ndim - solved.ndim)
        return jnp.where(solved.reshape(shape), a, jnp.nan)
    return jax.tree_util.tree_map(hide, readout)


@pytree_dataclass
class GraspSolution:
    """Result of `solve`: a status for every grasp, and the solution where solved.

    Fields of grasps without a solution (status friction_infeasible,
    invalid_input, not_converged) are NaN in the arrays; `to_dict` writes
    them as null beside the status, never as bare numbers.
    """

    status: Array  # () or (B,) int Status
    violation: Array  # phase-1 violation [N]: 0 when (29) is feasible, > 0 friction-infeasible
    readout: Readout
    margins: margins_lib.Margins
    lp: LPSolution
    num_rows: Array
    solver: str = static_field(default="highs")  # the LP solver that ran (`status_message`)

    @property
    def batched(self) -> bool:
        return np.ndim(self.status) == 1

    def __len__(self):
        return int(np.size(self.status))

    def __getitem__(self, index) -> "GraspSolution":
        if not self.batched:
            raise TypeError("a single-grasp solution cannot be indexed")
        return jax.tree_util.tree_map(lambda a: a[index], self)

    @property
    def rho(self):
        return self.readout.rho

    @property
    def statuses(self) -> list[Status]:
        return [Status(int(s)) for s in np.atleast_1d(self.status)]

    @property
    def lane_solvers(self) -> list[str]:
        """Per grasp, the LP solver whose answer it carries: `solver`, or "highs"
        where `Auto` solved the lane again after the batched solver stopped."""
        settled = self.lp.settled
        flags = np.zeros(np.size(self.status), bool) if settled is None else \
            np.atleast_1d(np.asarray(settled, bool))
        return ["highs" if f else self.solver for f in flags]

    def to_dict(self) -> dict:
        """JSON-ready record of a single-grasp solution."""
        if self.batched:
            raise TypeError("to_dict: index a batched solution first (solution[i])")
        status = Status(int(self.status))
        solved = status in (Status.GRASPABLE, Status.CANNOT_GRASP)
        out = self.readout

        def arr(a):
            return None if (a is None or not solved) else np.asarray(a).tolist()

        m = self.margins
        return {
            "status": status.label,
            "message": status_message(status, self.solver),
            "rho": float(out.rho) + 0.0 if solved else None,  # + 0.0: never "-0.0"
            "violation": None if np.isnan(self.violation) else float(self.violation),
            "gamma": arr(out.gamma),
            "internal_wrenches": arr(out.internal_wrenches),
            "contact_wrenches": arr(out.contact_wrenches),
            "joint_torques": arr(out.joint_torques),
            "vertex_joint_torques": arr(out.vertex_joint_torques),
            "torque_ratio": arr(out.torque_ratio),
            "desired_posture_offset": arr(out.desired_posture_offset),
            "margins": {
                "theta_max": np.asarray(m.theta_max).tolist(),
                "mu_eq": np.asarray(m.mu_eq).tolist(),
                "mu_m_eq": np.asarray(m.mu_m_eq).tolist(),
                "wrench_max": np.asarray(m.wrench_max).tolist(),
            },
            "lp": {"rows": int(self.num_rows), "status": LPStatus(int(self.lp.status)).name.lower(),
                   "iterations": int(self.lp.iterations)},
        }


def status_message(status: Status, solver: str = "highs") -> str:
    """`Status.message`, with not_converged's advice for the LP solver that ran
    (`solver`: its name): HiGHS has no iteration limit to raise."""
    if status is not Status.NOT_CONVERGED or solver != "highs":
        return status.message
    return ("HiGHS stopped without an optimum (numerical trouble): the LP's data may "
            "span too many orders of magnitude; check the case's units (SI) and values.")


class _StepClock:
    """Seconds per step of `solve` into a dict, each step ended by
    `block_until_ready` (so that device work is charged to the step that
    queued it); a no-op without a dict."""

    def __init__(self, seconds: dict | None):
        self.seconds, self.last = seconds, time.perf_counter()

    def step(self, name: str, *outputs):
        if self.seconds is None:
            return
        jax.block_until_ready(outputs)
        now = time.perf_counter()
        self.seconds[name] = self.seconds.get(name, 0.0) + now - self.last
        self.last = now


_precision = {"warned": False}


def warn_if_float32(solver=None) -> bool:
    """Warn once per process where jaxgrasp would compute in float32 unasked:
    JAX's x64 mode is off (then every array, and so every LP, is float32,
    whatever the solver) and the solver was not asked for float32
    (`dtype="float32"`). Returns whether it warned now."""
    if jax.config.jax_enable_x64 or _precision["warned"]:
        return False
    if str(getattr(solver, "dtype", None) or "") == "float32":
        return False
    _precision["warned"] = True
    warnings.warn(
        "jaxgrasp is computing in float32 because JAX's x64 mode is off: LP (29) is then "
        "built and solved to about 1e-6, and a status near rho* = 1 can flip. Run "
        "jax.config.update('jax_enable_x64', True) at the start of the program for "
        "float64 (the reference precision); to use float32 on purpose, pass a float32 "
        "solver (e.g. jaxgrasp.PDHG(dtype='float32')).", RuntimeWarning, stacklevel=3)
    return True


def solve(problem: GraspProblem, solver=None, warm_start: "GraspSolution | None" = None,
          *, lanes=None, step_seconds: dict | None = None) -> GraspSolution:
    """Solve LP (29) (or (6), by problem.formulation) for one grasp or a batch.

    problem: a GraspProblem; a batch has a leading axis on every leaf.
    solver: an LP solver (default: HiGHS, float64, the reference; or PDHG).
    warm_start: a previous GraspSolution of the same shape (a nearby LP, e.g.
      the last posture-search step): its primal-dual point starts the solver.
    Where the LP is not solved, phase 1 (`feasibility_lp`) measures how far the
    grasp is from friction-feasible; a positive violation is friction_infeasible.
    lanes: (B,) bool, the lanes of a batch to solve (default all); the others
      (padding, `family.solve_many`) are not solved and come back not_converged.
    step_seconds: a dict to receive the seconds of each step ("program",
      "solve", "phase 1", "readout", "status"), for benchmarks: every step
      then waits for the device, which costs the overlap of host and device.
    Returns a GraspSolution with a Status per grasp.

    Precision: float64 is the reference; with JAX's x64 mode off and no
    float32 solver asked for, the first call warns (`warn_if_float32`).
    """
    warn_if_float32(solver)
    clock = _StepClock(step_seconds)
    solver = HiGHS() if solver is None else solver
    batched = np.ndim(problem.rews) == 3
    program = (_build_batch if batched else _build_one)(problem)
    clock.step("program", program)
    valid = np.asarray(program.valid)
    feasible = np.asarray(program.friction_feasible)
    mask = valid & feasible
    if lanes is not None:
        mask = mask & np.asarray(lanes, bool).reshape(mask.shape)
    start = {}
    if warm_start is not None:
        start = {"x0": np.nan_to_num(np.asarray(warm_start.lp.x)),
                 "y0": np.nan_to_num(np.asarray(warm_start.lp.y))}
    chosen = lp_base.chosen(solver, program.lp)
    lp_solution = solver.solve(program.lp, mask=mask, **start)
    clock.step("solve", lp_solution)
    lp_status = np.asarray(lp_solution.status)
    violation = np.where(mask, 0.0, np.nan)
    retry = mask & (lp_status != LPStatus.OPTIMAL)
    if np.any(retry):
        violation = np.where(retry, phase_one(solver, program.lp, retry), violation)
    clock.step("phase 1")
    scale = 1.0 + np.asarray(_row_scale(program.lp.b))
    # On the program's devices (a solver may have sharded its batch over several).
    x = jax.device_put(jnp.asarray(lp_solution.x), program.lp.c.sharding)
    readout = (_read_batch if batched else _read_one)(problem, program, x)
    clock.step("readout", readout)
    status = np.asarray(grasp_status(valid, feasible, lp_status, np.asarray(readout.rho),
                                     violation, VIOLATION_TOL * scale, certificates=False),
                        dtype=np.int64)
    solved = np.isin(status, [Status.GRASPABLE, Status.CANNOT_GRASP])
    readout = _hide_unsolved(readout, jnp.asarray(solved))
    clock.step("status", readout)
    result = GraspSolution(status=status if batched else status.reshape(()),
                           violation=violation if batched else violation.reshape(()),
                           readout=readout, margins=program.margins, lp=lp_solution,
                           num_rows=np.full(np.shape(status), program.num_rows),
                           solver=getattr(chosen, "name", type(chosen).__name__.lower()))
    left = np.flatnonzero(np.atleast_1d((status == Status.NOT_CONVERGED) & mask))
    if (batched and left.size and getattr(solver, "settle", False)
            and not getattr(chosen, "answers_are_final", False)):
        # A batched solver's answer that phase 1 contradicts (a claimed
        # infeasibility where phase 1 finds the cones feasible): HiGHS decides.
        result = _settle_grasps(problem, result, left)
    return result


def _settle_grasps(problem: GraspProblem, result: GraspSolution, left) -> GraspSolution:
    """`result` with the grasps `left` (indices) solved again by HiGHS from scratch
    (program, LP, phase 1); their lanes are marked `settled`."""
    take = jnp.asarray(left)
    again = solve(jax.tree_util.tree_map(lambda a: jnp.take(jnp.asarray(a), take, axis=0),
                                         problem), solver=HiGHS())

    def put(whole, part):
        if whole is None:
            return None
        return jnp.asarray(whole).at[take].set(jnp.asarray(part, jnp.asarray(whole).dtype))

    status, violation = np.array(result.status), np.array(result.violation)
    status[left], violation[left] = np.asarray(again.status), np.asarray(again.violation)
    settled = np.zeros(status.shape, bool) if result.lp.settled is None else \
        np.array(result.lp.settled, bool)
    settled[left] = True
    lp = dataclasses.replace(result.lp, **{f: put(getattr(result.lp, f), getattr(again.lp, f))
                                           for f in ("x", "y", "objective", "status",
                                                     "iterations")}, settled=settled)
    readout = jax.tree_util.tree_map(put, result.readout, again.readout)
    return dataclasses.replace(result, status=status, violation=violation, lp=lp,
                               readout=readout)
