"""The whole batch pipeline, stage by stage, raced against HiGHS, MPAX and the batched IPM.

    python experiments/bench_pipeline.py [--sizes 1000 10000 100000 1000000]
        [--cases fpc3 fpc4 soft3] [--chunk 262144] [--highs-sample 256]
        [--mpax-max 100000] [--skip-mpax] [--skip-before] [--solvers LABEL ...] [--tag ""]

Postures: candidate grasps of the stand-in hand whose LP (29) is solvable
(`candidates.generate`: 3 fingers thumb/index/middle on the Table II cylinder,
or 4 with the ring finger on a 55 mm cylinder, which all four reach), each
copied and perturbed by N(0, --noise rad) per joint, so every lane has its own
contacts, Jacobians and LP. Per case and batch size B, after
compilation (each stage's time is the fastest of three calls after a warm-up
call, each solver's the fastest of --solver-repeats timed passes after an
untimed one, ended by jax.block_until_ready; for B
above --chunk the work runs in chunks and the times add up):

  contacts   posture -> contact points, normals, curvature, Jacobians, dJ/dq (MJX);
             and dJ/dq alone, closed form beside forward-mode AD (before)
  G, E       grasp matrix, pseudo-inverse, null basis E (`grasp.factor`: one
             Householder QR), beside the three SVDs it replaced
  margins    the uncertainty margins (8)-(28); and their Jacobian part (26) alone,
             beside it on every joint (before Contacts.chain) and with a library pinv
  LP         contacts -> the whole collapsed LP (29) (the GraspProblem, G, E, margins)
  solve      each LP solver on those LPs
  gradient   d rho*/dq (envelope theorem through the LP value, batched)
  end to end postures -> statuses and verified rho* (jaxgrasp.solve, with phase 1);
             then one chunk again under cProfile (the host functions by own time,
             and jaxgrasp's by cumulative time: where `solve` waits)

Solvers, side by side in the same run: HiGHS one LP at a time on this
machine's CPU (per-LP time from --highs-sample LPs), our PDHG in float64 and
float32 (with polish), our batched interior-point method in float64 and float32
(and in float64 with library linear algebra, `IPM(fused=False)`: jnp.linalg
Cholesky and dots where the default unrolls them, `dense.py`; and without the
active-set polish, whose cost that shows), and MPAX's
r2HPDHG vmapped (float64, eps 1e-6; up to --mpax-max LPs, its per-LP time is
reported as measured). Accuracy: max |rho - rho_HiGHS| / max(1, |rho_HiGHS|)
over the sample HiGHS solved, and the fraction of lanes whose LP status agrees.
Peak device memory from the device's memory_stats (where it reports them).
The floor: flops and bytes per PDHG iteration of the LP's shape, against the
card's peak rates (KNOWN_CARDS). Writes experiments/results/bench_pipeline_<platform><tag>.json
and prints a table.
"""

import argparse
import cProfile
import io
import json
import pathlib
import platform
import pstats
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from jaxgrasp.planning import candidates  # noqa: E402
from jaxgrasp.core import dense, grasp, margins, program
from jaxgrasp.paper import table2
from jaxgrasp.robot import contacts, objects
from jaxgrasp.robot import hand as hand_lib  # noqa: E402
from jaxgrasp.lp import IPM, PDHG, HiGHS, LPStatus  # noqa: E402
from jaxgrasp.lp import ipm as ipm_lib  # noqa: E402
from jaxgrasp.lp import fused as fused_lib  # noqa: E402
from jaxgrasp.lp.fused import FusedIPM  # noqa: E402
from jaxgrasp.lp.value import optimal_value  # noqa: E402
from jaxgrasp.solve import solve  # noqa: E402
from jaxgrasp.core.types import Status, filled_bounds, is_free  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "experiments"))
from bench_lp import mpax_solver  # noqa: E402

STARTED = time.perf_counter()  # the rows record their wall time since the start (device-call budgets)

