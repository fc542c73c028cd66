"""Does a grasp score predict the simulated outcome? The parts of the score
against outcome study (`experiments/score_vs_outcome.py`, docs/outcome.md).

For candidate grasps of an object (`planning.candidates`), the study compares
scores, each computed before any simulation:

  rho_29: rho* of the uncertainty-aware LP (29) (lower is better; where (29)
    has no solution, the worst score);
  feasible_29: 1 where (29) calls the grasp graspable (rho* <= 1), else 0;
  rho_6: rho* of the conventional LP (6), the same way;
  the classical metrics of `planning.quality` (epsilon L1 and L-infinity, the
    robust epsilon, the wrench-space volume, the smallest singular value of G);

with the outcome of seeded trials in simulation (`simulate`), under two input
policies (`POLICIES`):

  planned: each grasp's own inputs, the desired posture of (30) from the
    internal wrenches of (29) where (29) has a solution, else of (6);
  generic: one squeeze for every grasp: the internal wrenches of (6) scaled so
    that their total normal force is the same value for every grasp (the
    offset of (30) is linear in gamma, so scaling it scales the forces).

A trial succeeds when its outcome is group A (lifted and held, tilt < 5 deg).
Candidates are drawn in strata (`STRATA`) so that the set holds grasps that
(29) calls graspable, grasps over the torque limits (rho* > 1), and grasps
that (29) calls friction-infeasible while (6) has a solution.
"""

from __future__ import annotations

import functools

import numpy as np

from jaxgrasp.core.types import Formulation, Status
from jaxgrasp.planning import candidates as candidates_lib
from jaxgrasp.planning import prediction, quality, rank
from jaxgrasp.runtime import devices, lanes
from jaxgrasp.sim import simulate
from jaxgrasp.solve import solve

STRATA = ("graspable", "over_torque", "friction_29_only")
POLICIES = ("planned", "generic")
LP_SCORES = ("rho_29", "feasible_29", "rho_6")
SUCCESS_GROUP = "A"
_SOLVED = (int(Status.GRASPABLE), int(Status.CANNOT_GRASP))


def stratum_of(status_29, status_6) -> np.ndarray:
    """Each candidate's stratum (`STRATA`), "" where it belongs to none: IK
    failed, or (6) has no solution (no generic squeeze exists for it)."""
    status_29, status_6 = np.asarray(status_29), np.asarray(status_6)
    solved_6 = np.isin(status_6, _SOLVED)  # the generic squeeze needs (6)'s forces
    return np.select([(status_29 == Status.GRASPABLE) & solved_6,
                      (status_29 == Status.CANNOT_GRASP) & solved_6,
                      (status_29 == Status.FRICTION_INFEASIBLE) & solved_6],
                     list(STRATA), default="")


def select(strata, per_stratum: int, seed: int) -> np.ndarray:
    """Up to `per_stratum` candidates of each stratum, drawn at random (seeded),
    in increasing candidate order."""
    strata = np.asarray(strata)
    rng = np.random.default_rng(seed)
    chosen = [rng.permutation(np.flatnonzero(strata == s))[:per_stratum] for s in STRATA]
    return np.sort(np.concatenate(chosen)).astype(int)


def _normal_forces(solution, contacts) -> np.ndarray:
    """(B, nc) normal components of the internal contact forces E gamma*."""
    internal = np.asarray(solution.readout.internal_wrenches)[..., :3]
    return np.sum(internal * np.asarray(contacts.normal), axis=-1)


def _listed(a, ok: bool):
    return np.asarray(a, float).tolist() if ok else None


def _value(a, ok: bool):
    return float(a) if ok and np.isfinite(a) else None


