"""The candidate loop, stage by stage: sampled candidates to a simulation-checked
ranked list, cold and warm.

    python experiments/bench_loop.py [--n 4096] [--top 100] [--trials 10]
        [--search-max 256] [--search-steps 200] [--engine auto]
        [--sampler uniform|categorical] [--sample-only] [--tag ""]

On the stand-in hand and the Table II cylinder (thumb, index, middle; FPC,
1 N, P_max 3 mm), with the `auto` LP solver:

  sample     --n contact sets (`candidates.plan`: workspace samples, reachable
             pools, contact sets, IK starts);
  ik + lp    IK, contacts and LP (29) for all (`candidates.evaluate`);
  search     the posture search from the friction-infeasible and over-limit
             ones (at most --search-max, the lowest phase-1 violation first),
             verified by `Auto` (float64; lanes it leaves go to HiGHS);
  plan       the inputs of (30) for the best --top graspable grasps by rho*
             (the sampled ones and the rescued ones; `plans.plan_many`);
  simulate   --trials seeded lift trials each (`simulate`, --engine);
  rank       the list ordered by the share of trials lifted, then rho*.

The whole loop runs twice in one process: "cold" (compilation included, from
the persistent cache as it stands) and "warm". Writes
experiments/results/bench_loop_<platform><tag>.json and prints a table.
"""

import argparse
import json
import pathlib
import platform
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parent.parent
STAGES = ("sample", "ik + lp", "search", "plan", "simulate", "rank")


def loop(args) -> dict:
    """One pass of the loop: seconds per stage and what each produced."""
    from jaxgrasp.core.types import Status
    from jaxgrasp.lp import Auto
    from jaxgrasp.paper import table2
    from jaxgrasp.planning import candidates, search
    from jaxgrasp.sim import plans, simulate

    hand, obj = table2.standin_hand(), table2.cylinder()
    fingers = (0, 1, 2)
    settings = {"model": "fpc", "load": 1.0, "p_max_object": 0.003}
    seconds, counts = {}, {}

    def stage(name, fn):
        tic = time.perf_counter()
        out = jax.block_until_ready(fn())
        seconds[name] = time.perf_counter() - tic
        print(f"    {name}: {seconds[name]:.2f} s", flush=True)
        return out

    sampled = stage("sample", lambda: candidates.plan(hand, obj, fingers, args.n, seed=args.seed,
                                                      sampler=args.sampler))
    if args.sample_only:
        return {"seconds": seconds, "total_s": float(sum(seconds.values())), "counts": counts}
    result = stage("ik + lp", lambda: candidates.evaluate(hand, obj, sampled, settings,
                                                          solver=Auto()))
    status = np.asarray(result.solution.status)
    rho = np.asarray(result.solution.rho)
    counts["statuses"] = {s.label: int(np.sum(status == s)) for s in Status
                          if np.any(status == s)}
    failing = np.flatnonzero(np.isin(status, search.SEARCHED))
    violation = np.nan_to_num(np.asarray(result.solution.violation), nan=0.0)[failing]
    failing = failing[np.argsort(violation, kind="stable")][:args.search_max]
    q = np.asarray(result.q)
    rescued_q, rescued_rho = np.zeros((0, q.shape[1])), np.zeros(0)
    if failing.size and args.search_max > 0:
        found = stage("search", lambda: search.search(
            hand, obj, fingers, q[failing], settings, search.SearchSettings(steps=args.search_steps),
            verify_solver=Auto()))
        rescued_q = found.q[found.rescued]
        rescued_rho = np.asarray(found.verified.rho)[found.rescued]
        counts["searched"], counts["rescued"] = int(failing.size), int(found.rescued.sum())
    else:
        seconds["search"] = 0.0
    graspable = np.flatnonzero(status == Status.GRASPABLE)
    pool_q = np.concatenate([q[graspable], rescued_q])
    pool_rho = np.concatenate([rho[graspable], rescued_rho])
    best = np.argsort(pool_rho, kind="stable")[:args.top]
    counts["simulated_grasps"] = int(best.size)
    planned = stage("plan", lambda: plans.plan_many(hand, obj, pool_q[best], fingers, settings,
                                                    "uncertain", Auto()))
    scene = plans.scene_for(hand, table2_hand_xml(), obj, fingers, settings, "fpc",
                            simulate.Schedule(), "fingertips")
    perturbation = plans.perturbation_of(settings)
    batches = [simulate.draw_trials(qi, qi + p.offset, args.trials, args.seed, 1.0, perturbation)
               for qi, p in zip(pool_q[best], planned) if p.offset is not None]
    outcome = stage("simulate", lambda: simulate.simulate(
        scene, simulate.concatenate_trials(batches), engine=args.engine) if batches else None)
    counts["trials"] = int(len(batches) * args.trials)
    counts["engine"] = None if outcome is None else outcome.engine

    def ranked():
        if outcome is None:
            return []
        lifted = np.array([g in ("A", "B") for g in outcome.group]).reshape(-1, args.trials)
        share = lifted.mean(axis=1)
        order = np.lexsort((pool_rho[best][:len(share)], -share))
        return [(int(i), float(share[i]), float(pool_rho[best][i])) for i in order]

    ranking = stage("rank", ranked)
    counts["top_lifted_share"] = ranking[0][1] if ranking else None
    return {"seconds": seconds, "total_s": float(sum(seconds.values())), "counts": counts}