# case: (contact model, fingers, object). Four fingertips of the stand-in do not reach
# the Table II cylinder together; the four-contact case uses a wider one.
TABLE2_OBJECT = "cylinder:r=0.038,h=0.025"
CASES = {"fpc3": ("fpc", (0, 1, 2), TABLE2_OBJECT),
         "fpc4": ("fpc", (0, 1, 2, 3), "cylinder:r=0.055,h=0.05"),
         "soft3": ("soft", (0, 1, 2), TABLE2_OBJECT)}
# Peak rates of cards (vendor data sheets): HBM bandwidth [B/s], FP64 and FP32 vector
# (non-tensor-core) [flop/s].
KNOWN_CARDS = {
    "H100 80GB HBM3": {"bandwidth": 3.35e12, "fp64": 33.5e12, "fp32": 66.9e12},
    "H100 PCIe": {"bandwidth": 2.0e12, "fp64": 25.6e12, "fp32": 51.2e12},
    "H200": {"bandwidth": 4.8e12, "fp64": 33.5e12, "fp32": 66.9e12},
}


class _IPMUnstagedPolish(IPM):
    """The IPM as it polished before the staged polish: every ratio on every lane."""

    def _finish_staged(self, lane):
        return ipm_lib._finish_batch(self, lane, self.polish_ratios)


class _IPMBoundRows(IPM):
    """The IPM as it solved free LPs before: with 2 n bound rows 0 <= 1 appended."""

    def solve(self, lp, mask=None, x0=None, y0=None, lower=None, upper=None):
        if is_free(lower, upper):
            lower, upper = filled_bounds(None, None, np.shape(lp.c), lp.A.dtype)
        return super().solve(lp, mask, x0, y0, lower, upper)


# The batched solvers raced (labels for --solvers).
SOLVERS = [("pdhg f64", PDHG()), ("pdhg f32", PDHG(dtype="float32")), ("ipm f64", IPM()),
           ("ipm f64 rounds of 8", IPM(round_iters=8)),
           ("ipm f64 rounds of 24", IPM(round_iters=24)),
           ("ipm f64 library-linalg", IPM(fused=False)), ("ipm f32", IPM(dtype="float32")),
           ("ipm f64 without polish", IPM(polish=False)),
           ("ipm f64 polish unstaged (before)", _IPMUnstagedPolish()),
           ("ipm f64 with bound rows (before)", _IPMBoundRows()),
           ("fused-ipm f64", FusedIPM()),
           ("fused-ipm f64 iterations only", FusedIPM(whole=False)),
           *((f"fused-ipm f64 block {b} warps {w}", FusedIPM(block=b, num_warps=w))
             for b in (1, 2, 4, 8, 16, 32, 64) for w in (1, 2, 4, 8))]


def card_peaks(device) -> dict | None:
    name = getattr(device, "device_kind", str(device))
    for key, peaks in KNOWN_CARDS.items():
        if key in name:
            return {"card": name, **peaks}
    return None


def base_postures(hand, obj, fingers, model, n=1024, seed=0):
    """Postures of the candidates whose LP (29) is solvable (graspable or over the
    torque limit) for these fingers, so that the benchmark LPs are mostly feasible."""
    result = candidates.generate(hand, obj, fingers, n, {"model": model}, seed=seed)
    solved = np.isin(np.asarray(result.solution.status), [Status.GRASPABLE, Status.CANNOT_GRASP])
    if not solved.any():  # e.g. four fingers on the small cylinder: take the reachable ones
        print(f"fingers {fingers}: no solvable candidate of {n}; using the reachable ones")
        solved = np.asarray(result.reachable)
    if not solved.any():
        raise SystemExit(f"no reachable candidate for fingers {fingers}")
    return np.asarray(result.q)[solved]


def contacts_fn(hand, obj, fingers, model):
    """Postures (B, nq) -> their Contacts (points, normals, Jacobians, dJ/dq), jitted."""

    @jax.jit
    def contacts_of(q):
        return jax.vmap(lambda qi: contacts.posture_contacts(hand, qi, obj, fingers, model)
                        .contacts)(q)

    return contacts_of


