"""The paper's Fig. 7 in simulation: how often a grasp lifts (outcome groups A-D)
with the proposed inputs of (29) and the conventional ones of (6).

For one posture on one object (the paper: the Table II grasp, 1 N, P_max = 3 mm)
and each contact model, `run` plans both inputs (the desired posture offset of
(30) from gamma*), then simulates seeded trials (`jaxgrasp.sim.simulate`: trial 0
unperturbed, the others with the object displaced up to P_max, its weight within
the REWS load and its CM within the CM box) of:
  * the proposed inputs (29) and the conventional inputs (6), as in the paper;
  * "matched strength": the conventional offset scaled so that its total planned
    normal force equals the proposed one's, and a sweep of conventional scale
    factors (default 1.5, 2, 2.5), which separate what the direction of the
    uncertainty-aware forces buys from squeezing harder (at Table II the
    conventional forces sit exactly on the friction limit and fail unperturbed).
The offset of (30) is linear in gamma, so scaling it scales the planned forces.
It also reports the unperturbed trial's fingertip normal forces (before the
lift, the object on the table) beside the planned internal ones, and, where
asked, how often MuJoCo's C engine gives the same group on the same trials.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from jaxgrasp.robot import contacts as contacts_lib
from jaxgrasp.sim import plans as plans_lib
from jaxgrasp.sim import simulate
from jaxgrasp.sim.plans import Plan

SCALES = (1.5, 2.0, 2.5)
MODELS = ("fpc", "soft")


def input_settings(proposed: Plan, conventional: Plan, scales=SCALES) -> list[tuple]:
    """(label, plan, scale) of every simulated input: proposed, conventional,
    matched strength, and the conventional scale sweep (only solved plans)."""
    runs = []
    if proposed.offset is not None:
        runs.append(("proposed (29)", proposed, 1.0))
    if conventional.offset is not None:
        runs.append(("conventional (6)", conventional, 1.0))
        if proposed.offset is not None:
            matched = float(proposed.normal.sum() / conventional.normal.sum())
            runs.append((f"conventional x {matched:.2f} (matched strength)", conventional, matched))
        runs += [(f"conventional x {s:g}", conventional, float(s)) for s in scales]
    return runs


def agreement(first: simulate.Outcomes, second: simulate.Outcomes) -> dict:
    """How often two engines give the same group on the same trials."""
    same = [a == b for a, b in zip(first.group, second.group)]
    return {"trials": len(same), "same_group": int(sum(same)),
            "fraction": float(np.mean(same)) if same else None,
            "pairs": {f"{a}->{b}": int(sum(1 for x, y in zip(first.group, second.group)
                                          if (x, y) == (a, b)))
                      for a in simulate.GROUPS for b in simulate.GROUPS
                      if any((x, y) == (a, b) for x, y in zip(first.group, second.group))}}


def run(hand, hand_xml: str, obj, q, fingers, settings: dict, *, models=MODELS, trials: int = 100,
        seed: int = 0, engine: str = "auto", check_c: int = 0, scales=SCALES,
        schedule: simulate.Schedule = simulate.Schedule(), chunk_size: int | None = None,
        collide: str = "fingertips", solver=None, progress=None,
        object_pose=contacts_lib.IDENTITY, precision: str = "float32", threads: int | None = None,
        stage=None) -> dict:
    """The Fig. 7 record (module docstring) for one posture: per model, the plans,
    then per input setting the group counts and per-trial records; the unperturbed
    forces against the plan; with check_c > 0 the first check_c trials of every
    setting rerun in MuJoCo C and the group agreement. settings: keyword
    arguments of contacts.grasp_problem (its `model` is replaced per model)."""
    perturbation = plans_lib.perturbation_of(settings)
    load = settings.get("load", 1.0)
    tips = plans_lib.fingertip_bodies(hand, fingers)
    out = {"engine": engine, "trials_per_setting": trials, "seed": seed, "load_N": load,
           "p_max_m": perturbation.p_max, "cm_box_m": list(perturbation.cm_box),
           "schedule": dataclasses.asdict(schedule), "collide": collide,
           "groups": "A lifted, tilt < 5 deg; B lifted, tilted or slipped; C lifted then "
                     "dropped; D never lifted (jaxgrasp/sim/simulate.py)",
           "fingertip_bodies": list(tips), "models": {}}
    start = time.perf_counter()
    for model in models:
        model_settings = {**settings, "model": model}
        proposed = plans_lib.plan(hand, obj, q, fingers, model_settings, "uncertain", solver,
                               object_pose)
        conventional = plans_lib.plan(hand, obj, q, fingers, model_settings, "conventional",
                                   solver, object_pose)
        scene = plans_lib.scene_for(hand, hand_xml, obj, fingers, settings, model, schedule,
                                 collide, object_pose)
        entry = {"plans": {p.formulation: {"status": p.status.label, "rho": p.rho,
                                           "saturated": p.rho is not None and p.rho > 1.0,
                                           "planned_normal_N": None if p.normal is None
                                           else p.normal.tolist()}
                           for p in (proposed, conventional)}, "settings": []}
        runs = input_settings(proposed, conventional, scales)
        batches = [simulate.draw_trials(q, np.asarray(q) + scale * chosen.offset, trials, seed,
                                        load, perturbation) for _, chosen, scale in runs]
        if runs:  # every setting of the model in one batched call
            everything = simulate.simulate(scene, simulate.concatenate_trials(batches), schedule, engine=engine,
                                           chunk_size=chunk_size, progress=progress,
                                           precision=precision, threads=threads, stage=stage)
            out["engine_used"] = everything.engine
            out["precision"] = everything.precision
        for k, ((label, chosen, scale), inputs) in enumerate(zip(runs, batches)):
            outcomes = everything.take(np.arange(k * trials, (k + 1) * trials))
            setting = {"inputs": label, "formulation": chosen.formulation, "scale": scale,
                       "counts": outcomes.counts(),
                       "unperturbed": {"planned_normal_N": (scale * chosen.normal).tolist(),
                                       "simulated_normal_N": outcomes.normal_forces[0].tolist(),
                                       "ratio": (outcomes.normal_forces[0]
                                                 / (scale * chosen.normal)).tolist()},
                       "trials": outcomes.records(inputs, tips)}
            if check_c:
                subset = inputs.take(np.arange(min(check_c, trials)))
                c = simulate.simulate(scene, subset, schedule, engine="c")
                mine = outcomes.take(np.arange(len(subset)))
                setting["c_engine"] = {"counts": c.counts(), **agreement(mine, c)}
            entry["settings"].append(setting)
        out["models"][model] = entry
    out["seconds"] = time.perf_counter() - start
    return out


def engine_label(record: dict) -> str:
    """The engine that ran (and its precision), or the one asked for."""
    used = record.get("engine_used", record["engine"])
    return f"{used} {record['precision']}" if record.get("precision") else used


def format_table(record: dict) -> str:
    """The group counts per model and input setting, the unperturbed forces
    against the plan, and the C-engine agreement, as text."""
    lines = [f"Fig. 7 in simulation ({engine_label(record)}, {record['trials_per_setting']} trials per "
             f"setting, {record['load_N']} N, object displaced up to {1e3 * record['p_max_m']:g} mm)"]
    for model, entry in record["models"].items():
        for formulation, p in entry["plans"].items():
            rho = "n/a" if p["rho"] is None else f"{p['rho']:.4f}"
            lines.append(f"{model:5s} plan {formulation:13s} {p['status']:20s} rho* {rho}"
                         + (" (torques saturate: rho* > 1)" if p["saturated"] else ""))
        for s in entry["settings"]:
            counts = " ".join(f"{g} {s['counts'][g]:3d}" for g in simulate.GROUPS)
            extra = ""
            if "c_engine" in s:
                c = s["c_engine"]
                extra = f"  | C engine same group {c['same_group']}/{c['trials']}"
            ratio = np.round(s["unperturbed"]["ratio"], 3).tolist()
            lines.append(f"{model:5s} {s['inputs']:42s} {counts}  unstable {s['counts']['unstable']}"
                         f"  forces/plan {ratio}{extra}")
    return "\n".join(lines)


def plot(record: dict, path) -> None:
    """Stacked bars of groups A-D per input setting, one panel per model (like Fig. 7)."""
    from jaxgrasp.paper.plot import plt

    models = list(record["models"])
    fig, axes = plt.subplots(1, len(models), figsize=(5.5 * len(models), 4.2), sharey=True,
                             squeeze=False)
    colors = {"A": "tab:green", "B": "tab:olive", "C": "tab:orange", "D": "tab:red"}
    for ax, model in zip(axes[0], models):
        rows = record["models"][model]["settings"]
        bottom = np.zeros(len(rows))
        for g in simulate.GROUPS:
            values = np.array([r["counts"][g] for r in rows])
            ax.bar(range(len(rows)), values, bottom=bottom, color=colors[g], label=g)
            bottom += values
        ax.set_xticks(range(len(rows)), [r["inputs"].replace(" (", "\n(") for r in rows],
                      rotation=30, ha="right", fontsize=7)
        ax.set_title({"fpc": "Frictional point contact", "soft": "Soft finger"}[model], fontsize=10)
    axes[0][0].set_ylabel(f"trials (of {record['trials_per_setting']})")
    axes[0][-1].legend(title="group", fontsize=8)
    fig.suptitle(f"Fig. 7 in simulation ({engine_label(record)}, {record['load_N']} N, object "
                 f"displaced up to {1e3 * record['p_max_m']:g} mm)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
