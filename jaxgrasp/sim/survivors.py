"""Simulated checks of the grasps that survive ranking or search (`--simulate` of
`jaxgrasp rank` and `jaxgrasp search`).

For every selected record (a posture q of the given fingers), the inputs of (29)
are planned at q (the desired posture of (30), `plans.plan_many`: one batched
solve for all), then `trials`
seeded trials (trial 0 unperturbed; the others with the object displaced up to
P_max, its weight within the load and its CM within the CM box; the same draws
for every grasp, so grasps are compared on equal trials) run through one batched
`simulate.simulate` call. Each record gets a "simulation" entry: the plan's
status, the unperturbed trial's group, the counts A-D, and the fraction lifted
(A + B); records not selected get None.
"""

from __future__ import annotations

import numpy as np

from jaxgrasp.robot import contacts as contacts_lib
from jaxgrasp.sim import plans as plans_lib
from jaxgrasp.sim import simulate


def check(hand, hand_xml: str, obj, fingers, settings: dict, rows: list[dict], selected, *,
          trials: int = 10, seed: int = 0, engine: str = "auto", chunk_size: int | None = None,
          collide: str = "fingertips", solver=None, object_pose=contacts_lib.IDENTITY,
          schedule: simulate.Schedule = simulate.Schedule(), progress=None,
          precision: str = "float32", threads: int | None = None, stage=None) -> list[dict]:
    """rows with a "simulation" entry each (module docstring); `selected`: the
    positions in rows to simulate."""
    settings = {**settings, "formulation": "uncertain"}
    perturbation = plans_lib.perturbation_of(settings)
    load = settings.get("load", 1.0)
    chosen = [i for i in range(len(rows)) if i in selected]
    out = [{**row, "simulation": None} for row in rows]
    if not chosen:
        return out
    postures = np.array([np.asarray(rows[i]["q"], float) for i in chosen])
    plans = plans_lib.plan_many(hand, obj, postures, fingers, settings, "uncertain", solver,
                                object_pose)
    batches = [simulate.draw_trials(q, q + p.offset, trials, seed, load, perturbation)
               for q, p in zip(postures, plans) if p.offset is not None]
    outcomes = None
    if batches:
        scene = plans_lib.scene_for(hand, hand_xml, obj, fingers, settings, settings["model"],
                               schedule, collide, object_pose)
        outcomes = simulate.simulate(scene, simulate.concatenate_trials(batches), schedule,
                                     engine=engine, chunk_size=chunk_size, progress=progress,
                                     precision=precision, threads=threads, stage=stage)
    start = 0
    for i, p in zip(chosen, plans):
        entry = {"engine": outcomes.engine if outcomes is not None else None, "trials": trials, "plan_status": p.status.label,
                 "plan_rho": p.rho}
        if p.offset is None:
            entry.update(group=None, counts=None, lifted=None)
        else:
            groups = outcomes.group[start:start + trials]
            status = outcomes.status[start:start + trials]
            counts = {g: groups.count(g) for g in simulate.GROUPS}
            counts["unstable"] = status.count("unstable")
            entry.update(group=groups[0], counts=counts,
                         lifted=(counts["A"] + counts["B"]) / trials)
            start += trials
        out[i]["simulation"] = entry
    return out


def summary(rows: list[dict]) -> dict:
    """Counts over the simulated records: grasps, unperturbed groups, mean lifted."""
    sims = [r["simulation"] for r in rows if r.get("simulation")]
    planned = [s for s in sims if s["counts"] is not None]
    return {"simulated": len(sims), "not_planned": len(sims) - len(planned),
            "unperturbed_groups": {g: sum(1 for s in planned if s["group"] == g)
                                   for g in simulate.GROUPS},
            "mean_lifted": float(np.mean([s["lifted"] for s in planned])) if planned else None}