def device_record(device) -> dict:
    """The device and host a benchmark ran on, for its JSON."""
    return {"device": str(device), "device_kind": getattr(device, "device_kind", None),
            "platform": device.platform, "host": platform.node()}


def postures(base, size, noise, seed=1):
    rng = np.random.default_rng(seed)
    return base[np.arange(size) % len(base)] + rng.normal(0.0, noise, (size, base.shape[1]))


# Timed calls per stage after the warm-up; the fastest counts (the machines are noisy).
STAGE_REPEATS = 3


def timed(fn, *args):
    """(output, seconds of the fastest of STAGE_REPEATS calls after one that
    compiles and warms up)."""
    jax.block_until_ready(fn(*args))
    best = np.inf
    for _ in range(STAGE_REPEATS):
        start = time.perf_counter()
        out = fn(*args)
        jax.block_until_ready(out)
        best = min(best, time.perf_counter() - start)
    return out, best


def chunked(fn, tree, chunk):
    """fn over the rows of a pytree in chunks of `chunk` rows (one compiled shape,
    the last chunk padded): (outputs, seconds)."""
    size = jax.tree_util.tree_leaves(tree)[0].shape[0]
    outs, seconds = [], 0.0
    for start in range(0, size, chunk):
        part, real = _pad(tree, start, chunk, size)
        out, s = timed(fn, part)
        outs.append(jax.tree_util.tree_map(lambda a: a[:real], out))
        seconds += s
    return jax.tree_util.tree_map(lambda *a: jnp.concatenate(a), *outs), seconds


def peak_memory(device):
    try:
        stats = device.memory_stats() or {}
    except Exception:  # noqa: BLE001 - CPU devices report none
        return None
    return stats.get("peak_bytes_in_use")


def floor(lp_shape, iterations, peaks, dtype_bytes, method="pdhg"):
    """Flops and bytes of one iteration of one LP (m x n) and the LPs/s floor.

    PDHG: an iteration is A x and A^T y (2 m n multiply-adds each) plus O(m + n)
    vector work (projections, the Halpern average: about 10 (m + n) flops); it
    reads A twice when A does not stay on chip (2 m n words) and the vectors
    (about 6 (m + n) words).
    IPM (Mehrotra): the normal matrix A^T D A (m n^2 multiply-adds), its Cholesky
    (n^3 / 3), and about 6 products with A or A^T for the predictor and corrector
    right-hand sides and steps (12 m n flops); it reads A about 7 times."""
    m, n = lp_shape
    if method.startswith(("ipm", "fused-ipm")):
        flops = 2 * m * n * n + n ** 3 // 3 + 12 * m * n + 20 * m
        words = 7 * m * n + 10 * (m + n)
    else:
        flops = 4 * m * n + 10 * (m + n)
        words = 2 * m * n + 6 * (m + n)
    out = {"flops_per_iteration": flops, "bytes_per_iteration": words * dtype_bytes,
           "iterations_median": iterations,
           "flops_per_solve": flops * iterations, "bytes_per_solve": words * dtype_bytes * iterations}
    if method == "fused-ipm-iterations":
        # The iteration kernel reads A, b, c and the start once and writes the
        # iterate once: (m n + 2 m + n) words in, (3 m + 2 n) out.
        out["bytes_per_solve"] = (m * n + 5 * m + 3 * n) * dtype_bytes
    elif method == "fused-ipm":
        # The whole-solve kernel reads A, b, c and a flag once, (m n + m + n + 1)
        # words, and writes x, y and 8 results, (m + n + 8); besides the
        # iterations it scales (10 Ruiz passes and one more, about 4 m n flops
        # each) and polishes once (the Gram matrix, m n^2; about 10 products
        # with A or A^T, 20 m n; and the n x n pseudo-inverse, about 40 n^3).
        out["bytes_per_solve"] = (m * n + 2 * (m + n) + 9) * dtype_bytes
        out["flops_per_solve"] += 11 * 4 * m * n + 2 * m * n * n + 20 * m * n + 40 * n ** 3
    if peaks:
        key = "fp64" if dtype_bytes == 8 else "fp32"
        out["lps_per_s_compute_floor"] = peaks[key] / out["flops_per_solve"]
        out["lps_per_s_memory_floor"] = peaks["bandwidth"] / out["bytes_per_solve"]
        out["lps_per_s_floor"] = min(out["lps_per_s_compute_floor"],
                                     out["lps_per_s_memory_floor"])
    return out


