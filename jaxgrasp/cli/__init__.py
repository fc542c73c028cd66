"""The `jaxgrasp` command: a thin layer over the Python API.

  jaxgrasp solve CASE.json [--json] [--solver highs|ipm|pdhg|auto]
  jaxgrasp solve CASES.jsonl --json        one JSON object per input line, in order
  jaxgrasp table2 [--json]                 the paper's Table II beside ours (stand-in hand)
  jaxgrasp hands [HAND ...] [--json]        the registered hands and what each provides
  jaxgrasp case --hand H --object O (--q Q | --keyframe K) [--fingers F,..] > case.json
                                           the grasp case of a hand posture on an object
  jaxgrasp candidates --hand H --object O --n N [--fingers F,..] --out DIR
                                           sample N contact sets, IK, rho* for each
  jaxgrasp rank --hand H --object O --n N [--top K] [--metrics NAME ...] --out DIR
                                           rank candidates by rho* (29), max load, max CM deviation
  jaxgrasp score --hand H --object O --n N --out DIR
                                           rank with every classical metric (epsilon, robust epsilon, ...)
  jaxgrasp search --hand H --object O --n N [--steps S] [--target T] --out DIR
                                           posture search where (29) fails or rho* > 1
  jaxgrasp capacity CASE(.json|.jsonl) (--load | --cm-box DX,DY,DZ | --force FX,FY,FZ) [--json]
                                           the largest REWS scale t supported with rho <= 1
  jaxgrasp fig6 [--out DIR] [--p-max MM,..] [--cm-max MM] [--cm-points N]
                                           the paper's Fig. 6 on the stand-in (CSV, JSON, PNG)
  jaxgrasp simulate (--q Q | --keyframe K) [--trials N] [--engine auto|mjx|mjx-warp|c|c-serial] [--check-c N] --out DIR
                                           the paper's Fig. 7 in MJX: outcome groups A-D of the
                                           proposed (29) and conventional (6) inputs
  jaxgrasp launch --coordinator HOST:PORT --num-processes N --process-id P SWEEP ...
                                           one of N processes of a sweep (ids from SLURM under
                                           srun); the processes share the --out folder

fig6, candidates, rank and search are resumable sweeps: --config FILE (TOML or YAML)
gives their options, --chunk-size the work per chunk, --quiet silences the
progress bar, and rerunning the command after an interruption resumes it
(--restart discards the previous run instead).

Compiled programs are kept in ${XDG_CACHE_HOME:-~/.cache}/jaxgrasp between
runs; JAXGRASP_CACHE=DIR moves the cache, JAXGRASP_CACHE=off disables it.

Exit status: 0 when every case was read and solved (whatever its grasp status),
1 when some case had bad input (each gets its own error line or record),
2 for a bad command line (including a hand, object, finger or posture it names
that cannot be used; the message names the option), 3 when `launch` could not
start (a peer that did not come within --timeout, a mismatch between processes).
"""

from __future__ import annotations

import argparse
import sys

from jaxgrasp.cli.cases import cmd_capacity, cmd_solve
from jaxgrasp.cli.common import _enable_x64, _grasp_options, _posture_options
from jaxgrasp.cli.hands import cmd_case, cmd_hands, cmd_simulate, cmd_table2
from jaxgrasp.cli.launch import add_parser as _add_launch
from jaxgrasp.cli.sweeps import (_engine_options, _run_options, _sampling_options, _simulate_options,
                                 cmd_candidates, cmd_fig6, cmd_rank, cmd_search, default_out)


