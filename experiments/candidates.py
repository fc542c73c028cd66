"""Grasp candidates from sampling to rho* in one batched run, on the cylinder and a mesh.

    python experiments/candidates.py [--n 4096] [--solver highs] [--objects cylinder egg]

For each object: n contact sets for the stand-in's thumb, index and middle
fingertips, IK, contacts and the batched LP (29) (FPC, Table II setting). Each
object runs twice in one process: the first run includes JAX compilation, the
second is warm. Writes experiments/results/candidates_<device>.json and prints
a table of stage times and statuses.
"""

from __future__ import annotations

import argparse
import json
import platform
from collections import Counter
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

from jaxgrasp.planning import candidates  # noqa: E402
from jaxgrasp.robot import objects
from jaxgrasp.robot import hand as hand_lib  # noqa: E402
from jaxgrasp.lp import get_solver  # noqa: E402

OBJECTS = {"cylinder": "cylinder:r=0.038,h=0.025", "puck": "puck"}
RESULTS = Path(__file__).resolve().parent / "results"


def main(argv=None):
    from jaxgrasp.runtime.programs import enable_cache

    enable_cache()  # the program cache (README): $JAXGRASP_CACHE or ~/.cache/jaxgrasp
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=4096)
    parser.add_argument("--solver", default="highs")
    parser.add_argument("--model", default="fpc")
    parser.add_argument("--objects", nargs="+", default=list(OBJECTS))
    parser.add_argument("--tag", default="")
    args = parser.parse_args(argv)
    hand = hand_lib.load_hand("kanazawa_standin")
    fingers = tuple(hand.finger_index(f) for f in ("thumb", "index", "middle"))
    device = jax.devices()[0].platform
    rows = []
    for name in args.objects:
        obj = objects.parse_object_spec(OBJECTS.get(name, name))
        for run in ("cold", "warm"):
            result = candidates.generate(hand, obj, fingers, args.n, {"model": args.model},
                                         seed=0 if run == "cold" else 1,
                                         solver=get_solver(args.solver))
            counts = Counter(s.label for s in result.solution.statuses)
            rho = np.asarray(result.solution.rho)
            rows.append({"object": name, "run": run, "n": args.n, "solver": args.solver,
                         "model": args.model, "seconds": result.seconds,
                         "total_seconds": sum(result.seconds.values()),
                         "statuses": dict(counts),
                         "best_rho": float(np.nanmin(rho)) if np.isfinite(rho).any() else None})
            print(f"{name:9s} {run:5s} total {rows[-1]['total_seconds']:7.1f} s  " +
                  "  ".join(f"{k} {v:6.1f}" for k, v in result.seconds.items()) +
                  f"  {dict(counts)}", flush=True)
    out = RESULTS / f"candidates_{device}{args.tag}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"machine": platform.machine(), "device": str(jax.devices()[0]),
                               "cpu_count": __import__("os").cpu_count(), "rows": rows},
                              indent=2) + "\n")
    print(f"\n| object | run | n | sample s | IK + contacts s | LP ({args.solver}) s | total s | "
          "graspable | cannot_grasp | friction_inf. | unreachable | best rho* |")
    print("| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for r in rows:
        s, c = r["seconds"], r["statuses"]
        print(f"| {r['object']} | {r['run']} | {r['n']} | {s['sample']:.1f} | {s['ik_contacts']:.1f} | "
              f"{s['lp']:.1f} | {r['total_seconds']:.1f} | {c.get('graspable', 0)} | "
              f"{c.get('cannot_grasp', 0)} | {c.get('friction_infeasible', 0)} | "
              f"{c.get('unreachable', 0)} | "
              f"{'-' if r['best_rho'] is None else format(r['best_rho'], '.4f')} |")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