def accuracy(solution, reference, sample):
    ref_ok = np.asarray(reference.status) == 0
    rho = np.asarray(solution.objective, float)[:sample]
    ref = np.asarray(reference.objective, float)
    err = np.abs(rho - ref) / np.maximum(1.0, np.abs(ref))
    agree = np.mean(np.asarray(solution.status)[:sample] == np.asarray(reference.status))
    return (float(np.nanmax(np.where(ref_ok, err, 0.0))) if ref_ok.any() else None,
            float(agree))


def run_case(name, hand, sizes, args, rows, save, device):
    model, fingers, spec = CASES[name]
    obj = objects.parse_object_spec(spec)
    base = base_postures(hand, obj, fingers, model)
    settings = {"model": model}

    contacts_of = contacts_fn(hand, obj, fingers, model)
    tip_local = jnp.asarray(np.random.default_rng(2).normal(scale=0.01, size=(hand.num_fingers, 3)))
    jacobian_dq = jax.jit(jax.vmap(lambda qi: hand_lib.point_jacobian_dq(hand, qi, tip_local)))
    jacobian_dq_ad = jax.jit(jax.vmap(jax.jacfwd(
        lambda qi: hand_lib.point_jacobians(hand, qi, tip_local)[0])))

    def problem_of(c):
        return contacts.grasp_problem(c, hand, batch=c.position.shape[0], **settings)

    ge = jax.jit(jax.vmap(program.grasp_terms))
    ge_svd = jax.jit(jax.vmap(grasp_terms_svd))
    def jacobian_margin_of(p, chain):
        return margins.jacobian_uncertainty(p.contacts.jacobian, p.contacts.jacobian_dq,
                                            p.contacts.joint_mask, chain, p.p_max_object,
                                            p.p_max_finger)

    jacobian_margin = jax.jit(jax.vmap(lambda p: jacobian_margin_of(p, p.contacts.chain)))
    # Every joint as the chain: (26) as computed before `Contacts.chain`.
    jacobian_margin_all = jax.jit(jax.vmap(lambda p: jacobian_margin_of(
        p, jnp.broadcast_to(jnp.arange(p.contacts.num_joints), p.contacts.joint_mask.shape))))
    jacobian_margin_library = jax.jit(jax.vmap(jacobian_uncertainty_library_pinv))
    margin = jax.jit(jax.vmap(lambda p: margins.compute_margins(p, program.grasp_terms(p)[0])))
    assemble = jax.jit(jax.vmap(program.build_program))

    @jax.jit
    def lp_of(c):
        return assemble(problem_of(c)).lp

    ipm = dict(SOLVERS)["ipm f64"]  # the gradient's and end to end's reference

    def rho(qi):
        c = contacts.posture_contacts(hand, qi, obj, fingers, model).contacts
        return optimal_value(program.build_program(contacts.grasp_problem(c, hand, **settings,
                                                                          with_stiffness=False)).lp, ipm)

    gradient = jax.jit(jax.vmap(jax.grad(rho)))
    # Traced under `dense.derivatives_through_sweeps`: reverse mode through the Jacobi sweeps.
    gradient_plain_norm = jax.jit(jax.vmap(jax.grad(rho)))

    solvers = [(label, solver) for label, solver in SOLVERS if label in args.solvers]
    if "ipm f64" not in dict(solvers):
        solvers.append(("ipm f64", ipm))  # the gradient and the end-to-end reference
    for size in sizes:
        q = postures(base, size, args.noise)
        chunk = min(size, args.chunk)
        row = {"case": name, "model": model, "contacts": len(fingers), "object": spec,
               "base_postures": len(base), "batch": size,
               "chunk": chunk, "stages_s": {}, "solvers": []}
        c, row["stages_s"]["contacts"] = chunked(contacts_of, jnp.asarray(q), chunk)
        q_sub = jnp.asarray(q[:chunk])
        _, t = timed(jacobian_dq, q_sub)
        row["stages_s"]["contacts: dJ/dq (closed form)"] = t * size / len(q_sub)
        if not args.skip_before:
            _, t = timed(jacobian_dq_ad, q_sub)
            row["stages_s"]["contacts: dJ/dq by forward-mode AD (before)"] = t * size / len(q_sub)
        problem = problem_of(c)
        sub = jax.tree_util.tree_map(lambda a: a[:chunk], problem)
        _, t = timed(ge, sub)
        row["stages_s"]["G, E"] = t * size / chunk
        if not args.skip_before:
            _, t = timed(ge_svd, sub)
            row["stages_s"]["G, E by three SVDs (before grasp.factor)"] = t * size / chunk
        _, t = timed(margin, sub)
        row["stages_s"]["margins (with G+)"] = t * size / chunk
        _, t = timed(jacobian_margin, sub)
        row["stages_s"]["margins: Jacobian part (26)"] = t * size / chunk
        if not args.skip_before:
            _, t = timed(jacobian_margin_all, sub)
            row["stages_s"]["margins: Jacobian part (26), every joint (before Contacts.chain)"] = (
                t * size / chunk)
            _, t = timed(jacobian_margin_library, sub)
            row["stages_s"]["margins: Jacobian part (26), library pinv (before "
                            "dense.pseudo_inverse)"] = t * size / chunk
        lp, row["stages_s"]["LP (with G, E, margins)"] = chunked(lp_of, c, chunk)
        row["lp_shape"] = list(lp.A.shape[1:])
        sample = min(size, args.highs_sample)
        head = jax.tree_util.tree_map(lambda a: np.asarray(a[:sample]), lp)
        start = time.perf_counter()
        reference = HiGHS().solve(head)
        highs_per_lp = (time.perf_counter() - start) / sample
        row["solvers"].append({"solver": "highs (CPU, one LP at a time)",
                               "time_per_lp_s": highs_per_lp, "lps_per_s": 1.0 / highs_per_lp,
                               "max_rel_error": 0.0, "status_agreement": 1.0,
                               "measured_on": sample})
        candidates_solvers = list(solvers)
        if not args.skip_mpax and size <= args.mpax_max:
            candidates_solvers.append(("mpax r2HPDHG f64 eps 1e-6 (vmap)", None))
        for label, solver in candidates_solvers:
            fn = mpax_solver(1e-6) if solver is None else solver.solve
            try:
                solution, seconds = _solve_chunked(fn, lp, chunk, args.solver_repeats)
            except Exception as e:  # noqa: BLE001 - e.g. a kernel that does not compile here
                message = f"{type(e).__name__}: {str(e).splitlines()[0][:300]}"
                row["failed"] = row.get("failed", {}) | {label: message}
                print(f"{name} B={size:>8} {label:34s} failed: {message}", flush=True)
                continue
            err, agree = accuracy(solution, reference, sample)
            iterations = np.asarray(solution.iterations)
            entry = {"solver": label, "time_per_lp_s": seconds / size, "lps_per_s": size / seconds,
                     "max_rel_error": err, "status_agreement": agree,
                     "iterations_median": float(np.median(iterations)),
                     "iterations_max": int(iterations.max()), "x_highs": highs_per_lp * size / seconds,
                     "lanes_not_converged": int(np.sum(np.asarray(solution.status)
                                                       == LPStatus.NOT_CONVERGED))}
            if solver is not None:
                entry["floor"] = floor(row["lp_shape"], float(np.median(iterations)),
                                       card_peaks(device), 8 if "f64" in label else 4,
                                       "fused-ipm-iterations" if "iterations only" in label
                                       else label.split()[0])
            if isinstance(solver, IPM):
                entry["steps_s"] = ipm_steps(solver, jax.tree_util.tree_map(
                    lambda a: a[:chunk], lp), size / chunk)
                print("  " + label + ": " + ", ".join(f"{k} {v:.4f} s"
                                                      for k, v in entry["steps_s"].items()))
            row["solvers"].append(entry)
            print(f"{name} B={size:>8} {label:34s} {size / seconds:12.0f} LPs/s  err {err}  "
                  f"status {agree:.3f}", flush=True)
        grad_q = q[:min(chunk, args.gradient_max)]
        _, t = timed(gradient, jnp.asarray(grad_q))
        row["stages_s"]["gradient d rho/dq (IPM, per posture x B)"] = t * size / len(grad_q)
        if not args.skip_before:
            with dense.derivatives_through_sweeps():
                _, t = timed(gradient_plain_norm, jnp.asarray(grad_q))
            row["stages_s"]["gradient d rho/dq, norms differentiated through Jacobi (before)"] = (
                t * size / len(grad_q))
        # End to end: the fastest solver at the accuracy target (on HiGHS's sample)
        # that leaves no more lanes unconverged in the whole batch than the IPM.
        reference_unconverged = next(s["lanes_not_converged"] for s in row["solvers"]
                                     if s["solver"] == "ipm f64")
        fastest = min((s for s in row["solvers"] if s["solver"].startswith(("pdhg", "ipm", "fused-ipm"))
                       and (s["max_rel_error"] or 0) <= 1e-6 and s["status_agreement"] == 1.0
                       and s["lanes_not_converged"] <= reference_unconverged),
                      key=lambda s: s["time_per_lp_s"], default=None)
        if fastest is not None:
            solver = dict(solvers)[fastest["solver"]]

            def whole(qc):
                return solve(problem_of(contacts_of(qc)), solver=solver)

            # Two passes over the chunks, the second timed: each chunk has its own
            # compaction buckets (sub-batch sizes), and a size not seen before is a
            # compilation, so the first pass is timed apart ("with compilations").
            parts = [_pad(jnp.asarray(q), start, chunk, size) for start in range(0, size, chunk)]
            passes, outs = _passes(whole, parts, 2, lambda out: np.asarray(out.status))
            seconds = passes[1]
            statuses = [np.asarray(out.status)[:real] for out, real in outs]
            # Where one chunk's time goes: each step waits for the device before
            # the next starts (so the sum exceeds the overlapped end-to-end time).
            first = parts[0][0]
            breakdown = {}
            t0 = time.perf_counter()
            problem_first = problem_of(jax.block_until_ready(contacts_of(first)))
            breakdown["contacts and problem"] = time.perf_counter() - t0
            solve(problem_first, solver=solver, step_seconds=breakdown)
            row["end_to_end_steps_s"] = breakdown
            print("  end to end by step (one chunk): " + ", ".join(
                f"{k} {v:.4f} s" for k, v in breakdown.items()), flush=True)
            profile = cProfile.Profile()
            profile.enable()
            whole(first).status
            profile.disable()
            text = io.StringIO()
            pstats.Stats(profile, stream=text).sort_stats("tottime").print_stats(14)
            row["end_to_end_profile"] = [line for line in text.getvalue().splitlines()
                                         if line.strip()][-16:]
            text = io.StringIO()  # where the chunk's time goes, step by step of `solve`
            pstats.Stats(profile, stream=text).sort_stats("cumulative").print_stats("jaxgrasp", 24)
            row["end_to_end_profile_cumulative"] = [line for line in text.getvalue().splitlines()
                                                    if line.strip()][-26:]
            print("\n".join(row["end_to_end_profile"] + row["end_to_end_profile_cumulative"]),
                  flush=True)
            row["end_to_end"] = {"solver": fastest["solver"], "seconds": seconds,
                                 "postures_per_s": size / seconds,
                                 "seconds_first_pass_with_compilations": passes[0],
                                 "statuses": {int(k): int(v) for k, v in zip(
                                     *np.unique(np.concatenate(statuses), return_counts=True))}}
        row["peak_memory_bytes"] = peak_memory(device)
        row["wall_s_since_start"] = time.perf_counter() - STARTED
        rows.append(row)
        save()
        print(format_row(row), flush=True)


