"""The resumable sweep commands: `fig6`, `candidates`, `rank` and `search`
(configs, chunks, default output folders, the `--simulate` check)."""

from __future__ import annotations

import json
import os
import sys

from jaxgrasp.cli.common import (UsageError, _floats, _grasp_options, _hand_mjcf,
                                 _hand_object_fingers, _object_pose, _opt, _positive,
                                 _problem_settings, _solver, _stage_printer, _usage_errors)
from jaxgrasp.cli.hands import _simulation_checks


def _uncertain_only(args, command: str) -> None:
    if args.formulation != "uncertain":
        raise UsageError(f"{_opt(args, 'formulation')}: {command} works on LP (29) "
                         f"('uncertain'), got {args.formulation!r}")


def _sampled_candidates(args, command: str, *counts):
    """The set-up of rank and search: (hand, object, fingers, grasp settings,
    solver, candidates.plan of --n contact sets), after checking the options."""
    from jaxgrasp.planning import candidates

    _uncertain_only(args, command)
    hand, obj, fingers = _hand_object_fingers(args)
    settings = _problem_settings(args)
    _positive(args, "n", "chunk_size", *counts)
    if args.simulate:
        _simulation_checks(args, "sim_")
        _hand_mjcf(args)
    solver = _solver(args.solver, _opt(args, "solver"))
    sampled = candidates.plan(hand, obj, fingers, args.n, seed=args.seed,
                              object_pose=_object_pose(args), sampler=args.sampler)
    return hand, obj, fingers, settings, solver, sampled


SIMULATE_PREFIXES = ("simulate", "sim_")


DISPLAY_ONLY = ("top", "sample")


def sweep_config(resolved: dict) -> dict:
    """The options that decide a sweep's rows (its manifest's config hash): the
    resolved options without the display-only ones and the simulated check,
    which runs after the sweep."""
    return {k: v for k, v in resolved.items()
            if not k.startswith(SIMULATE_PREFIXES) and k not in DISPLAY_ONLY}


def default_out(parser, args) -> str:
    """fig6's default output folder: runs/fig6-<first 8 hex digits of the hash of
    its options>, so that runs of other options never share a folder."""
    from jaxgrasp.io import config as config_lib
    from jaxgrasp.io.sweep import config_hash

    digest = config_hash(sweep_config(config_lib.resolved(parser, args, args.command)))
    return os.path.join("runs", f"{args.command}-{digest[:8]}")


def _simulate_options(p):
    """The --simulate hook of rank and search."""
    p.add_argument("--simulate", action="store_true",
                   help="check the survivors in simulated trials (MJX) and add the outcome "
                   "group to their records")
    p.add_argument("--sim-trials", type=int, default=10,
                   help="seeded trials per survivor (trial 0 unperturbed; default 10)")
    p.add_argument("--sim-top", type=int, help="simulate only the best K survivors by rho*")
    _engine_options(p, "sim-")
    p.add_argument("--sim-seed", type=int, default=0)


def _engine_options(p, prefix: str):
    """The simulation engine options of `simulate` (prefix "") and --simulate ("sim-")."""
    from jaxgrasp.sim import simulate

    p.add_argument(f"--{prefix}engine", choices=simulate.ENGINES, default="auto",
                   help="auto (default: MuJoCo Warp or MJX on a GPU, else the C engine on "
                   "every core), mjx, mjx-warp, c (MuJoCo C on every core), c-serial (one "
                   "trial at a time)")
    p.add_argument(f"--{prefix}precision", choices=simulate.PRECISIONS, default="float32",
                   help="MJX's floating-point precision (default float32)")
    p.add_argument(f"--{prefix}chunk-size", type=int, default=None,
                   help="trials per compiled MJX call (default: from the device's memory)")
    p.add_argument(f"--{prefix}threads", type=int, default=None,
                   help="threads of the C engine (default: every core)")


def _simulate_survivors(args, hand, obj, fingers, settings, rows, survives, rho_key):
    """rows with their "simulation" entries when --simulate (survivors.check), else rows."""
    from jaxgrasp.sim import survivors
    from jaxgrasp.io.progress import bar

    if not args.simulate:
        return rows, None
    _simulation_checks(args, "sim_")
    if args.sim_top is not None and args.sim_top < 1:
        raise UsageError(f"{_opt(args, 'sim_top')}: expected a positive integer")
    pose = _object_pose(args)
    best = sorted((r[rho_key], i) for i, r in enumerate(rows) if survives(r))
    keep = {i for _, i in best[:args.sim_top]}
    total = len(keep) * args.sim_trials
    with bar(total, "trials", args.quiet) as progress:
        checked = survivors.check(
            hand, _hand_mjcf(args), obj, fingers, settings, rows, keep, trials=args.sim_trials,
            seed=args.sim_seed, engine=args.sim_engine, chunk_size=args.sim_chunk_size,
            solver=_solver(args.solver, _opt(args, "solver")), object_pose=pose,
            progress=progress.update, precision=args.sim_precision,
            threads=args.sim_threads, stage=_stage_printer(args.quiet))
    return checked, survivors.summary(checked)


