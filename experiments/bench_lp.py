"""Benchmark the LP solvers on batches of Table II grasp LPs; JSON + a printed table.

    python experiments/bench_lp.py [--sizes 256 1024 4096] [--models fpc soft]
                                   [--highs-sample 256] [--skip-mpax]

The LPs are the Table II grasp (38 mm cylinder, table2.table2_problem: the
stand-in hand since v0.2; the results of v0.1 in the README used a provisional
3-finger, 9-joint hand) with random
loads (0.2-3 N), CM boxes (0-10 mm) and P_max (0-4 mm): LP (29), collapsed.
For each size, in one run: PDHG float64 and float32 with and without polish,
the batched IPM (float64), MPAX r2HPDHG vmapped (eps 1e-6), and HiGHS one LP
at a time (timed on --highs-sample LPs, the per-LP time applies to any size).
Times are per LP after compilation (the second of two identical calls);
compile time = first call - second call. Accuracy: max |rho - rho_HiGHS| /
max(1, |rho_HiGHS|) on the LPs HiGHS solved in the sample, and the fraction
of lanes whose LP status matches HiGHS. Output: experiments/results/bench_lp_<host>.json.
"""

import argparse
import json
import pathlib
import platform
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from jaxgrasp.core import rews  # noqa: E402
from jaxgrasp.paper import table2
from jaxgrasp.lp import IPM, PDHG, HiGHS  # noqa: E402
from jaxgrasp.core.program import build_program  # noqa: E402
from jaxgrasp.core.types import LP  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[1]


def grasp_lps(model, size, seed=0):
    """`size` Table II LPs (29) with random load, CM box and P_max, built in one vmap."""
    base = table2.table2_problem(model, "uncertain")
    rng = np.random.default_rng(seed)
    loads = rng.uniform(0.2, 3.0, size)
    boxes = np.stack([rng.uniform(0, 0.01, size), np.zeros(size), rng.uniform(0, 0.01, size)], 1)
    vertices = jax.vmap(lambda w, box: rews.load_vertices(w, jnp.array([0.0, -1.0, 0.0]), box))(
        jnp.asarray(loads), jnp.asarray(boxes))
    p_max = jnp.asarray(rng.uniform(0.0, 0.004, size))
    batch = jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (size,) + jnp.shape(a)), base)
    batch = batch.replace(rews=vertices, p_max_object=p_max, p_max_finger=p_max)
    return jax.jit(jax.vmap(build_program))(batch).lp


def timed(fn):
    start = time.perf_counter()
    out = fn()
    jax.block_until_ready(out.objective)
    return out, time.perf_counter() - start


def run_solver(name, solve_fn, lp, reference, sample):
    first_out, first = timed(lambda: solve_fn(lp))
    out, second = timed(lambda: solve_fn(lp))
    size = lp.c.shape[0]
    status = np.asarray(out.status)[:sample]
    ref_status = np.asarray(reference.status)
    ok = ref_status == 0
    rho = np.asarray(out.objective, dtype=np.float64)[:sample]
    err = np.abs(rho - np.asarray(reference.objective)) / np.maximum(1, np.abs(np.asarray(reference.objective)))
    iterations = np.asarray(out.iterations)
    return {
        "solver": name, "batch": size, "time_per_lp_s": second / size, "total_s": second,
        "compile_s": max(first - second, 0.0),
        "iterations_median": float(np.median(iterations)), "iterations_max": int(iterations.max()),
        "iterations_p99": float(np.percentile(iterations, 99)),
        "max_rel_error": float(np.nanmax(np.where(ok, err, 0.0))) if ok.any() else None,
        "status_agreement": float(np.mean(status == ref_status)),
        "polished_fraction": None if out.polished is None else float(np.mean(np.asarray(out.polished))),
    }


def mpax_solver(eps):
    from mpax import create_lp, r2HPDHG

    solver = r2HPDHG(eps_abs=eps, eps_rel=eps, verbose=False, iteration_limit=20000)

    def one(c, A, b):
        n = c.shape[0]
        problem = create_lp(c, jnp.zeros((0, n)), jnp.zeros((0,)), -A, -b,
                            jnp.full(n, -jnp.inf), jnp.full(n, jnp.inf), use_sparse_matrix=False)
        result = solver.optimize(problem)
        return result.primal_solution, result.primal_objective, result.iteration_count, \
            result.termination_status

    batched = jax.jit(jax.vmap(one))

    def solve(lp):
        x, obj, it, term = batched(lp.c, lp.A, lp.b)
        # MPAX's TerminationStatus: OPTIMAL 2, PRIMAL_INFEASIBLE 3, DUAL_INFEASIBLE 4;
        # ours (LPStatus): 0, 1, 2, and 3 for anything else (not converged).
        status = jnp.select([term == 2, term == 3, term == 4], [0, 1, 2], 3)
        return _Result(objective=obj, status=status, iterations=it, polished=None)

    return solve


