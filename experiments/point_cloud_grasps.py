"""Grasps planned on partial, noisy point clouds, verified on the true mesh.

    python experiments/point_cloud_grasps.py [--config configs/point_cloud_grasps.toml]
        [--size tiny|default] [--out DIR]

For each noise level: the true object's surface is sampled and each sensor
viewpoint keeps the samples facing it (the object is convex, so facing is
seeing); isotropic Gaussian noise is added and the views merged into one
cloud (`objects.from_point_cloud`, normals estimated and oriented towards
each point's own sensor). Candidates are planned on the cloud (sampling, IK,
contacts) and LP (29) is solved for each under two contact-position bounds:

- `perception`: P_max of each grasp from the cloud (`objects.position_bound`
  at its fingertip centres; the largest of its contacts);
- `zero`: P_max = 0, the cloud taken as exact.

Each grasp the cloud calls graspable (rho* <= 1) is then checked on the true
mesh: the contacts of the same posture on it, and HiGHS on (29) there with
P_max = 0 (the true contacts are known). A sample of each policy's
graspable grasps is simulated on the true object (MuJoCo C) with the inputs
planned on the cloud. Writes DIR/summary.json (default
experiments/results/point_cloud) and prints the table.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
import tomllib
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from jaxgrasp.core.types import Status  # noqa: E402
from jaxgrasp.lp import get_solver  # noqa: E402
from jaxgrasp.planning import candidates  # noqa: E402
from jaxgrasp.robot import contacts as contacts_lib  # noqa: E402
from jaxgrasp.robot import hand as hand_lib  # noqa: E402
from jaxgrasp.robot import objects  # noqa: E402
from jaxgrasp.sim import outcome as outcome_lib  # noqa: E402
from jaxgrasp.sim import plans as plans_lib  # noqa: E402
from jaxgrasp.sim import simulate  # noqa: E402
from jaxgrasp.solve import solve  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
POLICIES = ("perception", "zero")


class StudyConfigError(ValueError):
    pass


def read_config(path: Path, size: str) -> dict:
    try:
        config = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as e:
        raise StudyConfigError(f"--config: cannot read {path}: {e}") from e
    sizes = config.pop("sizes", {})
    if size != "default":
        if size not in sizes:
            raise StudyConfigError(f"--size: expected default or one of {sorted(sizes)}, "
                                   f"got {size!r}")
        for key, value in sizes[size].items():
            config[key] = {**config[key], **value} if isinstance(value, dict) else value
    for key in ("hand", "fingers", "object", "viewpoints", "samples", "noise", "candidates",
                "seed", "grasp", "simulate"):
        if key not in config:
            raise StudyConfigError(f"{key}: missing from {path}")
    if not all(isinstance(v, (int, float)) and v > 0 for v in config["noise"]):
        raise StudyConfigError(f"noise: expected positive numbers [m], got {config['noise']}")
    return config | {"size": size}


def view_cloud(true_obj, viewpoints, samples: int, noise: float, seed: int):
    """The merged noisy views (points (N, 3)) and each point's sensor."""
    points, normals = (np.asarray(a) for a in objects.sample_surface(
        true_obj, jax.random.PRNGKey(seed), samples))
    rng = np.random.default_rng(seed)
    seen, sensors = [], []
    for v in np.asarray(viewpoints, float):
        facing = np.sum(normals * (v - points), axis=1) > 0
        seen.append(points[facing] + rng.normal(0.0, noise, (facing.sum(), 3)))
        sensors.append(np.repeat(v[None], facing.sum(), axis=0))
    return np.concatenate(seen), np.concatenate(sensors)


@jax.jit
def _bounds(cloud, centres):
    return jax.vmap(jax.vmap(objects.position_bound, (None, 0)), (None, 0))(cloud, centres)


def true_problems(hand, true_obj, q, fingers, settings):
    touch = jax.jit(jax.vmap(lambda qq: contacts_lib.posture_contacts(
        hand, qq, true_obj, fingers, "fpc")))(jnp.asarray(q))
    problem = contacts_lib.grasp_problem(touch.contacts, hand, batch=len(q),
                                         **{**settings, "p_max_object": 0.0})
    return problem, np.asarray(touch.signed_distance)


def simulate_sample(hand, hand_name, true_obj, fingers, settings, q, offsets, trials, seed):
    """Success rates (group A) of the planned inputs q + offset on the true object."""
    schedule = simulate.Schedule()
    scene = plans_lib.scene_for(hand, hand_lib.mjcf_text(hand_name), true_obj, fingers,
                                settings, "fpc", schedule, "fingertips")
    # No displacement beyond the cloud's own error: the plan made on the cloud
    # meets the true object where it is; weight and CM vary as in the REWS.
    perturbation = plans_lib.perturbation_of({**settings, "p_max_object": 0.0})
    rates = []
    for qq, offset in zip(q, offsets):
        inputs = simulate.draw_trials(np.asarray(qq), np.asarray(qq) + np.asarray(offset), trials,
                                      seed, settings["load"], perturbation)
        outcome = simulate.simulate(scene, inputs, schedule, engine="c")
        rates.append(float(np.mean([g == outcome_lib.SUCCESS_GROUP for g in outcome.group])))
    return rates