def _simulated_line(simulated: dict) -> str:
    groups = " ".join(f"{g} {n}" for g, n in simulated["unperturbed_groups"].items())
    lifted = simulated["mean_lifted"]
    return (f"simulated {simulated['simulated']} survivors: unperturbed groups {groups}; mean "
            f"fraction lifted (A+B) {'n/a' if lifted is None else f'{lifted:.2f}'}")


def _sweep(args, items, work, label: str, results_name: str, finish) -> int:
    """Run `work` over `items` resumably in args.out (sweep.run), with
    finish(run) -> exit status run by the process that writes the results;
    saves config.toml. The exit status: finish's, else 0. Every check of the
    command's options is done before this is called: `launch`'s start
    (args.before_sweep) runs here, so a bad option never waits for peers."""
    from pathlib import Path

    import jax

    from jaxgrasp.io import config as config_lib
    from jaxgrasp.io import sweep

    if getattr(args, "before_sweep", None) is not None and (status := args.before_sweep(args)):
        return status
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    resolved = config_lib.resolved(args.parser, args, args.command)
    if args.restart:
        if jax.process_count() > 1:
            raise UsageError(f"{_opt(args, 'restart')}: {RESTART_WITH_PEERS}")
        sweep.discard(out, (results_name,))
    hashed = sweep_config(resolved)
    try:
        run = sweep.run(hashed, items, work, out, args.chunk_size, quiet=args.quiet,
                        label=label, results_name=results_name, finish=finish)
    except sweep.SweepError as e:
        raise UsageError(f"{_opt(args, 'out')}: {e}") from None
    sweep.atomic_write(out / "config.toml", config_lib.dumps_toml(resolved))
    if run.resumed:
        share = "" if run.assigned == run.num_chunks else "this process's "
        print(f"resumed {out}: {run.resumed} of {share}{run.assigned} chunks were already done",
              file=sys.stderr)
    if not run.complete:
        print(f"{run.done} of {run.num_chunks} chunks done in {out}; the process that finishes "
              "the last one writes the results", file=sys.stderr)
    elif run.rows is None:
        print(f"every chunk is done in {out}; process {run.writer} writes the results",
              file=sys.stderr)
    return 0 if run.finished is None else run.finished


RESTART_WITH_PEERS = ("with several processes one process would discard chunks that another "
                      "has already written; delete the folder (or use a new --out) before "
                      "the launch")


@_usage_errors
def cmd_candidates(args) -> int:
    from jaxgrasp.planning import candidates

    hand, obj, fingers = _hand_object_fingers(args)
    settings = _problem_settings(args)
    _positive(args, "n", "chunk_size")
    solver = _solver(args.solver, _opt(args, "solver"))
    sampled = candidates.plan(hand, obj, fingers, args.n, seed=args.seed,
                              object_pose=_object_pose(args), sampler=args.sampler)

    def work(indices):
        return candidates.evaluate(hand, obj, sampled, settings, indices=indices,
                                   solver=solver).records(hand)

    return _sweep(args, list(range(args.n)), work, "candidates", "candidates.jsonl",
                  lambda run: _report_candidates(args, hand, fingers, sampled, run))


def _report_candidates(args, hand, fingers, sampled, run) -> int:
    from collections import Counter

    counts = Counter(r["status"] for r in run.rows)
    solved = sorted((r["rho"], r["index"]) for r in run.rows if r["rho"] is not None)
    print(f"{args.n} candidates for {hand.name} fingers "
          f"{[hand.finger_names[f] for f in fingers]} on {args.object}: sampling "
          f"{sampled.seconds:.1f} s, IK + LPs {sum(run.seconds):.1f} s over {run.num_chunks} "
          f"chunks (solver {args.solver}); wrote {run.path}")
    for status, count in sorted(counts.items()):
        print(f"  {status:20s} {count}")
    if solved:
        print(f"  best rho* {solved[0][0]:.4f} (candidate {solved[0][1]})")
    return 0