def jacobian_uncertainty_library_pinv(problem):
    """(26) as `margins.jacobian_uncertainty` computed it before
    `dense.pseudo_inverse` (a batched library SVD per contact) and
    `Contacts.chain` (every joint), for the side-by-side timing."""
    c = problem.contacts
    pinv = jnp.linalg.pinv(c.jacobian[:, :3, :])
    products = jnp.einsum("cakl,clb->ckab", c.jacobian_dq, pinv)
    bound = jax.vmap(jax.vmap(dense.spectral_norm))(products) * problem.p_max_object
    return (bound + problem.p_max_finger) * c.joint_mask


def grasp_terms_svd(problem):
    """G+, E and the rank flag as the pipeline computed them before `grasp.factor`
    (three SVDs of G), for the side-by-side timing."""
    G = grasp.grasp_matrix(problem.contacts.position, problem.contacts.normal, problem.model)
    s = jnp.linalg.svd(G, compute_uv=False)
    E = jnp.linalg.svd(G, full_matrices=True)[2][G.shape[0]:].T
    return jnp.linalg.pinv(G), E, s[-1] > grasp.RANK_RTOL * s[0]


def _pad(tree, start, chunk, size):
    """Rows start:start+chunk of every leaf, the last chunk padded by repeating its
    last row (one compiled shape); and the number of real rows."""
    real = min(chunk, size - start)

    def take(a):
        part = a[start:start + real]
        return part if real == chunk else jnp.concatenate(
            [part, jnp.repeat(part[-1:], chunk - real, axis=0)])
    return jax.tree_util.tree_map(take, tree), real