def run_noise(config, hand, fingers, true_obj, noise: float) -> dict:
    clock = time.perf_counter()
    points, sensors = view_cloud(true_obj, config["viewpoints"], config["samples"], noise,
                                 config["seed"])
    cloud = objects.from_point_cloud(points, noise=noise, viewpoint=sensors)
    settings = {**config["grasp"], "p_max_object": 0.0}
    highs = get_solver("highs")
    result = candidates.generate(hand, cloud, fingers, config["candidates"], settings,
                                 seed=config["seed"], solver=highs,
                                 sampler=config.get("sampler", "uniform"))
    reach = np.asarray(result.reachable)
    q = np.asarray(result.q)
    centres = np.asarray(jax.vmap(lambda qq: hand_lib.tip_centers(hand, qq))(jnp.asarray(q)))
    bounds = np.asarray(_bounds(cloud, jnp.asarray(centres[:, list(fingers)])))
    grasp_bound = bounds.max(axis=1)
    perceived = dataclasses.replace(result.problem, p_max_object=jnp.asarray(grasp_bound))
    statuses = {"zero": np.where(reach, np.asarray(result.solution.status), int(Status.UNREACHABLE))}
    solutions = {"zero": result.solution, "perception": solve(perceived, solver=highs)}
    statuses["perception"] = np.where(reach, np.asarray(solutions["perception"].status),
                                      int(Status.UNREACHABLE))
    truth_problem, gap = true_problems(hand, true_obj, q, fingers, config["grasp"])
    truth = np.asarray(solve(truth_problem, solver=highs).status)
    entry = {"noise_m": noise, "cloud_points": int(len(points)), "reachable": int(reach.sum()),
             "bound_median_m": float(np.median(grasp_bound[reach])) if reach.any() else None,
             "fingertip_gap_on_truth_median_m": float(np.median(np.abs(gap[reach])))
             if reach.any() else None}
    rng = np.random.default_rng(config["seed"])
    for policy in POLICIES:
        graspable = np.flatnonzero(statuses[policy] == int(Status.GRASPABLE))
        stays = truth[graspable] == int(Status.GRASPABLE)
        entry[policy] = {"graspable_on_cloud": int(graspable.size),
                         "graspable_on_truth": int(stays.sum()),
                         "share_on_truth": float(stays.mean()) if graspable.size else None}
        pick = rng.permutation(graspable)[:config["simulate"]["per_group"]]
        offsets = np.asarray(solutions[policy].readout.desired_posture_offset)[pick]
        rates = simulate_sample(hand, config["hand"], true_obj, fingers, config["grasp"],
                                q[pick], offsets,
                                config["simulate"]["trials"], config["seed"]) if pick.size else []
        entry[policy]["simulated"] = int(pick.size)
        entry[policy]["simulated_success_rate"] = float(np.mean(rates)) if rates else None
    both = statuses["zero"] == int(Status.GRASPABLE)
    entry["zero_only"] = int(np.sum(both & (statuses["perception"] != int(Status.GRASPABLE))))
    entry["seconds"] = time.perf_counter() - clock
    return entry


def main(argv=None) -> int:
    from jaxgrasp.runtime.programs import enable_cache

    enable_cache()
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--config", default=str(ROOT / "configs" / "point_cloud_grasps.toml"))
    parser.add_argument("--size", default="default")
    parser.add_argument("--out", default=str(ROOT / "experiments" / "results" / "point_cloud"))
    args = parser.parse_args(argv)
    try:
        config = read_config(Path(args.config), args.size)
        hand = hand_lib.load_hand(config["hand"])
        fingers = tuple(hand.finger_index(f) for f in config["fingers"])
        true_obj = objects.parse_object_spec(config["object"])
    except (StudyConfigError, hand_lib.HandError, objects.ObjectError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    rows = []
    for noise in config["noise"]:
        rows.append(run_noise(config, hand, fingers, true_obj, float(noise)))
        print(json.dumps(rows[-1]), flush=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.json").write_text(json.dumps({"config": config, "rows": rows}, indent=1) + "\n")
    print("\n| noise [mm] | cloud points | reachable | median P_max [mm] | policy | graspable "
          "on cloud | graspable on truth | share | simulated success |")
    print("| ---: | ---: | ---: | ---: | --- | ---: | ---: | ---: | ---: |")
    for r in rows:
        for policy in POLICIES:
            e = r[policy]
            share = "-" if e["share_on_truth"] is None else f"{100 * e['share_on_truth']:.1f} %"
            sim = ("-" if e["simulated_success_rate"] is None
                   else f"{100 * e['simulated_success_rate']:.0f} % ({e['simulated']})")
            bound = "-" if r["bound_median_m"] is None else f"{1e3 * r['bound_median_m']:.2f}"
            print(f"| {1e3 * r['noise_m']:.1f} | {r['cloud_points']} | {r['reachable']} | "
                  f"{bound} | {policy} | {e['graspable_on_cloud']} | {e['graspable_on_truth']} | "
                  f"{share} | {sim} |")
    print(f"wrote {out / 'summary.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
