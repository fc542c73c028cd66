"""Lane compaction over a run of several chunks: compilations and time, by the sub-batch floor.

    python experiments/bench_compaction.py [--case fpc3] [--solver "ipm f64"] [--chunk 1000]
        [--chunks 4] [--floors 1 64] [--repeats 2] [--passes 3] [--tag ""]

`jaxgrasp.solve` solves the lanes that need phase 1, the lanes an IPM round
left running and the lanes the first polish ratio did not finish as padded
sub-batches (`jaxgrasp.runtime.lanes`). Each new sub-batch size compiles the solver's
graphs; `lanes.MIN_SUB_BATCH` merges the small sizes. This script runs the
benchmark's end to end (`bench_pipeline.py`: postures of the stand-in hand ->
contacts -> LP (29) -> `solve` with --solver, one of that benchmark's
solver labels (default the IPM), phase 1 included) over --chunks
chunks of --chunk postures, --passes times, once per floor in --floors
(1: no floor, the sizes before it), in a fresh process each (the compilation
caches are per process), the floors alternating, --repeats times.

Reported per run: each chunk of the first pass (seconds, backend compilations
counted by jax.monitoring and their seconds), and the warm time of a pass over
all chunks (the fastest of the later passes). Every floor's statuses and rho*
are compared with the first floor's (they must be equal: the floor only pads
sub-batches). Writes experiments/results/bench_compaction_<platform><tag>.json
and prints a table.

Its processes run without the program cache (`jaxgrasp.enable_cache`): what
it measures is compilation.
"""

import argparse
import json
import pathlib
import subprocess
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "experiments"))
# JAX and jaxgrasp are imported inside the functions: importing jaxgrasp starts
# JAX's backend, and the parent process must not hold the device (a GPU's
# memory) while its workers run.
COMPILE_EVENT = "/jax/core/compile/backend_compile_duration"


def worker(args):
    """One process, one floor: the run's figures as a JSON line on stdout."""
    import bench_pipeline as bench  # float64 on, as in that benchmark
    import jax
    import jax.numpy as jnp
    import numpy as np

    from jaxgrasp.robot import contacts, objects
    from jaxgrasp.runtime import lanes
    from jaxgrasp.paper import table2
    from jaxgrasp.solve import solve

    # Checked here, before the postures are made: the parent does not import jaxgrasp.
    solvers = dict(bench.SOLVERS)
    if args.solver not in solvers:
        raise SystemExit(f"--solver must be one of {list(solvers)}, got {args.solver!r}")
    solver = solvers[args.solver]

    lanes.MIN_SUB_BATCH = args.worker
    compiles = []
    jax.monitoring.register_event_duration_secs_listener(
        lambda event, seconds, **_: compiles.append(seconds) if event == COMPILE_EVENT else None)

    hand = table2.standin_hand()
    model, fingers, spec = bench.CASES[args.case]
    obj = objects.parse_object_spec(spec)
    q = bench.postures(bench.base_postures(hand, obj, fingers, model),
                       args.chunk * args.chunks, args.noise)

    contacts_of = bench.contacts_fn(hand, obj, fingers, model)

    def whole(qc):
        c = contacts_of(qc)
        out = solve(contacts.grasp_problem(c, hand, batch=c.position.shape[0], model=model),
                    solver=solver)
        return np.asarray(out.status), np.asarray(out.rho)

    first = []

    def recorded(qc):  # one chunk of the first pass: its time and compilations
        before, start = len(compiles), time.perf_counter()
        out = whole(qc)
        first.append({"seconds": time.perf_counter() - start,
                      "compilations": len(compiles) - before,
                      "compile_seconds": float(sum(compiles[before:]))})
        return out

    parts = [(jnp.asarray(q[k * args.chunk:(k + 1) * args.chunk]), args.chunk)
             for k in range(args.chunks)]
    bench._passes(recorded, parts, 1, lambda out: None)
    warm, outs = bench._passes(whole, parts, args.passes - 1, lambda out: None)
    status = np.concatenate([out[0] for out, _ in outs])
    rho = np.concatenate([out[1] for out, _ in outs])
    print(json.dumps({"floor": args.worker, "first_pass": first, "warm_passes": warm,
                      "status": status.tolist(), "rho": rho.tolist()}))