def _passes(fn, parts, passes, ready):
    """`passes` passes of fn over the padded chunks `parts` ((chunk, real)
    pairs), each call ended by `ready(out)`: (seconds of each pass, the last
    pass's (out, real) pairs)."""
    seconds = []
    for _ in range(passes):
        outs, total = [], 0.0
        for part, real in parts:
            start = time.perf_counter()
            out = fn(part)
            ready(out)
            total += time.perf_counter() - start
            outs.append((out, real))
        seconds.append(total)
    return seconds, outs


def ipm_steps(solver, lp, scale):
    """Seconds of an IPM's (or the fused IPM's) steps on one chunk of LPs,
    times `scale` (chunks per batch), each the fastest of STAGE_REPEATS after
    a warm-up: the start (Ruiz scaling, the starting point), the iterations
    (the rounds, or the fused kernel), and the staged polish; for the fused
    IPM's whole-solve kernel, the kernel and the polish retries after it."""
    mask = jnp.ones(lp.c.shape[0], bool)
    if isinstance(solver, FusedIPM) and solver.whole:
        block, interpret = solver._launch(*lp.A.shape[1:], lp.c.shape[0])
        _, kernel = timed(lambda: fused_lib.solve_whole(
            solver, lp, mask, block=block, num_warps=solver.num_warps, interpret=interpret))
        _, total = timed(lambda: solver.solve(lp))
        return {"kernel (whole solve)": kernel * scale,
                "polish retries and host check": max(total - kernel, 0.0) * scale}
    lane, start = timed(lambda: ipm_lib._start_batch(solver, lp, None, None, mask))
    done, iterate = timed(lambda: solver._iterate(lane))
    _, finish = timed(lambda: solver._finish_staged(done))
    return {"start": start * scale, "iterations": iterate * scale, "polish": finish * scale}


