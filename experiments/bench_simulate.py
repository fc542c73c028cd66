"""Simulated lift trials per second, by engine and chunk size, with the outcome
agreement against MuJoCo's C engine.

    python experiments/bench_simulate.py [--scenes table2 mesh] [--engines ...]
        [--chunks 64 256 1024 4096] [--c-trials 64] [--agree 64] [--tag ""]

Scenes: "table2", the Table II grasp of the stand-in on the 38 mm cylinder
(the Fig. 7 scene: FPC, 1 N, the proposed inputs of (29)); "mesh", the same cylinder as a
triangle mesh (128 sections) at the best of 512 sampled candidate grasps
(thumb, index, middle; lowest rho* of (29)).
Trials: the Fig. 7 schedule (1.5 s of 1 ms steps), the object displaced up to
P_max = 3 mm, its weight in [0.5, 1] N and its CM in a 3 mm box, seeded.

Engines (`jaxgrasp.sim.simulate`): mjx-f64 and mjx-f32 (MJX's JAX
implementation in float64 / float32), mjx-warp (MuJoCo Warp through MJX, where
warp-lang is installed), c-1 (the C engine on one thread, the process pinned to
one core) and c-all (on every core); c-1 runs the first --c1-trials of the
trials, and each C engine's time is the fastest of --repeats runs. For each MJX
engine and chunk size: the compilation time (ahead of time,
apart) and the time of one chunk of that many trials after it; trials/s =
chunk / time. For the C engine: --c-trials trials. Agreement: the first --agree
trials of each engine (at its largest chunk) beside c-all on the same trials:
the share with the same outcome group, and the largest height difference.
Writes experiments/results/bench_simulate_<platform><tag>.json and prints a table.
"""

import argparse
import contextlib
import json
import pathlib
import platform
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parent.parent
ENGINES = ("mjx-f64", "mjx-f32", "mjx-warp", "c-1", "c-all")


def scene_and_grasp(name: str):
    """(scene, q, planned offset) of a benchmark scene (module docstring)."""
    from jaxgrasp import data
    from jaxgrasp.paper import table2
    from jaxgrasp.planning import candidates
    from jaxgrasp.robot import objects
    from jaxgrasp.sim import plans, simulate

    hand = table2.standin_hand()
    hand_xml = data.path("hands", "kanazawa_standin.xml").read_text()
    settings = {"model": "fpc", "load": 1.0}
    if name == "table2":
        obj, q = table2.cylinder(), np.asarray(hand.mj.key("table2").qpos)
    elif name == "mesh":
        import trimesh

        # The Table II cylinder as a triangle mesh (its axis along y, as the primitive's).
        solid = trimesh.creation.cylinder(radius=0.038, height=0.025, sections=128)
        solid.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
        obj = objects.from_trimesh(solid, source="cylinder mesh, 128 sections")
        result = candidates.generate(hand, obj, (0, 1, 2), 512, settings)
        rho = np.where(np.asarray(result.reachable)
                       & np.array([s.label in ("graspable", "cannot_grasp")
                                   for s in result.solution.statuses]),
                       np.asarray(result.solution.rho), np.inf)
        if not np.isfinite(rho).any():
            raise SystemExit("mesh: no candidate with a solution of (29) among 512")
        q = np.asarray(result.q)[int(np.argmin(rho))]
    else:
        raise SystemExit(f"--scenes: expected table2 or mesh, got {name!r}")
    planned = plans.plan(hand, obj, q, (0, 1, 2), settings, "uncertain")
    if planned.offset is None:
        raise SystemExit(f"{name}: (29) has no solution at the benchmark posture")
    scene = plans.scene_for(hand, hand_xml, obj, (0, 1, 2), settings, "fpc", simulate.Schedule(),
                            "fingertips")
    return scene, q, planned.offset


def engine_call(label: str):
    """simulate() keyword arguments of a benchmark engine label."""
    return {"mjx-f64": {"engine": "mjx", "precision": "float64"},
            "mjx-f32": {"engine": "mjx", "precision": "float32"},
            "mjx-warp": {"engine": "mjx-warp"},
            "c-1": {"engine": "c", "threads": 1},
            "c-all": {"engine": "c"}}[label]


@contextlib.contextmanager
def one_core(pin: bool):
    """Pin this process to one core while `pin` (Linux): "c-1" is the C engine on
    one core, its host-side work included, as `taskset -c 0` would run it."""
    import os

    if not pin or not hasattr(os, "sched_setaffinity"):
        yield
        return
    cores = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {min(cores)})
    try:
        yield
    finally:
        os.sched_setaffinity(0, cores)


def timed(fn):
    tic = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - tic