@_usage_errors
def cmd_fig6(args) -> int:
    from jaxgrasp.paper import fig6

    p_max = _floats(args.p_max, _opt(args, "p_max"))
    if any(p < 0 for p in p_max):
        raise UsageError(f"{_opt(args, 'p_max')}: expected values >= 0 [mm]")
    if not args.cm_max > 0:
        raise UsageError(f"{_opt(args, 'cm_max')}: expected a positive number [mm]")
    if args.cm_points < 2:
        raise UsageError(f"{_opt(args, 'cm_points')}: expected an integer >= 2")
    _positive(args, "chunk_size")
    solver = _solver(args.solver, _opt(args, "solver"))
    items = fig6.points(fig6.MODELS, p_max, args.cm_max, args.cm_points)

    def finish(run):
        result = fig6.from_rows(run.rows, {"solve (all chunks)": sum(run.seconds)})
        tolerated = fig6.tolerated_p_max(2.0, "fpc", solver=solver)
        found = fig6.claims(result, tolerated)
        paths = fig6.write(result, found, args.out, tolerated)
        print(fig6.format_summary(result, found))
        print("wrote " + ", ".join(str(p) for p in paths.values()))
        return 0

    return _sweep(args, items, lambda chunk: fig6.solve_points(chunk, solver), "LPs",
                  "points.jsonl", finish)


@_usage_errors
def cmd_rank(args) -> int:
    from jaxgrasp.planning import candidates, rank

    hand, obj, fingers, settings, solver, sampled = _sampled_candidates(
        args, "rank (which solves (6) beside it)", "top")

    def work(indices):
        result = candidates.evaluate(hand, obj, sampled, settings, indices=indices, solver=solver)
        return rank.score(result, hand, settings, solver, args.metrics)

    return _sweep(args, list(range(args.n)), work, "candidates", "scores.jsonl",
                  lambda run: _write_rank(args, hand, obj, fingers, settings, sampled, run))


def _write_rank(args, hand, obj, fingers, settings, sampled, run) -> int:
    """rank's products from the complete run: rank.jsonl, rank_summary.json,
    rank.png (and the --simulate check), and its table on stdout."""
    from pathlib import Path

    from jaxgrasp.planning import rank
    from jaxgrasp.paper.plot import ranking_png
    from jaxgrasp.io.sweep import atomic_write

    ranking = rank.from_records(run.rows)
    found = rank.agreement(ranking, args.top)
    out = Path(args.out)
    records = rank.records(ranking, run.rows)
    records, simulated = _simulate_survivors(
        args, hand, obj, fingers, settings, records,
        lambda r: r["status"] == "graspable", "rho_uncertain")
    atomic_write(out / "rank.jsonl", "".join(json.dumps(r) + "\n" for r in records))
    atomic_write(out / "rank_summary.json", json.dumps(
        {**found, "simulation": simulated,
         "seconds": {"sample": sampled.seconds, "score (all chunks)": sum(run.seconds)}},
        indent=1) + "\n")
    ranking_png(ranking, out / "rank.png")
    print(f"{args.n} candidates, {len(ranking.order)} solved; top {args.top} by rho* of (29):")
    print(f"{'rank':>4} {'cand':>5} {'rho(29)':>8} {'rho(6)':>8} {'load N':>7} {'CM mm':>6}  "
          "contact points [mm]")

    def fmt(v, spec):
        return "n/a" if v is None else format(v, spec)

    for r in records[:args.top]:
        if r["rank"] is None:
            break
        points = " ".join("(" + ",".join(f"{1e3 * v:.0f}" for v in p) + ")" for p in r["points"])
        print(f"{r['rank']:>4} {r['index']:>5} {fmt(r['rho_uncertain'], '8.4f')} "
              f"{fmt(r['rho_conventional'], '8.4f')} {fmt(r['max_load_N'], '7.3f')} "
              f"{fmt(r['max_cm_mm'], '6.2f')}  {points}")
    if simulated is not None:
        print(_simulated_line(simulated))
    spearman = "n/a" if found["spearman"] is None else f"{found['spearman']:.3f}"
    best_rank = found["conventional_best_rank_by_29"]
    best = ("no candidate is solved by both" if found["conventional_best"] is None else
            f"the best by (6) (candidate {found['conventional_best']}) ranks "
            f"{'n/a' if best_rank is None else best_rank + 1} by (29)")
    print(f"Spearman rank correlation of (29) and (6) over {found['solved_by_both']} candidates: "
          f"{spearman}; {len(found['swapped_pairs_in_top'])} pairs of the top {args.top} swap "
          f"order under (6); {best}")
    for name, value in found["metrics_spearman_with_rho"].items():
        print(f"Spearman correlation of {name} with rho* of (29): "
              f"{'n/a' if value is None else format(value, '.3f')}")
    print(f"wrote {out / 'rank.jsonl'}, {out / 'rank_summary.json'}, {out / 'rank.png'} "
          f"(sampling {sampled.seconds:.1f} s, scoring {sum(run.seconds):.1f} s)")
    return 0