def _solve_chunked(fn, lp, chunk, repeats=1):
    """fn over the LPs in padded chunks: every chunk runs once untimed (the
    compilations of its compaction buckets), then all are timed, `repeats`
    times over; the fastest pass counts."""
    size = lp.c.shape[0]
    parts = [_pad(lp, start, chunk, size) for start in range(0, size, chunk)]
    seconds, outs = _passes(fn, parts, 1 + repeats, lambda out: jax.block_until_ready(out.objective))
    merged = type("Merged", (), {})()
    for key in ("objective", "status", "iterations"):
        setattr(merged, key, np.concatenate([np.asarray(getattr(o, key))[:r] for o, r in outs]))
    return merged, min(seconds[1:])


def format_row(row) -> str:
    lines = [f"{row['case']} B={row['batch']} LP {row['lp_shape']} peak memory "
             f"{row['peak_memory_bytes']} ({row['wall_s_since_start']:.0f} s since the start)"]
    for stage, seconds in row["stages_s"].items():
        lines.append(f"  {stage:44s} {seconds:10.4f} s  {row['batch'] / max(seconds, 1e-12):14.0f} /s")
    for s in row["solvers"]:
        err = "-" if s["max_rel_error"] is None else f"{s['max_rel_error']:.1e}"
        floor_rate = s.get("floor", {}).get("lps_per_s_floor")
        of_floor = f"  {s['lps_per_s'] / floor_rate:.2%} of floor" if floor_rate else ""
        lines.append(f"  {s['solver']:44s} {s['lps_per_s']:14.0f} LPs/s  x HiGHS "
                     f"{s.get('x_highs', 1.0):8.1f}  err {err}  status {s['status_agreement']:.3f}"
                     f"{of_floor}")
    if "end_to_end" in row:
        e = row["end_to_end"]
        lines.append(f"  end to end ({e['solver']}) {e['seconds']:.3f} s = "
                     f"{e['postures_per_s']:.0f} postures/s (first pass, with compilations: "
                     f"{e.get('seconds_first_pass_with_compilations', float('nan')):.3f} s)")
    return "\n".join(lines)