def candidate_rows(hand, obj, fingers, settings: dict, *, object_name: str, pool: int,
                   per_stratum: int, seed: int, metrics=quality.METRICS, solver=None,
                   sampler: str = "uniform") -> dict:
    """Sample `pool` candidates of `fingers` on `obj`, solve (29) and (6) for
    each, select the study's candidates (`stratum_of`, `select`) and compute
    their scores and both plans. Returns {"rows": one JSON-ready row per
    selected candidate, "pool": the pool's counts per stratum and status}.
    settings: keyword arguments of `contacts.grasp_problem` (model, load,
    cm_deviation, P_max...); sampler: `candidates.sample_contact_sets`."""
    settings = {**settings, "formulation": "uncertain", "with_stiffness": True}
    result = candidates_lib.generate(hand, obj, fingers, pool, settings, seed=seed, solver=solver,
                                     sampler=sampler)
    status_29 = np.asarray(result.solution.status)
    conventional = solve(result.problem.replace(formulation=Formulation.CONVENTIONAL),
                         solver=solver)
    status_6 = np.where(result.reachable, np.asarray(conventional.status), Status.UNREACHABLE)
    strata = stratum_of(status_29, status_6)
    chosen = select(strata, per_stratum, seed)
    counts = {"strata": {s: int(np.sum(strata == s)) for s in STRATA},
              "status_29": {Status(v).label: int(np.sum(status_29 == v)) for v in Status},
              "status_6": {Status(v).label: int(np.sum(status_6 == v)) for v in Status}}
    if chosen.size == 0:
        return {"rows": [], "pool": counts}
    # The metrics' batch padded to its bucket (repeating the first candidate), so
    # that objects with different stratum counts run the same compiled programs.
    padded = np.concatenate([chosen, np.full(lanes.batch_size(chosen.size) - chosen.size,
                                             chosen[0])])
    values = rank.classical_metrics(devices.take(result.problem, padded),
                                    result.reachable[padded], tuple(metrics))
    normal_29 = _normal_forces(result.solution, result.problem.contacts)
    normal_6 = _normal_forces(conventional, result.problem.contacts)
    offset_29 = np.asarray(result.solution.readout.desired_posture_offset)
    offset_6 = np.asarray(conventional.readout.desired_posture_offset)
    rho_29, rho_6 = np.asarray(result.solution.rho), np.asarray(conventional.rho)
    rows = []
    for k, i in enumerate(chosen):
        ok_29, ok_6 = bool(status_29[i] in _SOLVED), bool(status_6[i] in _SOLVED)
        rows.append({
            "object": object_name, "candidate": int(i), "stratum": str(strata[i]),
            "q": np.asarray(result.q[i], float).tolist(),
            "status_29": Status(status_29[i]).label, "status_6": Status(status_6[i]).label,
            "rho_29": _value(rho_29[i], ok_29), "rho_6": _value(rho_6[i], ok_6),
            "feasible_29": float(status_29[i] == Status.GRASPABLE),
            "offset_29": _listed(offset_29[i], ok_29), "offset_6": _listed(offset_6[i], ok_6),
            "normal_29_N": _listed(normal_29[i], ok_29), "normal_6_N": _listed(normal_6[i], ok_6),
            "points": np.asarray(result.points[i], float).tolist(),
            "normals": np.asarray(result.normals[i], float).tolist(),
            **{name: _value(v[k], True) for name, v in values.items()}})
    return {"rows": rows, "pool": counts}


def planned_total_normal(row: dict) -> float:
    """Total planned normal force [N] of the `planned` policy's inputs."""
    return float(np.sum(row["normal_29_N"] if row["offset_29"] is not None else row["normal_6_N"]))


def generic_normal(rows: list[dict], value) -> float:
    """The generic squeeze's total normal force [N]: `value`, or with "median"
    the median of the planned policy's totals over `rows`."""
    if isinstance(value, str) and value == "median":
        totals = [planned_total_normal(r) for r in rows]
        if not totals:
            raise ValueError("generic_normal_N: 'median' needs at least one candidate")
        return float(np.median(totals))
    value = float(value)
    if not (np.isfinite(value) and value > 0):
        raise ValueError(f"generic_normal_N: expected 'median' or a positive force [N], got {value}")
    return value