@_usage_errors
def cmd_search(args) -> int:
    from jaxgrasp.planning import search

    if args.simulate and args.optimise_pose:
        raise UsageError(f"{_opt(args, 'simulate')}: the simulated scene holds the object at "
                         "one pose; it cannot check grasps of --optimise-pose")
    for dest in ("target", "learning_rate", "contact_tol"):
        if not getattr(args, dest) > 0:
            raise UsageError(f"{_opt(args, dest)}: expected a positive number")
    if args.project_iterations < 0:
        raise UsageError(f"{_opt(args, 'project_iterations')}: expected an integer >= 0")
    hand, obj, fingers, settings, solver, sampled = _sampled_candidates(
        args, "search", "steps", "sample")
    search_settings = search.SearchSettings(
        target=args.target, steps=args.steps, learning_rate=args.learning_rate,
        contact_tol=args.contact_tol, optimise_pose=args.optimise_pose,
        project_iterations=args.project_iterations)

    def work(indices):
        return search.search_candidates(hand, obj, sampled, settings, search_settings,
                                        indices=indices, solver=solver)

    return _sweep(args, list(range(args.n)), work, "candidates", "search.jsonl",
                  lambda run: _write_search(args, hand, obj, fingers, settings, sampled, run))


def _write_search(args, hand, obj, fingers, settings, sampled, run) -> int:
    """search's products from the complete run: search_summary.json, search.png
    (search.jsonl again with the --simulate check), and its summary on stdout."""
    from pathlib import Path

    from jaxgrasp.planning import search
    from jaxgrasp.paper.plot import search_png
    from jaxgrasp.io.sweep import atomic_write

    out = Path(args.out)
    summary = search.summarise(run.rows, {"sample": sampled.seconds,
                                          "search (all chunks)": sum(run.seconds)})
    rows, simulated = _simulate_survivors(args, hand, obj, fingers, settings, run.rows,
                                          lambda r: r["rescued"], "rho")
    if simulated is not None:
        summary["simulation"] = simulated
        atomic_write(out / "search.jsonl", "".join(json.dumps(r) + "\n" for r in rows))
    atomic_write(out / "search_summary.json", json.dumps(summary, indent=1) + "\n")
    search_png(run.rows, out / "search.png", sample=args.sample, target=args.target)
    fraction = summary["fraction_rescued"]
    print(f"{args.n} candidates; searched {summary['searched']} (friction_infeasible or "
          f"cannot_grasp), rescued {summary['rescued']}"
          + ("" if fraction is None else f" ({100 * fraction:.1f} %)")
          + f"; median steps of the rescued {summary['median_steps_rescued']}; "
          f"{sum(run.seconds):.1f} s over {run.num_chunks} chunks")
    for status, entry in sorted(summary["by_initial_status"].items()):
        print(f"  {status:20s} searched {entry['searched']:5d}  rescued {entry['rescued']:5d}")
    if summary["best_rescued_rho"] is not None:
        print(f"  best rescued rho* (HiGHS re-verified) {summary['best_rescued_rho']:.4f}; "
              f"largest |rho_search - rho_verified| {summary['max_abs_rho_search_minus_verified']:.2e}")
    if simulated is not None:
        print(_simulated_line(simulated))
    print(f"wrote {out / 'search.jsonl'}, {out / 'search_summary.json'}, {out / 'search.png'}")
    return 0


def _run_options(p, chunk_size: int, out: str | None, out_help: str):
    """Options of the resumable sweep commands (fig6, candidates, rank)."""
    p.add_argument("--config", help="a TOML or YAML file of this command's options "
                   "(e.g. configs/fig6.toml, configs/rank.yaml, configs/search.toml; options "
                   "given here override it)")
    p.add_argument("--out", default=out, help=out_help + (
        "" if out or "default:" in out_help else " (required)"))
    p.add_argument("--solver", default="auto", help="auto (default: on a GPU the fused IPM "
                   "kernel, else the batched IPM for FPC LPs and HiGHS for soft-finger ones: "
                   "the fastest exact choice in experiments/bench_pipeline.py), highs, pdhg, "
                   "ipm, fused-ipm")
    p.add_argument("--chunk-size", type=int, default=chunk_size,
                   help=f"work items per resumable chunk (default {chunk_size})")
    p.add_argument("--quiet", action="store_true",
                   help="no progress bar (there is none either when stderr is not a terminal)")
    p.add_argument("--restart", action="store_true",
                   help="discard a previous run in --out instead of resuming it")


def _sampling_options(p, n: int, out_help: str):
    """Options of the commands that sample candidates."""
    _grasp_options(p)
    p.add_argument("--n", type=int, default=n)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--sampler", choices=("uniform", "categorical"), default="uniform",
                   help="how contact sets are drawn: uniform (default) or categorical (the "
                   "same distribution, another random stream; earlier runs used it)")
    _run_options(p, 512, None, out_help)