def main():
    from jaxgrasp.runtime.programs import enable_cache

    enable_cache()  # the program cache (README): $JAXGRASP_CACHE or ~/.cache/jaxgrasp
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[1000, 10000, 100000, 1000000])
    parser.add_argument("--cases", nargs="+", default=["fpc3", "fpc4", "soft3"], choices=CASES)
    parser.add_argument("--chunk", type=int, default=262144)
    parser.add_argument("--solver-repeats", type=int, default=1,
                        help="timed passes per solver after the untimed one; the fastest counts")
    parser.add_argument("--highs-sample", type=int, default=256)
    parser.add_argument("--mpax-max", type=int, default=100000)
    parser.add_argument("--gradient-max", type=int, default=65536)
    parser.add_argument("--noise", type=float, default=0.001,
                        help="posture noise per joint [rad] around the base candidates")
    parser.add_argument("--skip-mpax", action="store_true")
    parser.add_argument("--skip-before", action="store_true",
                        help="time only the current stages, not the '(before)' variants beside them")
    parser.add_argument("--solvers", nargs="+",
                        default=[label for label, _ in SOLVERS if " block " not in label],
                        choices=[label for label, _ in SOLVERS], metavar="LABEL",
                        help="batched solvers to race (default all but the fused kernel's block sweep; all: "
                        + ", ".join(repr(label) for label, _ in SOLVERS) + ")")
    parser.add_argument("--tag", default="")
    args = parser.parse_args()
    device = jax.devices()[0]
    path = ROOT / "experiments" / "results" / f"bench_pipeline_{device.platform}{args.tag}.json"
    hand = table2.standin_hand()
    rows = []

    def save():
        path.write_text(json.dumps({
            **device_record(device), "cpu": platform.processor(),
            "peaks": card_peaks(device), "command": " ".join(sys.argv), "rows": rows}, indent=1))

    for name in args.cases:
        run_case(name, hand, args.sizes, args, rows, save, device)
    print(f"wrote {path.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