def policy_inputs(row: dict, policy: str, total_normal: float) -> tuple[np.ndarray, str]:
    """(q_desired, the LP its inputs come from) of a candidate under a policy."""
    q = np.asarray(row["q"], float)
    if policy == "planned":
        if row["offset_29"] is not None:
            return q + np.asarray(row["offset_29"]), "(29)"
        return q + np.asarray(row["offset_6"]), "(6)"
    if policy == "generic":
        total_6 = float(np.sum(row["normal_6_N"]))
        if not total_6 > 0:
            raise ValueError(f"normal_6_N: candidate {row['candidate']} of {row['object']}: (6) "
                             f"plans a total normal force of {total_6} N; the generic squeeze "
                             "scales it, so it must be positive")
        scale = total_normal / total_6
        return q + scale * np.asarray(row["offset_6"]), "(6) scaled"
    raise ValueError(f"policy: expected one of {POLICIES}, got {policy!r}")


def trial_items(rows: list[dict], policies, total_normal: float) -> list[dict]:
    """One work item per candidate and policy: the posture and its set point."""
    items = []
    for row in rows:
        for policy in policies:
            q_desired, source = policy_inputs(row, policy, total_normal)
            items.append({"object": row["object"], "candidate": row["candidate"],
                          "policy": policy, "inputs_from": source, "q": row["q"],
                          "q_desired": q_desired.tolist()})
    return items


def run_trials(scene: simulate.Scene, items: list[dict], *, trials: int, seed: int, load: float,
               perturbation: simulate.Perturbation, schedule: simulate.Schedule,
               engine: str = "c", chunk_size: int = 64) -> list[dict]:
    """Simulate `trials` seeded trials of every item (one object's scene; the
    same draws for every item, so candidates meet equal perturbations);
    one row per item: groups, trial statuses and the success count."""
    batches = [simulate.draw_trials(np.asarray(it["q"]), np.asarray(it["q_desired"]), trials, seed,
                                    load, perturbation) for it in items]
    inputs = simulate.TrialInputs(*(np.concatenate([getattr(b, f) for b in batches])
                                    for f in ("q", "q_desired", "object_offset", "weight",
                                              "cm_offset")))
    outcomes = simulate.simulate(scene, inputs, schedule, engine=engine, chunk_size=chunk_size)
    out = []
    for k, item in enumerate(items):
        groups = outcomes.group[k * trials:(k + 1) * trials]
        out.append({key: item[key] for key in ("object", "candidate", "policy", "inputs_from")}
                   | {"engine": engine, "groups": groups,
                      "successes": sum(g == SUCCESS_GROUP for g in groups), "trials": trials})
    return out


def score_columns(rows: list[dict], names) -> dict:
    """{name: (n,) score, higher better}: -rho for rho_29 and rho_6, the value
    itself otherwise; a candidate without the score (an LP with no solution,
    a metric that is undefined) gets -inf, the worst, so that it is judged,
    not dropped."""
    out = {}
    for name in names:
        values = np.array([np.nan if r.get(name) is None else r[name] for r in rows], float)
        if name in ("rho_29", "rho_6"):
            values = -values
        out[name] = np.where(np.isfinite(values), values, -np.inf)
    return out


def outcome_table(rows: list[dict], trial_rows: list[dict], policy: str):
    """(success rates (n,), per-trial successes (n, trials)) of `rows` under a policy."""
    by_key = {(t["object"], t["candidate"]): t for t in trial_rows if t["policy"] == policy}
    picked = [by_key[(r["object"], r["candidate"])] for r in rows]
    success = np.array([[g == SUCCESS_GROUP for g in t["groups"]] for t in picked], bool)
    return success.mean(axis=1), success


def trial_auroc(score, success, weights=None) -> float:
    """AUROC of predicting each trial's success (success (n, trials)) from its
    candidate's score (n,); weights (n,): each candidate's weight."""
    success = np.asarray(success, bool)
    repeat = functools.partial(np.repeat, repeats=success.shape[1])
    return prediction.auroc(repeat(np.asarray(score, float)), success.reshape(-1),
                            None if weights is None else repeat(np.asarray(weights, float)))