def compare(reference, run):
    """(statuses equal, max |rho - rho_ref| / max(1, |rho_ref|) where both are finite)."""
    import numpy as np

    s0, s1 = np.asarray(reference["status"]), np.asarray(run["status"])
    r0, r1 = np.asarray(reference["rho"], float), np.asarray(run["rho"], float)
    both = np.isfinite(r0) & np.isfinite(r1)
    same_nan = np.array_equal(np.isfinite(r0), np.isfinite(r1))
    err = float(np.max(np.abs(r1 - r0)[both] / np.maximum(1.0, np.abs(r0[both])), initial=0.0))
    return bool(np.array_equal(s0, s1) and same_nan), err


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--case", default="fpc3", choices=["fpc3", "fpc4", "soft3"])
    parser.add_argument("--solver", default="ipm f64",
                        help="a solver label of bench_pipeline.py (SOLVERS)")
    parser.add_argument("--chunk", type=int, default=1000)
    parser.add_argument("--chunks", type=int, default=4)
    parser.add_argument("--floors", type=int, nargs="+", default=[1, 64])
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--passes", type=int, default=3)
    parser.add_argument("--noise", type=float, default=0.001)
    parser.add_argument("--tag", default="")
    parser.add_argument("--worker", type=int, default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    for name in ("chunk", "chunks", "repeats"):
        if getattr(args, name) < 1:
            parser.error(f"--{name} must be at least 1, got {getattr(args, name)}")
    if args.passes < 2:
        parser.error(f"--passes must be at least 2 (one with compilations, one warm), got {args.passes}")
    if any(f < 1 for f in args.floors):
        parser.error(f"--floors must be at least 1 each, got {args.floors}")
    if args.worker is not None:
        return worker(args)

    runs, reference = [], None
    for repeat in range(args.repeats):
        for floor in args.floors:
            command = [sys.executable, __file__, "--worker", str(floor), *sys.argv[1:]]
            done = subprocess.run(command, capture_output=True, text=True, cwd=ROOT)
            if done.returncode:
                sys.stderr.write(done.stderr)
                raise SystemExit(f"the worker for floor {floor} failed (exit {done.returncode})")
            run = json.loads(done.stdout.strip().splitlines()[-1])
            reference = reference or run
            equal, err = compare(reference, run)
            runs.append({"repeat": repeat, "floor": floor, "first_pass": run["first_pass"],
                         "warm_seconds": min(run["warm_passes"]), "statuses_equal": equal,
                         "max_rho_rel_err": err})
            print(format_run(runs[-1]), flush=True)
    import bench_pipeline as bench
    import jax

    device = jax.devices()[0]
    path = ROOT / "experiments" / "results" / f"bench_compaction_{device.platform}{args.tag}.json"
    path.write_text(json.dumps({**bench.device_record(device), "command": " ".join(sys.argv),
                                "case": args.case, "solver": args.solver, "runs": runs}, indent=1))
    print(f"wrote {path.relative_to(ROOT)}")


def format_run(run) -> str:
    chunks = " | ".join(f"{c['seconds']:.2f} s, {c['compilations']}" for c in run["first_pass"])
    return (f"floor {run['floor']:>4}  repeat {run['repeat']}  first pass per chunk (s, compilations): "
            f"{chunks}  | warm pass {run['warm_seconds']:.3f} s  | statuses equal "
            f"{run['statuses_equal']}, rho* within {run['max_rho_rel_err']:.1e}")


if __name__ == "__main__":
    main()