def table2_hand_xml() -> str:
    from jaxgrasp import data

    return data.path("hands", "kanazawa_standin.xml").read_text()


def table(passes: dict) -> str:
    lines = [f"{'stage':10} {'cold s':>9} {'warm s':>9}"]
    if "ik + lp" not in passes["warm"]["seconds"]:  # --sample-only
        return "\n".join(lines + [f"{'sample':10} {passes['cold']['seconds']['sample']:9.2f} "
                                   f"{passes['warm']['seconds']['sample']:9.2f}"])
    for name in STAGES:
        lines.append(f"{name:10} {passes['cold']['seconds'].get(name, 0.0):9.2f} "
                     f"{passes['warm']['seconds'].get(name, 0.0):9.2f}")
    lines.append(f"{'total':10} {passes['cold']['total_s']:9.2f} {passes['warm']['total_s']:9.2f}")
    warm = passes["warm"]
    candidate_stage = warm["seconds"]["sample"] + warm["seconds"]["ik + lp"]
    lines.append(f"sampling: {100 * warm['seconds']['sample'] / candidate_stage:.0f} % of the warm "
                 "candidate stage (sample + ik + lp)")
    lines.append(f"counts (warm): {json.dumps(warm['counts'])}")
    return "\n".join(lines)


def main(argv=None) -> int:
    from jaxgrasp.runtime.programs import enable_cache

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--n", type=int, default=4096)
    parser.add_argument("--top", type=int, default=100)
    parser.add_argument("--trials", type=int, default=10)
    parser.add_argument("--search-max", type=int, default=256)
    parser.add_argument("--search-steps", type=int, default=200)
    parser.add_argument("--engine", default="auto")
    parser.add_argument("--sampler", default="uniform", choices=("uniform", "categorical"),
                        help="contact-set draws (categorical: the former sampler, for a "
                        "before / after comparison)")
    parser.add_argument("--sample-only", action="store_true",
                        help="time the sampling stage alone (e.g. the two samplers side by side)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--tag", default="")
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    if min(args.n, args.top, args.trials, args.search_steps) < 1 or args.search_max < 0:
        parser.error("--n, --top, --trials, --search-steps: expected positive integers; "
                     "--search-max: an integer >= 0")
    enable_cache()
    device = jax.local_devices()[0]
    passes = {}
    for name in ("cold", "warm"):
        print(f"{name} pass", flush=True)
        passes[name] = loop(args)
    record = {"device": device.device_kind, "platform": device.platform, "host": platform.node(),
              "date": time.strftime("%Y-%m-%d"),
              "command": "python experiments/bench_loop.py " + " ".join(
                  sys.argv[1:] if argv is None else argv),
              "settings": vars(args), "passes": passes}
    out = pathlib.Path(args.out) if args.out else (
        ROOT / "experiments" / "results" / f"bench_loop_{device.platform}{args.tag}.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(record, indent=1) + "\n")
    print(table(passes))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
