"""Does the score predict the outcome? rho* and feasibility of (29) against (6) and
the classical grasp metrics, checked by simulated lift trials.

    python experiments/score_vs_outcome.py [--config configs/score_vs_outcome.toml]
        [--size tiny|default|large] [--out DIR] [--restart] [--quiet]

For each object of the config: candidates sampled and solved by (29) and (6),
drawn in strata (graspable, over the torque limits, friction-infeasible by (29)
but solvable by (6)), scored by every metric; then seeded lift trials of each
candidate under two input policies (its own planned inputs; one generic
squeeze), in MuJoCo C, with a sample rerun in MJX. Writes under DIR (default
experiments/results/score_vs_outcome): candidates/ and trials/ (resumable
sweeps: a rerun continues where a run stopped), mjx_check.json, summary.json
(AUROC and Spearman per policy and score with bootstrap intervals, calibration,
disagreements), calibration.png and disagreement_*.png; prints the tables.
The method: jaxgrasp/sim/outcome.py and docs/outcome.md.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import sys
import time
import tomllib
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")  # MuJoCo's offscreen renderer, where OpenGL is

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

from jaxgrasp.core.settings import SettingsError  # noqa: E402
from jaxgrasp.io import sweep  # noqa: E402
from jaxgrasp.planning import quality  # noqa: E402
from jaxgrasp.robot import hand as hand_lib  # noqa: E402
from jaxgrasp.robot import objects  # noqa: E402
from jaxgrasp.sim import outcome, pictures, simulate  # noqa: E402
from jaxgrasp.sim import plans as plans_lib  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
STUDY_FIELDS = {"pool": int, "per_stratum": int, "trials": int, "seed": int,
                "generic_normal_N": (str, float, int), "metrics": list, "engine": str,
                "check_mjx": int, "chunk_size": int, "bootstrap": int, "pictures": int,
                "sampler": str}
GRASP_FIELDS = ("load", "cm_deviation", "p_max_object", "p_max_finger", "mu_s", "mu_m")


def candidates_sampler_names() -> tuple:
    from jaxgrasp.planning.candidates import SAMPLERS

    return SAMPLERS


class StudyConfigError(ValueError):
    """A study config that cannot be used; the message names the file and field."""


def read_config(path: Path, size: str) -> dict:
    """The config file with the [sizes.<size>] overrides applied, checked."""
    try:
        raw = tomllib.loads(Path(path).read_text())
    except (OSError, tomllib.TOMLDecodeError) as e:
        raise StudyConfigError(f"{path}: {e}") from None
    where = f"{path}"
    for key in ("hand", "fingers", "model", "objects", "grasp", "study"):
        if key not in raw:
            raise StudyConfigError(f"{where}: missing field {key!r}")
    for key, kind in (("objects", dict), ("grasp", dict), ("study", dict), ("hand", str),
                      ("model", str), ("fingers", list)):
        if not isinstance(raw[key], kind):
            raise StudyConfigError(f"{where}: {key}: expected a {kind.__name__}, got {raw[key]!r}")
    sizes = raw.pop("sizes", {})
    if not isinstance(sizes, dict) or not all(isinstance(v, dict) for v in sizes.values()):
        raise StudyConfigError(f"{where}: sizes: expected [sizes.NAME] tables of study fields")
    if size != "default":
        if size not in sizes:
            raise StudyConfigError(f"{where}: --size {size!r}: expected default or one of "
                                   f"{sorted(sizes)} (its [sizes.NAME] tables)")
        unknown = sorted(set(sizes[size]) - set(STUDY_FIELDS))
        if unknown:
            raise StudyConfigError(f"{where}: sizes.{size}.{unknown[0]}: not a study field; "
                                   f"expected one of {sorted(STUDY_FIELDS)}")
        raw["study"] = {**raw["study"], **sizes[size]}
    if raw["model"] not in ("fpc", "soft"):
        raise StudyConfigError(f"{where}: model: expected fpc or soft, got {raw['model']!r}")
    study = raw["study"]
    unknown = sorted(set(study) - set(STUDY_FIELDS))
    if unknown:
        raise StudyConfigError(f"{where}: study.{unknown[0]}: not a study field; expected one of "
                               f"{sorted(STUDY_FIELDS)}")
    for name, kind in STUDY_FIELDS.items():
        if name not in study:
            raise StudyConfigError(f"{where}: study.{name}: missing")
        if not isinstance(study[name], kind) or isinstance(study[name], bool):
            raise StudyConfigError(f"{where}: study.{name}: expected {kind}, got {study[name]!r}")
    if study["sampler"] not in candidates_sampler_names():
        raise StudyConfigError(f"{where}: study.sampler: expected one of "
                               f"{candidates_sampler_names()}, got {study['sampler']!r}")
    for name in ("pool", "per_stratum", "trials", "chunk_size", "bootstrap"):
        if study[name] < 1:
            raise StudyConfigError(f"{where}: study.{name}: expected a positive integer")
    for name in ("check_mjx", "pictures"):
        if study[name] < 0:
            raise StudyConfigError(f"{where}: study.{name}: expected an integer >= 0")
    if study["engine"] not in simulate.ENGINES:
        raise StudyConfigError(f"{where}: study.engine: expected one of {simulate.ENGINES}")
    bad = [m for m in study["metrics"] if m not in quality.METRICS]
    if bad:
        raise StudyConfigError(f"{where}: study.metrics: {bad[0]!r} is not one of {quality.METRICS}")
    g = study["generic_normal_N"]
    if isinstance(g, str) and g != "median" or not isinstance(g, str) and not 0 < g < float("inf"):
        raise StudyConfigError(f"{where}: study.generic_normal_N: expected 'median' or a "
                               f"positive force [N], got {g!r}")
    grasp = raw["grasp"]
    unknown = sorted(set(grasp) - set(GRASP_FIELDS))
    if unknown:
        raise StudyConfigError(f"{where}: grasp.{unknown[0]}: expected one of {GRASP_FIELDS}")
    if "load" not in grasp:
        raise StudyConfigError(f"{where}: grasp.load: missing (the object's weight [N])")
    for name, value in grasp.items():
        values = value if name == "cm_deviation" else [value]
        if (name == "cm_deviation" and (not isinstance(value, list) or len(value) != 3)) or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) and v >= 0 for v in values):
            raise StudyConfigError(f"{where}: grasp.{name}: expected "
                                   + ("three numbers >= 0 [m]" if name == "cm_deviation"
                                      else "a number >= 0") + f", got {value!r}")
    if not grasp["load"] > 0:
        raise StudyConfigError(f"{where}: grasp.load: expected a positive weight [N]")
    if not raw["objects"] or not all(isinstance(v, str) for v in raw["objects"].values()):
        raise StudyConfigError(f"{where}: objects: expected name = \"object spec\" lines, at "
                               "least one")
    raw["size"] = size
    return raw


def _setup(config: dict):
    hand = hand_lib.load_hand(config["hand"])
    try:
        fingers = tuple(hand.finger_index(f) for f in config["fingers"])
    except (KeyError, ValueError) as e:
        raise StudyConfigError(f"fingers: {e}") from None
    objs = {}
    for name, spec in config["objects"].items():
        try:
            objs[name] = objects.parse_object_spec(spec)
        except ValueError as e:
            raise StudyConfigError(f"objects.{name}: {e}") from None
    settings = {"model": config["model"], **{k: (tuple(v) if isinstance(v, list) else v)
                                             for k, v in config["grasp"].items()}}
    return hand, fingers, objs, settings


def candidate_stage(config, hand, fingers, objs, settings, out: Path, quiet: bool):
    study = config["study"]

    def work(names):
        return [{"object": name, **outcome.candidate_rows(
            hand, objs[name], fingers, settings, object_name=name, pool=study["pool"],
            per_stratum=study["per_stratum"], seed=study["seed"], metrics=study["metrics"],
            sampler=study["sampler"])}
                for name in names]

    decides = {key: config[key] for key in ("hand", "fingers", "model", "objects", "grasp")}
    decides |= {key: study[key] for key in ("pool", "per_stratum", "seed", "metrics", "sampler")}
    run = sweep.run(decides | {"stage": "candidates"}, list(objs), work, out / "candidates", 1,
                    quiet=quiet, label="objects")
    return run.rows


def trial_stage(config, hand, fingers, objs, settings, rows, total_normal, out: Path, quiet):
    study = config["study"]
    xml = hand_lib.mjcf_text(config["hand"])
    schedule = simulate.Schedule()
    perturbation = plans_lib.perturbation_of(settings)
    scenes = {}

    def scene(name):
        if name not in scenes:
            scenes[name] = plans_lib.scene_for(hand, xml, objs[name], fingers, settings,
                                               config["model"], schedule, "fingertips")
        return scenes[name]

    def work(items, engine=study["engine"]):
        done = []
        for name in dict.fromkeys(it["object"] for it in items):
            mine = [it for it in items if it["object"] == name]
            done += outcome.run_trials(scene(name), mine, trials=study["trials"],
                                       seed=study["seed"], load=settings["load"],
                                       perturbation=perturbation, schedule=schedule,
                                       engine=engine)
        order = {(it["object"], it["candidate"], it["policy"]): k for k, it in enumerate(items)}
        return sorted(done, key=lambda r: order[(r["object"], r["candidate"], r["policy"])])

    items = outcome.trial_items(rows, outcome.POLICIES, total_normal)
    digest = sweep.config_hash({"rows": rows})
    decides = {key: study[key] for key in ("trials", "seed", "engine")}
    run = sweep.run(decides | {"grasp": config["grasp"], "candidates_sha256": digest,
                               "generic_normal_N": total_normal, "stage": "trials"},
                    items, work, out / "trials", study["chunk_size"], quiet=quiet,
                    label="candidate-policies")
    return run.rows, items, scene, schedule, perturbation, work


def mjx_check(config, items, trial_rows, work, out: Path) -> dict | None:
    """The first check_mjx candidates' planned trials, spread over the objects,
    rerun in MJX: how often both engines give the same group."""
    count = config["study"]["check_mjx"]
    if count == 0 or config["study"]["engine"] == "mjx":
        return None
    planned = [it for it in items if it["policy"] == "planned"]
    by_object = {}
    for it in planned:
        by_object.setdefault(it["object"], []).append(it)
    picked = [it for group in itertools.zip_longest(*by_object.values()) for it in group
              if it is not None][:count]
    path = out / "mjx_check.json"
    key = sweep.config_hash({"items": picked, "trials": config["study"]["trials"]})
    if path.exists() and json.loads(path.read_text()).get("key") == key:
        return json.loads(path.read_text())
    start = time.perf_counter()
    mjx_rows = work(picked, engine="mjx")
    c_rows = {(r["object"], r["candidate"]): r for r in trial_rows if r["policy"] == "planned"}
    pairs = [(g, c) for r in mjx_rows for g, c in zip(r["groups"],
                                                       c_rows[(r["object"], r["candidate"])]["groups"])]
    record = {"key": key, "candidates": len(picked), "trials": len(pairs),
              "same_group": sum(a == b for a, b in pairs),
              "same_success": sum((a == "A") == (b == "A") for a, b in pairs),
              "pairs": {f"mjx {a} / c {b}": sum(1 for p in pairs if p == (a, b))
                        for a, b in sorted(set(pairs))},
              "seconds": time.perf_counter() - start}
    sweep.atomic_write(path, json.dumps(record, indent=1) + "\n")
    return record


def calibration_plot(summary: dict, names, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(outcome.POLICIES), figsize=(6 * len(outcome.POLICIES), 4.5),
                             sharey=True)
    for ax, policy in zip(np.atleast_1d(axes), outcome.POLICIES):
        for name in names:
            bins = summary["analysis"][policy]["scores"][name]["calibration"]
            ax.plot(np.arange(1, len(bins) + 1), [b["success_rate"] for b in bins], marker="o",
                    label=name)
        ax.set_title(f"policy: {policy}")
        ax.set_xlabel("score decile (1 = worst)")
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
    np.atleast_1d(axes)[0].set_ylabel("success rate (group A)")
    np.atleast_1d(axes)[-1].legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def disagreement_pictures(config, rows, trial_rows, cases, objs, scene, schedule, perturbation,
                          total_normal, out: Path) -> list[str]:
    """One figure per disagreement case: its first failing trial (else trial 0)."""
    import jax.random

    drawn = []
    for k, case in enumerate(cases[:config["study"]["pictures"]]):
        row = next(r for r in rows if (r["object"], r["candidate"]) == (case["object"],
                                                                         case["candidate"]))
        trial = next(t for t in trial_rows if (t["object"], t["candidate"], t["policy"])
                     == (case["object"], case["candidate"], case["policy"]))
        index = next((i for i, g in enumerate(trial["groups"]) if g != outcome.SUCCESS_GROUP), 0)
        q_desired, _ = outcome.policy_inputs(row, case["policy"], total_normal)
        inputs = simulate.draw_trials(np.asarray(row["q"]), q_desired, config["study"]["trials"],
                                      config["study"]["seed"], config["grasp"]["load"],
                                      perturbation)
        result = simulate.simulate(scene(case["object"]), inputs.take(np.array([index])),
                                   schedule, engine="c")
        if trial["engine"] == "c" and result.group[0] != trial["groups"][index]:
            raise RuntimeError(f"{case['object']} candidate {case['candidate']} trial {index}: "
                               f"re-simulated group {result.group[0]}, recorded "
                               f"{trial['groups'][index]}: the trial does not repeat")
        surface = np.asarray(objects.sample_surface(objs[case["object"]],
                                                    jax.random.PRNGKey(0), 1500)[0])
        name = f"disagreement_{k + 1}.png"
        how = pictures.trial_figure(
            out / name, scene(case["object"]), inputs, index, schedule, result.height[0], surface,
            result.group[0],
            f"{case['object']} candidate {case['candidate']} ({case['stratum']}): trial {index}, "
            f"group {result.group[0]}, success {case['success_rate']:.0%} ({case['policy']})")
        case.update(picture=name, trial=index, drawn_by=how)
        drawn.append(name)
    return drawn


def _finite(value):
    """value with every non-finite float (a -inf score bound) as None: strict JSON."""
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    if isinstance(value, float) and not np.isfinite(value):
        return None
    return value


def _interval(report, key):
    low, high = report[f"{key}_interval"]
    return f"{report[key]:.3f} [{low:.3f}, {high:.3f}]"


def format_tables(summary: dict, names) -> str:
    lines = []
    for policy in outcome.POLICIES:
        entry = summary["analysis"][policy]
        lines.append(f"\npolicy {policy}: success rate {entry['success_rate']:.3f} "
                     f"(by stratum: {entry['success_rate_by_stratum']})")
        lines.append(f"{'score':22s} {'AUROC [95% CI]':28s} {'pool-weighted AUROC':28s} "
                     f"{'Spearman [95% CI]':28s} AUROC of rho_29 minus this [paired 95% CI]")
        for name in names:
            r = entry["scores"][name]
            d = r.get("auroc_of_rho_29_minus_this")
            gap = "" if d is None else (f"{d['difference']:+.3f} [{d['interval'][0]:+.3f}, "
                                        f"{d['interval'][1]:+.3f}]")
            lines.append(f"{name:22s} {_interval(r, 'auroc'):28s} "
                         f"{_interval(r, 'auroc_pool_weighted'):28s} "
                         f"{_interval(r, 'spearman'):28s} {gap}")
    return "\n".join(lines)


def main(argv=None) -> int:
    from jaxgrasp.runtime.programs import enable_cache

    enable_cache()
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--config", default=str(ROOT / "configs" / "score_vs_outcome.toml"))
    parser.add_argument("--size", default="default")
    parser.add_argument("--out", default=str(ROOT / "experiments" / "results" / "score_vs_outcome"))
    parser.add_argument("--restart", action="store_true", help="discard the folder's earlier results")
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args(argv)
    try:
        config = read_config(Path(args.config), args.size)
        hand, fingers, objs, settings = _setup(config)
    except (StudyConfigError, hand_lib.HandError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    out = Path(args.out)
    if args.restart:
        for stage in ("candidates", "trials"):
            sweep.discard(out / stage)
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    try:
        per_object = candidate_stage(config, hand, fingers, objs, settings, out, args.quiet)
        rows = [r for entry in per_object for r in entry["rows"]]
        if not rows:
            raise StudyConfigError("study: no candidate fell in any stratum; raise study.pool")
        total_normal = outcome.generic_normal(rows, config["study"]["generic_normal_N"])
        trial_rows, items, scene, schedule, perturbation, work = trial_stage(
            config, hand, fingers, objs, settings, rows, total_normal, out, args.quiet)
    except (StudyConfigError, sweep.SweepError, SettingsError, hand_lib.HandError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    names = (*outcome.LP_SCORES, *config["study"]["metrics"])
    analysis = outcome.analyse(rows, trial_rows, names, resamples=config["study"]["bootstrap"],
                               seed=config["study"]["seed"],
                               pool={e["object"]: e["pool"] for e in per_object})
    cases = outcome.disagreements(rows, trial_rows, "rho_29", "epsilon_l1"
                                  if "epsilon_l1" in names else names[-1], "planned",
                                  top=max(10, config["study"]["pictures"]))
    summary = {"size": config["size"], "objects": config["objects"],
               "pool": {e["object"]: e["pool"] for e in per_object},
               "candidates": len(rows), "trials_per_candidate": config["study"]["trials"],
               "generic_normal_N": total_normal, "engine": config["study"]["engine"],
               "analysis": analysis, "disagreements": cases}
    summary["pictures"] = disagreement_pictures(config, rows, trial_rows, cases, objs, scene,
                                                schedule, perturbation, total_normal, out)
    summary["mjx_check"] = mjx_check(config, items, trial_rows, work, out)
    summary["seconds_this_run"] = time.perf_counter() - start
    sweep.atomic_write(out / "summary.json", json.dumps(_finite(summary), indent=1,
                                                        allow_nan=False) + "\n")
    calibration_plot(summary, names, out / "calibration.png")
    print(f"{len(rows)} candidates ({summary['pool']}), {config['study']['trials']} trials each "
          f"per policy; generic squeeze {total_normal:.3f} N total normal force")
    print(format_tables(summary, names))
    if summary["mjx_check"]:
        m = summary["mjx_check"]
        print(f"MJX check: {m['same_group']}/{m['trials']} same group, "
              f"{m['same_success']}/{m['trials']} same success")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