class _Result:
    def __init__(self, **kw):
        self.__dict__.update(kw)


def main():
    from jaxgrasp.runtime.programs import enable_cache

    enable_cache()  # the program cache (README): $JAXGRASP_CACHE or ~/.cache/jaxgrasp
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[256, 1024, 4096])
    parser.add_argument("--models", nargs="+", default=["fpc", "soft"])
    parser.add_argument("--highs-sample", type=int, default=256)
    parser.add_argument("--skip-mpax", action="store_true")
    parser.add_argument("--tag", default="", help="suffix of the output file name")
    args = parser.parse_args()
    device = jax.devices()[0]
    path = ROOT / "experiments" / "results" / f"bench_lp_{device.platform}{args.tag}.json"
    rows = []

    def save():  # after every row: an interrupted run keeps what it measured
        out = {"device": str(device), "platform": device.platform, "host": platform.node(),
               "processor": platform.processor(), "command": " ".join(sys.argv), "rows": rows}
        path.write_text(json.dumps(out, indent=1))

    for model in args.models:
        for size in args.sizes:
            lp = grasp_lps(model, size)
            sample = min(size, args.highs_sample)
            sub = jax.tree_util.tree_map(lambda a: a[:sample], lp)
            start = time.perf_counter()
            reference = HiGHS().solve(sub)
            highs_time = (time.perf_counter() - start) / sample
            rows.append({"model": model, "solver": "highs (one LP at a time)", "batch": size,
                         "time_per_lp_s": highs_time, "total_s": highs_time * size,
                         "compile_s": 0.0, "iterations_median": float(np.median(reference.iterations)),
                         "iterations_max": int(np.max(reference.iterations)),
                         "iterations_p99": float(np.percentile(reference.iterations, 99)),
                         "max_rel_error": 0.0, "status_agreement": 1.0, "polished_fraction": None,
                         "lp_shape": list(lp.A.shape[1:])})
            save()
            solvers = [
                ("pdhg f64 polish", PDHG().solve),
                ("pdhg f64 no polish", PDHG(polish=False, crossover=False, eps_abs=1e-7,
                                            eps_rel=1e-7).solve),
                ("pdhg f32 polish", PDHG(dtype="float32").solve),
                ("pdhg f32 no polish", PDHG(dtype="float32", polish=False, crossover=False,
                                            eps_abs=1e-5, eps_rel=1e-5).solve),
                ("ipm f64 polish", IPM().solve),
            ]
            if not args.skip_mpax:
                solvers.append(("mpax r2HPDHG f64 eps 1e-6 (vmap)", mpax_solver(1e-6)))
            for name, fn in solvers:
                row = run_solver(name, fn, lp, reference, sample)
                row.update(model=model, lp_shape=list(lp.A.shape[1:]))
                rows.append(row)
                save()
                print(f"{model:5} B={size:6} {name:34} {row['time_per_lp_s'] * 1e6:10.1f} us/LP "
                      f"err {row['max_rel_error']} status {row['status_agreement']:.3f}", flush=True)
    print()
    print(format_table(rows))
    print(f"\nwrote {path.relative_to(ROOT)}")


def format_table(rows):
    head = (f"{'model':6}{'B':>7}  {'solver':34}{'us/LP':>10}{'x HiGHS':>9}{'compile s':>10}"
            f"{'it med':>8}{'it max':>8}{'max rel err':>13}{'status':>8}")
    lines = [head, "-" * len(head)]
    highs = {(r["model"], r["batch"]): r["time_per_lp_s"] for r in rows if r["solver"].startswith("highs")}
    for r in rows:
        speed = highs[(r["model"], r["batch"])] / r["time_per_lp_s"]
        err = "-" if r["max_rel_error"] is None else f"{r['max_rel_error']:.1e}"
        lines.append(f"{r['model']:6}{r['batch']:>7}  {r['solver']:34}{r['time_per_lp_s'] * 1e6:>10.1f}"
                     f"{speed:>9.1f}{r['compile_s']:>10.1f}{r['iterations_median']:>8.0f}"
                     f"{r['iterations_max']:>8d}{err:>13}{r['status_agreement']:>8.3f}")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