def pool_weights(rows: list[dict], pool: dict) -> np.ndarray:
    """(n,) each candidate's weight in its object's sampled pool: the pool's
    count of its stratum over the study's count (`candidate_rows` "pool"),
    so that weighted statistics describe the pool rather than the strata's
    equal shares."""
    drawn = {}
    for r in rows:
        drawn[(r["object"], r["stratum"])] = drawn.get((r["object"], r["stratum"]), 0) + 1
    return np.array([pool[r["object"]]["strata"][r["stratum"]] / drawn[(r["object"], r["stratum"])]
                     for r in rows], float)


def auroc_difference(first, second, success, *, resamples: int, seed: int) -> dict:
    """AUROC(first) - AUROC(second) on the same trials, with the paired
    bootstrap interval (both scores resampled by the same candidates)."""
    def diff(a, b, s):
        return trial_auroc(a, s) - trial_auroc(b, s)

    return {"difference": diff(first, second, success),
            "interval": prediction.bootstrap_interval(diff, first, second, success,
                                                      resamples=resamples, seed=seed)}


def analyse(rows: list[dict], trial_rows: list[dict], names, policies=POLICIES, *,
            resamples: int = 1000, seed: int = 0, reference: str = "rho_29",
            pool: dict | None = None) -> dict:
    """Per policy and score: AUROC of predicting a trial's success (bootstrap
    over candidates), Spearman's correlation with the success rate, each with
    its 95 % interval, the calibration by deciles; the same AUROC per object
    and per stratum; the AUROC of `reference` minus each other score's, with
    the paired interval; with `pool` (per object, `candidate_rows`' "pool"),
    the AUROC weighted to the sampled pool (`pool_weights`) with its
    interval; and each policy's success rate per stratum."""
    scores = score_columns(rows, names)
    weights = None if pool is None else pool_weights(rows, pool)
    objects = sorted({r["object"] for r in rows})
    out = {}
    for policy in policies:
        rate, success = outcome_table(rows, trial_rows, policy)
        entry = {"success_rate": float(rate.mean()),
                 "success_rate_by_stratum": {
                     s: float(rate[[r["stratum"] == s for r in rows]].mean())
                     if any(r["stratum"] == s for r in rows) else None for s in STRATA},
                 "scores": {}}
        for name in names:
            report = prediction.report(scores[name], rate, success, resamples=resamples, seed=seed)
            report["auroc_by_object"] = {}
            for obj in objects:
                mask = np.array([r["object"] == obj for r in rows])
                report["auroc_by_object"][obj] = trial_auroc(scores[name][mask], success[mask])
            report["auroc_by_stratum"] = {}
            for stratum in STRATA:
                mask = np.array([r["stratum"] == stratum for r in rows])
                report["auroc_by_stratum"][stratum] = (
                    trial_auroc(scores[name][mask], success[mask]) if mask.any() else None)
            if weights is not None:
                report["auroc_pool_weighted"] = trial_auroc(scores[name], success, weights)
                report["auroc_pool_weighted_interval"] = prediction.bootstrap_interval(
                    trial_auroc, scores[name], success, weights, resamples=resamples, seed=seed)
            if reference in scores and name != reference:
                report[f"auroc_of_{reference}_minus_this"] = auroc_difference(
                    scores[reference], scores[name], success, resamples=resamples, seed=seed)
            entry["scores"][name] = report
        out[policy] = entry
    return out


def disagreements(rows: list[dict], trial_rows: list[dict], first: str, second: str,
                  policy: str, top: int) -> list[dict]:
    """The `top` candidates whose percentile ranks under two scores differ most,
    with both scores, both percentiles and the success rate under `policy`."""
    scores = score_columns(rows, (first, second))
    rate, _ = outcome_table(rows, trial_rows, policy)

    def percentile(v):
        import scipy.stats
        return (scipy.stats.rankdata(v) - 0.5) / v.size

    gap = percentile(scores[first]) - percentile(scores[second])
    order = np.argsort(-np.abs(gap), kind="stable")[:top]
    return [{"object": rows[i]["object"], "candidate": rows[i]["candidate"],
             "stratum": rows[i]["stratum"], first: rows[i].get(first), second: rows[i].get(second),
             f"{first}_percentile": float(percentile(scores[first])[i]),
             f"{second}_percentile": float(percentile(scores[second])[i]),
             "success_rate": float(rate[i]), "policy": policy} for i in order]
