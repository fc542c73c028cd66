"""First calls: what a new setting or a new batch shape costs (compilations and seconds).

    python experiments/bench_first_call.py [--parts search solve sensitivity] [--trees PATH ...]
        [--repeats 1] [--tag ""]

A research notebook changes a setting and calls again; a call that meets a new
static value or a new shape compiles. Each worker is a fresh process (fresh
compilation caches) that imports jaxgrasp from one of --trees (default: this
checkout; a `git worktree` of an older commit gives a "before" column, run side
by side, the trees alternating, --repeats times) and runs:
- search: `search.search` of 4 postures of the stand-in around the Table II one
  (60 steps), the same again, then with a new target and step limit, a new load,
  a new mu_s and new P_max (`SearchSettings`, `problem_settings`);
- solve: `jaxgrasp.solve` of 64, then 256 stand-in grasps (FPC, three
  contacts, postures around the Table II one, 0.03 rad per joint, mu_s drawn
  from [0.1, 0.4], so that some need phase 1: 25 of the 256 are
  friction-infeasible), with the PDHG and with the IPM, each twice, with the
  seconds of its steps (`step_seconds`: solve, phase 1);
- sensitivity: what `jaxgrasp solve configs/cases/table2_all.jsonl --sensitivity`
  runs (`cli.cases.solve_all` of the four Table II cases, HiGHS): without, then with
  the sensitivities, then with them again. Its "rho" is rho* followed by every
  derivative, flattened (so that trees must agree on them too).
Reported per call: seconds, backend compilations (jax.monitoring) and their
seconds, and the results (rho* and statuses must agree between trees). Writes
experiments/results/bench_first_call_<platform><tag>.json and prints a table.

Its processes run without the program cache (`jaxgrasp.enable_cache`): what
it measures is compilation.
"""

import argparse
import json
import os
import pathlib
import subprocess
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "experiments"))
from bench_compaction import COMPILE_EVENT, compare  # noqa: E402 (imports no JAX)

PARTS = ("search", "solve", "sensitivity")