def build_parser() -> argparse.ArgumentParser:
    from jaxgrasp.planning import quality
    from jaxgrasp.io.config import OptionParser

    parser = OptionParser(prog="jaxgrasp", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("solve", help="solve LP (29)/(6) for a grasp case (.json) or cases (.jsonl)")
    p.add_argument("case", help="a .json case file or a .jsonl file of cases, one per line")
    p.add_argument("--json", action="store_true", help="print JSON (one object per case)")
    p.add_argument("--solver", default="highs",
                   help="LP solver: highs (default, float64 reference), ipm, fused-ipm, pdhg, "
                   "or auto (on a GPU the fused IPM kernel, else the IPM for FPC, HiGHS for soft)")
    p.add_argument("--sensitivity", action="store_true",
                   help="also d rho*/d(P_max, mu, REWS, tau_max, contact positions) "
                   "(envelope theorem, from the solve's own primal and dual solution)")
    p.set_defaults(func=cmd_solve)
    p = sub.add_parser("table2", help="reproduce the paper's Table II (on a stand-in hand)")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=cmd_table2)
    p = sub.add_parser("hands", help="the registered hands (or given hand files) and what "
                       "each provides")
    p.add_argument("hand", nargs="*", help="registry names, MJCF / URDF files or hand "
                   "descriptions (.toml / .yaml; default: every registered hand)")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=cmd_hands)
    p = sub.add_parser("case", help="write the grasp case of a hand posture on an object")
    _grasp_options(p)
    _posture_options(p)
    p.add_argument("--pretty", action="store_true", help="indent the JSON")
    p.set_defaults(func=cmd_case)
    p = sub.add_parser("candidates", help="sample contact sets, IK, batched rho*",
                       allow_abbrev=False)
    _sampling_options(p, 4096, "output folder (candidates.jsonl, one record per candidate; "
                      "config.toml; the run's manifest and chunks)")
    p.set_defaults(func=cmd_candidates, parser=p)
    for name, metrics, text in (
            ("rank", [], "rank sampled candidates by rho* (29), max load, max CM"),
            ("score", list(quality.METRICS), "rank sampled candidates with every classical "
             "quality metric beside rho* (29): rank --metrics with all of them")):
        p = sub.add_parser(name, help=text, allow_abbrev=False)
        _sampling_options(p, 1024, "output folder (rank.jsonl, rank_summary.json, rank.png, "
                          "config.toml; the run's manifest and chunks)")
        p.add_argument("--top", type=int, default=10)
        p.add_argument("--metrics", nargs="*", default=metrics, choices=quality.METRICS,
                       metavar="NAME", help="classical quality metrics to add to every record "
                       "and compare with rho* (29) in the summary (default: "
                       + (", ".join(metrics) or "none") + "; any of "
                       + ", ".join(quality.METRICS) + ")")
        _simulate_options(p)
        p.set_defaults(func=cmd_rank, parser=p)
    p = sub.add_parser("search", help="posture search from candidates that are friction-"
                       "infeasible or cannot grasp (optax), re-verified by HiGHS",
                       allow_abbrev=False)
    _sampling_options(p, 256, "output folder (search.jsonl, search_summary.json, search.png, "
                      "config.toml; the run's manifest and chunks)")
    p.add_argument("--steps", type=int, default=200, help="step limit per candidate")
    p.add_argument("--target", type=float, default=1.0, help="stop at rho* <= target")
    p.add_argument("--learning-rate", type=float, default=0.004, help="Adam step size [rad]")
    p.add_argument("--contact-tol", type=float, default=1e-4,
                   help="largest fingertip-surface error of a proposed grasp [m]")
    p.add_argument("--project-iterations", type=int, default=4,
                   help="IK iterations per step that put the fingertips back on the surface")
    p.add_argument("--optimise-pose", action="store_true",
                   help="also search the object pose relative to the hand")
    p.add_argument("--sample", type=int, default=24, help="candidates drawn in search.png")
    _simulate_options(p)
    p.set_defaults(func=cmd_search, parser=p)
    p = sub.add_parser("simulate", help="simulated trials (MJX) of the proposed (29) and "
                       "conventional (6) inputs at a posture: the paper's Fig. 7",
                       allow_abbrev=False)
    _grasp_options(p, model_choices=("fpc", "soft", "both"), model_default="both",
                   formulation=False)
    _posture_options(p)
    p.add_argument("--trials", type=int, default=100, help="seeded trials per input setting "
                   "(trial 0 unperturbed)")
    p.add_argument("--seed", type=int, default=0)
    _engine_options(p, "")
    p.add_argument("--check-c", type=int, default=0,
                   help="rerun the first N trials of every setting in MuJoCo C and report "
                   "the group agreement")
    p.add_argument("--scales", default="1.5,2,2.5",
                   help="conventional scale factors simulated besides matched strength")
    p.add_argument("--collide", choices=["fingertips", "all"], default="fingertips",
                   help="hand geoms that touch the object (default: the fingertips)")
    p.add_argument("--solver", default="highs", help="highs (default), ipm, fused-ipm, pdhg, auto")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--out", required=True,
                   help="output folder (fig7.json, fig7.png; experiments/fig7_mjx.py writes "
                   "the committed experiments/results/fig7) (required)")
    p.set_defaults(func=cmd_simulate)
    p = sub.add_parser("capacity", help="largest REWS scale t with rho <= 1 (one LP per case)")
    p.add_argument("case", help="a .json case file or a .jsonl file of cases")
    p.add_argument("--load", action="store_true", help="scale the whole REWS (largest load)")
    p.add_argument("--cm-box", help="CM-box half-widths DX,DY,DZ [m] scaled by t, at the case's load")
    p.add_argument("--force", help="an extra force FX,FY,FZ [N] at the CM scaled by t")
    p.add_argument("--json", action="store_true")
    p.add_argument("--solver", default="highs", help="highs (default), ipm, fused-ipm, pdhg, auto")
    p.set_defaults(func=cmd_capacity)
    p = sub.add_parser("fig6", help="the paper's Fig. 6 (max load vs CM deviation) on the stand-in",
                       allow_abbrev=False)
    p.add_argument("--p-max", default="0,1,2,3", help="P_max values [mm] (default 0,1,2,3)")
    p.add_argument("--cm-max", type=float, default=20.0, help="largest CM deviation [mm]")
    p.add_argument("--cm-points", type=int, default=201, help="CM-deviation points per curve")
    _run_options(p, 4096, None, "output folder (fig6.csv/json/png, config.toml; the run's "
                 "manifest and chunks; default: runs/fig6-HASH, HASH the first 8 hex digits "
                 "of the options' hash, so that other options never share a folder)")
    p.set_defaults(func=cmd_fig6, parser=p)
    _add_launch(sub)
    return parser


def main(argv=None, *, before_sweep=None) -> int:
    """The command line `argv` (default sys.argv[1:]) -> exit status.

    before_sweep(args): called by a sweep command once its options are checked
    and its inputs loaded, just before its chunks run (`launch` meets its
    peers and starts jax.distributed there); a non-zero return is the exit
    status and the sweep does not run."""
    from jaxgrasp.io import config

    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser().parse_args(argv)
    if hasattr(args, "parser"):
        try:
            config.apply(args.parser, args, argv, args.command)
        except config.ConfigError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        if args.out is None and args.command == "fig6":
            args.out = default_out(args.parser, args)
        if args.out is None:
            print("error: --out: expected an output folder (the option, or `out` in --config)",
                  file=sys.stderr)
            return 2
    _enable_x64()
    from jaxgrasp.runtime.programs import enable_cache

    enable_cache()  # $JAXGRASP_CACHE, else ~/.cache/jaxgrasp (programs.py)
    args.before_sweep = before_sweep
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