def bench_scene(name: str, args, save=lambda rows: None) -> dict:
    from jaxgrasp.sim import c_trials, mjx_trials, simulate

    scene, q, offset = scene_and_grasp(name)
    perturbation = simulate.Perturbation(p_max=0.003, cm_box=(0.003, 0.003, 0.003))
    most = max([args.c_trials, args.agree] + list(args.chunks))
    inputs = simulate.draw_trials(q, q + offset, most, args.seed, 1.0, perturbation)
    rows, outcomes = [], {}
    for label in args.engines:
        call = engine_call(label)
        if label == "mjx-warp" and not mjx_trials.warp_available():
            rows.append({"scene": name, "engine": label, "skipped": "warp-lang not installed"})
            continue
        if label.startswith("c"):
            threads = call.get("threads") or c_trials.threads_available()
            count = args.c_trials if label == "c-all" else min(args.c_trials, args.c1_trials)
            subset = inputs.take(np.arange(count))
            with one_core(label == "c-1"):
                runs = [timed(lambda: simulate.simulate(scene, subset, **call))
                        for _ in range(args.repeats)]
            out, seconds = runs[0][0], min(t for _, t in runs)
            rows.append({"scene": name, "engine": label, "threads": threads,
                         "trials": count, "seconds": seconds, "trials_per_s": count / seconds,
                         "seconds_each": [t for _, t in runs]})
            outcomes[label] = out
            save(rows)
            print(f"  {name} {label}: {count / seconds:.1f} trials/s", flush=True)
            continue
        for chunk in args.chunks:
            subset = inputs.take(np.arange(chunk))
            lines = []
            try:
                _, first = timed(lambda: simulate.simulate(scene, subset, chunk_size=chunk,
                                                           stage=lines.append, **call))
                out, seconds = timed(lambda: simulate.simulate(scene, subset, chunk_size=chunk,
                                                               **call))
            except Exception as error:  # noqa: BLE001 - a size that does not fit is a result
                rows.append({"scene": name, "engine": label, "chunk": chunk,
                             "failed": f"{type(error).__name__}: {str(error)[:200]}"})
                print(f"  {name} {label} chunk {chunk}: failed ({type(error).__name__})",
                      flush=True)
                break
            backend = mjx_trials.Backend("warp" if label == "mjx-warp" else "jax",
                                         "float64" if label == "mjx-f64" else "float32")
            made = mjx_trials.runner(scene, simulate.Schedule(), backend, chunk)
            rows.append({"scene": name, "engine": label, "chunk": chunk,
                         "compile_s": made.compile_s, "first_call_s": first,
                         "seconds": seconds, "trials_per_s": chunk / seconds})
            outcomes[label] = out
            save(rows)
            print(f"  {name} {label} chunk {chunk}: compile {made.compile_s:.1f} s, "
                  f"{chunk / seconds:.1f} trials/s", flush=True)
    reference = outcomes.get("c-all")
    agreement = {}
    if reference is not None:
        k = min(args.agree, len(reference.group))
        for label, out in outcomes.items():
            k_here = min(k, len(out.group))
            same = [a == b for a, b in zip(out.group[:k_here], reference.group[:k_here])]
            agreement[label] = {
                "trials": k_here, "same_group": int(sum(same)),
                "fraction": float(np.mean(same)) if same else None,
                "max_height_difference_m": float(np.nanmax(np.abs(
                    out.height[:k_here] - reference.height[:k_here]))) if k_here else None,
                "groups": {g: out.group[:k_here].count(g) for g in simulate.GROUPS}}
    return {"scene": name, "rows": rows, "agreement_with_c": agreement}


def table(results: list[dict]) -> str:
    lines = [f"{'scene':7} {'engine':9} {'chunk':>6} {'compile s':>10} {'trials/s':>10} "
             f"{'same group as C':>16}"]
    for result in results:
        agree = result["agreement_with_c"]
        for row in result["rows"]:
            a = agree.get(row["engine"])
            share = f"{a['same_group']}/{a['trials']}" if a else "-"
            rate = f"{row['trials_per_s']:.1f}" if "trials_per_s" in row else (
                row.get("skipped") or row.get("failed", "")[:30])
            compile_s = f"{row['compile_s']:.1f}" if row.get("compile_s") is not None else "-"
            chunk = row.get("chunk", row.get("threads", ""))
            chunk = f"{chunk}" if "chunk" in row else f"{chunk} thr" if chunk else ""
            lines.append(f"{result['scene']:7} {row['engine']:9} {chunk:>6} {compile_s:>10} "
                         f"{rate:>10} {share:>16}")
    return "\n".join(lines)


def main(argv=None) -> int:
    from jaxgrasp.runtime.programs import enable_cache

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenes", nargs="+", default=["table2", "mesh"])
    parser.add_argument("--engines", nargs="+", default=list(ENGINES), choices=ENGINES)
    parser.add_argument("--chunks", nargs="+", type=int, default=[16, 64])
    parser.add_argument("--c-trials", type=int, default=64)
    parser.add_argument("--c1-trials", type=int, default=64,
                        help="trials of the one-thread C engine (at most --c-trials)")
    parser.add_argument("--agree", type=int, default=64)
    parser.add_argument("--repeats", type=int, default=3,
                        help="timed runs of each C engine (the fastest is reported)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--tag", default="")
    parser.add_argument("--out", default=None, help="JSON path (default experiments/results/"
                                                    "bench_simulate_<platform><tag>.json)")
    args = parser.parse_args(argv)
    if any(c < 1 for c in args.chunks) or min(args.c_trials, args.agree, args.repeats) < 1:
        parser.error("--chunks, --c-trials, --agree, --repeats: expected positive integers")
    enable_cache()
    device = jax.local_devices()[0]
    results = []
    record = {"device": device.device_kind, "platform": device.platform,
              "host": platform.node(), "date": time.strftime("%Y-%m-%d"),
              "command": "python experiments/bench_simulate.py " + " ".join(sys.argv[1:]
                                                                          if argv is None else argv),
              "schedule_steps": 1500, "results": results}
    out = pathlib.Path(args.out) if args.out else (
        ROOT / "experiments" / "results" / f"bench_simulate_{device.platform}{args.tag}.json")
    out.parent.mkdir(parents=True, exist_ok=True)

    def write(partial=None):
        # After every measurement: a run cut short keeps what it measured.
        now = results + ([{"scene": partial[0], "rows": partial[1], "agreement_with_c": {},
                           "incomplete": True}] if partial else [])
        out.write_text(json.dumps({**record, "results": now}, indent=1) + "\n")

    for name in args.scenes:
        print(f"scene {name}", flush=True)
        results.append(bench_scene(name, args, lambda rows, name=name: write((name, rows))))
        write()
    print(table(results))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