def worker(part):
    """One process: the part's calls as a JSON line on stdout."""
    import bench_pipeline as bench  # float64 on
    import jax
    import numpy as np

    import jaxgrasp
    from jaxgrasp.robot import contacts
    from jaxgrasp.planning import search
    from jaxgrasp.paper import table2

    compiles = []
    jax.monitoring.register_event_duration_secs_listener(
        lambda event, seconds, **_: compiles.append(seconds) if event == COMPILE_EVENT else None)
    hand, obj = table2.standin_hand(), table2.cylinder()
    fingers = (0, 1, 2)
    q = np.asarray(hand.mj.key("table2").qpos)
    calls = []

    def call(name, fn):
        before, start = len(compiles), time.perf_counter()
        out = fn()
        calls.append({"call": name, "seconds": time.perf_counter() - start,
                      "compilations": len(compiles) - before,
                      "compile_seconds": float(sum(compiles[before:])), **out})

    if part == "search":
        q0 = q + np.random.default_rng(0).normal(0.0, 0.01, (4, q.size))
        q0[0] = q
        base = {"model": "fpc", "load": 1.8}
        runs = [("first (load 1.8 N, 60 steps)", base, {}), ("the same again", base, {}),
                ("target 1.2, 20 steps", base, {"target": 1.2, "steps": 20}),
                ("load 1.0 N", {**base, "load": 1.0}, {}),
                ("mu_s 0.5", {**base, "mu_s": 0.5}, {}),
                ("P_max 1 mm", {**base, "p_max_object": 0.001, "p_max_finger": 0.001}, {})]
        for name, settings, options in runs:
            def run(settings=settings, options=options):
                options = {"steps": 60, **options}
                r = search.search(hand, obj, fingers, q0, settings, search.SearchSettings(**options))
                return {"rho": np.asarray(r.verified.rho).tolist(),
                        "status": np.asarray(r.verified.status).tolist()}
            call(name, run)
    elif part == "sensitivity":
        from jaxgrasp.cli import cases as cli_cases
        from jaxgrasp.io.case import decode, parse_case
        from jaxgrasp.lp import HiGHS

        lines = (ROOT / "configs" / "cases" / "table2_all.jsonl").read_text().splitlines()
        problems = [parse_case(decode(line)) for line in lines if line.strip()]
        for name, flag in (("solve, no sensitivity", False), ("with --sensitivity", True),
                           ("with --sensitivity, again", True)):
            def run(flag=flag):
                records = cli_cases.solve_all(problems, HiGHS(), sensitivities=flag)
                values = [r["rho"] for r in records]
                for r in records:
                    sens = r.get("sensitivity") or {}
                    values += np.concatenate([np.ravel(v) for v in sens.values()]).tolist() \
                        if sens else []
                return {"rho": values, "status": [r["status"] for r in records]}
            call(name, run)
    else:
        contacts_of = bench.contacts_fn(hand, obj, fingers, "fpc")
        for size in (64, 256):
            qs = q + np.random.default_rng(1).normal(0.0, 0.03, (size, q.size))
            touch = contacts_of(qs)
            problem = contacts.grasp_problem(touch, hand, batch=size, model="fpc", load=1.8)
            mu_s = np.random.default_rng(2).uniform(0.1, 0.4, size)  # some friction-infeasible
            problem = problem.replace(mu_s=jax.numpy.asarray(mu_s))
            for label, solver in (("pdhg", jaxgrasp.PDHG()), ("ipm", jaxgrasp.IPM())):
                for k in ("first", "second"):
                    def run(solver=solver, problem=problem):
                        steps = {}
                        out = jaxgrasp.solve(problem, solver, step_seconds=steps)
                        rho = np.asarray(out.rho)
                        return {"steps": steps, "status": np.asarray(out.status).tolist(),
                                "rho": np.where(np.isfinite(rho), rho, None).tolist()}
                    call(f"{size} grasps, {label}, {k} call", run)
    print(json.dumps({"part": part, "jax": jax.__version__, "platform": jax.default_backend(),
                      "calls": calls}))


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--parts", nargs="+", default=list(PARTS), choices=PARTS)
    parser.add_argument("--trees", nargs="+", default=[str(ROOT)],
                        help="checkouts whose jaxgrasp the workers import (default: this one)")
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--tag", default="")
    parser.add_argument("--worker", choices=PARTS, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        return worker(args.worker)
    if args.repeats < 1:
        parser.error(f"--repeats must be at least 1, got {args.repeats}")
    for tree in args.trees:
        if not (pathlib.Path(tree) / "jaxgrasp" / "__init__.py").is_file():
            parser.error(f"--trees: {tree!r} holds no jaxgrasp package")
    runs = []
    for repeat in range(args.repeats):
        for part in args.parts:
            for tree in args.trees:
                env = {**os.environ, "PYTHONPATH": str(pathlib.Path(tree).resolve())}
                done = subprocess.run([sys.executable, __file__, "--worker", part],
                                      capture_output=True, text=True, env=env, cwd=tree)
                if done.returncode:
                    sys.stderr.write(done.stderr)
                    raise SystemExit(f"the {part} worker of {tree} failed (exit {done.returncode})")
                run = {"tree": tree, "repeat": repeat,
                       **json.loads(done.stdout.strip().splitlines()[-1])}
                runs.append(run)
                first = next(r for r in runs if r["part"] == part)
                print(f"\n{part}, {tree} (repeat {repeat})")
                print(f"  {'call':32s} {'seconds':>9s} {'compilations':>13s} {'compiling':>10s}"
                      f"  agrees with {first['tree']}")
                for c, ref in zip(run["calls"], first["calls"]):
                    same, err = compare(ref, c)
                    steps = ", ".join(f"{k} {v:.2f}" for k, v in c.get("steps", {}).items())
                    print(f"  {c['call']:32s} {c['seconds']:9.2f} {c['compilations']:13d} "
                          f"{c['compile_seconds']:9.2f}s  statuses {'equal' if same else 'DIFFER'}"
                          f", rho {err:.1e}" + (f"  ({steps})" if steps else ""), flush=True)
    platform = runs[0]["platform"]
    out = ROOT / "experiments" / "results" / f"bench_first_call_{platform}{args.tag}.json"
    out.write_text(json.dumps({"argv": sys.argv[1:], "runs": runs}, indent=1))
    print(f"wrote {out.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
