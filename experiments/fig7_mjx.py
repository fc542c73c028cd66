"""The paper's Fig. 7 experiment in MuJoCo MJX, checked against MuJoCo C.

    python experiments/fig7_mjx.py [--trials 100] [--seed 0] [--check-c 100]
        [--chunk-size N] [--engine mjx] [--precision float32] [--out experiments/results/fig7]

The Table II grasp of the stand-in (1 N, P_max = 3 mm), FPC and soft finger:
proposed (29), conventional (6), conventional at matched strength and scaled by
1.5 / 2 / 2.5 (jaxgrasp.paper.fig7). Every setting runs --trials seeded trials in
MJX (all settings of a model in one batched call, float32 physics by default);
the first --check-c of them are rerun in MuJoCo C and the group agreement is
reported. Writes fig7.json and fig7.png under --out
and prints the table. The same as `jaxgrasp simulate --keyframe table2 --out DIR`.
"""

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def main():
    from jaxgrasp.runtime.programs import enable_cache

    enable_cache()  # the program cache (README): $JAXGRASP_CACHE or ~/.cache/jaxgrasp
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--trials", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--check-c", type=int, default=100)
    parser.add_argument("--chunk-size", type=int, default=None)
    parser.add_argument("--engine", default="mjx")
    parser.add_argument("--precision", default="float32")
    parser.add_argument("--out", default=str(ROOT / "experiments" / "results" / "fig7"))
    args = parser.parse_args()
    from jaxgrasp import cli

    argv = ["simulate", "--keyframe", "table2", "--trials", str(args.trials), "--seed",
            str(args.seed), "--check-c", str(args.check_c), "--engine", args.engine,
            "--precision", args.precision, "--out", args.out]
    if args.chunk_size is not None:
        argv += ["--chunk-size", str(args.chunk_size)]
    return cli.main(argv)


if __name__ == "__main__":
    sys.exit(main())
