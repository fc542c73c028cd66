"""Grasp-candidate ranking: rho* of (29), the largest load, the largest CM deviation,
and the conventional rho* of (6) beside them.

Scores per candidate (all batched):
  rho_uncertain: rho* of (29) at the settings' load; the ranking key (lower is better);
  max_load_N: the largest supportable load, settings' load / rho* (homogeneity, docs/paper.md);
  max_cm_mm: the largest CM box half-width (x and z, as in Sec. V-A) at the settings'
    load with rho <= 1 (the capacity LP, `capacity.cm_directions`);
  rho_conventional: rho* of (6) for the same contacts;
  and, asked for by name (`metrics`), the classical quality metrics of
  `planning.quality` (epsilon_l1, epsilon_linf, robust_epsilon,
  wrench_space_volume, min_singular_value).
Unsolved scores are None with the candidate's status (never NaN in records).
`agreement` compares the uncertainty-aware ranking with the conventional one:
Spearman's rank correlation over candidates solved by both, and the pairs among
the top K whose order the two LPs swap.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import scipy.stats

from jaxgrasp import capacity
from jaxgrasp.planning import quality
from jaxgrasp.core.types import Formulation, Status
from jaxgrasp.planning import candidates
from jaxgrasp.solve import solve

CM_UNIT = 1e-3  # [m]: max_cm_mm = t * 1 mm


@dataclasses.dataclass(frozen=True)
class Ranking:
    """order: candidate positions best first (solved ones, by rho_uncertain); scores
    (n,) arrays with NaN where unsolved; status (n,) of (29); result: the
    candidates when ranked in memory (`rank`), None when built from records."""

    order: np.ndarray
    rho_uncertain: np.ndarray
    rho_conventional: np.ndarray
    max_load: np.ndarray
    max_cm_mm: np.ndarray
    status: np.ndarray
    result: candidates.CandidateResult | None = None
    metrics: dict = dataclasses.field(default_factory=dict)  # name -> (n,) NaN where unset

    def metrics_spearman(self) -> dict:
        """Spearman's correlation of each classical metric with rho* of (29)
        over the candidates that have both (None below 3): a good metric
        correlates negatively, lower rho* being better."""
        out = {}
        for name, values in self.metrics.items():
            both = np.isfinite(values) & np.isfinite(self.rho_uncertain)
            out[name] = (float(scipy.stats.spearmanr(values[both],
                                                     self.rho_uncertain[both]).statistic)
                         if both.sum() >= 3 else None)
        return out


def _solved(status):
    return np.isin(status, [Status.GRASPABLE, Status.CANNOT_GRASP])


def _num(value):
    return None if not np.isfinite(value) else float(value)


def score(result: candidates.CandidateResult, hand, settings: dict, solver=None,
          metrics=()) -> list[dict]:
    """The candidates' records (`CandidateResult.records`) with their scores:
    rho_uncertain, rho_conventional, max_load_N, max_cm_mm (None where unsolved),
    and each of `metrics` (`quality.METRICS`; None where unreachable).
    `result` must be of formulation (29) (`rank` and the CLI make it so)."""
    status = np.asarray(result.solution.status)
    rho = np.where(_solved(status), np.asarray(result.solution.rho), np.nan)
    problem = result.problem
    conventional = solve(problem.replace(formulation=Formulation.CONVENTIONAL), solver=solver)
    conv_status = np.where(result.reachable, np.asarray(conventional.status), Status.UNREACHABLE)
    rho_conv = np.where(_solved(conv_status), np.asarray(conventional.rho), np.nan)
    rews = np.asarray(problem.rews)
    base, direction = zip(*(capacity.cm_directions(r, (CM_UNIT, 0.0, CM_UNIT)) for r in rews))
    cm = capacity.solve_capacity(problem, np.stack(base), np.stack(direction), solver=solver,
                                 mask=_solved(status), check_base=False)
    cm_ok = np.asarray(cm.status) == capacity.CapacityStatus.OPTIMAL
    max_cm = np.where(cm_ok, np.asarray(cm.t), np.nan)
    load = settings.get("load", 1.0)
    max_load = np.where(_solved(status), load / rho, np.where(
        status == Status.FRICTION_INFEASIBLE, 0.0, np.nan))
    rows = result.records(hand)
    values = classical_metrics(problem, np.asarray(result.reachable), metrics)
    for i, row in enumerate(rows):
        row.update(rho_uncertain=_num(rho[i]), rho_conventional=_num(rho_conv[i]),
                   max_load_N=_num(max_load[i]), max_cm_mm=_num(max_cm[i]),
                   **{name: _num(v[i]) for name, v in values.items()})
    return rows


def classical_metrics(problem, reachable, metrics) -> dict:
    """{name: (B,) values, NaN where unreachable} of `quality.grasp_metrics`
    for a batch of candidate problems (their contacts, friction and P_max)."""
    if not metrics:
        return {}
    c = problem.contacts
    shape = np.shape(c.position)[:1]
    values = quality.grasp_metrics(
        c.position, c.normal, np.broadcast_to(np.asarray(problem.mu_s), shape), metrics,
        model=problem.model, mu_m=np.broadcast_to(np.asarray(problem.mu_m), shape),
        facets=problem.facets, tangent=c.tangent,
        p_max=np.broadcast_to(np.asarray(problem.p_max_object), shape))
    return {name: np.where(reachable, v, np.nan) for name, v in values.items()}


def from_records(rows: list[dict], result=None) -> Ranking:
    """The Ranking of scored records (`score`), in their order (position i = rows[i])."""
    def column(key):
        return np.array([np.nan if r[key] is None else r[key] for r in rows], float)

    status = np.array([int(Status.from_label(r["status"])) for r in rows], int)
    rho = column("rho_uncertain")
    solved = np.flatnonzero(_solved(status))
    order = solved[np.argsort(rho[solved], kind="stable")]
    names = [name for name in quality.METRICS if rows and name in rows[0]]
    return Ranking(order=order, rho_uncertain=rho, rho_conventional=column("rho_conventional"),
                   max_load=column("max_load_N"), max_cm_mm=column("max_cm_mm"), status=status,
                   result=result, metrics={name: column(name) for name in names})


def rank(hand, obj, fingers, n, settings: dict, seed: int = 0, solver=None, metrics=()):
    """Generate n candidates and score every reachable one, in memory; returns
    (Ranking, scored records). The CLI runs `score` on chunks (sweep.run)."""
    settings = {**settings, "formulation": "uncertain"}
    result = candidates.generate(hand, obj, fingers, n, settings, seed=seed, solver=solver)
    rows = score(result, hand, settings, solver, metrics)
    return from_records(rows, result), rows


def agreement(ranking: Ranking, top: int = 10) -> dict:
    """Spearman correlation of the (29) and (6) rankings, and swapped pairs in the top K."""
    both = np.isfinite(ranking.rho_uncertain) & np.isfinite(ranking.rho_conventional)
    rho_s = (float(scipy.stats.spearmanr(ranking.rho_uncertain[both],
                                         ranking.rho_conventional[both]).statistic)
             if both.sum() >= 3 else None)
    head = [i for i in ranking.order[:top] if both[i]]
    swaps = [(int(i), int(j)) for a, i in enumerate(head) for j in head[a + 1:]
             if ranking.rho_conventional[i] > ranking.rho_conventional[j]]
    conventional_best = (int(np.flatnonzero(both)[np.argmin(ranking.rho_conventional[both])])
                         if both.any() else None)
    where = (int(np.flatnonzero(ranking.order == conventional_best)[0])
             if conventional_best is not None and conventional_best in ranking.order else None)
    return {"solved_by_both": int(both.sum()), "spearman": rho_s, "top": top,
            "metrics_spearman_with_rho": ranking.metrics_spearman(),
            "swapped_pairs_in_top": swaps, "conventional_best": conventional_best,
            "conventional_best_rank_by_29": where}


def records(ranking: Ranking, rows: list[dict]) -> list[dict]:
    """The scored records best first, then the unsolved, each with its `rank`."""
    ranked = set(ranking.order.tolist())
    rest = [i for i in range(len(rows)) if i not in ranked]
    out = []
    for position, i in enumerate(list(ranking.order) + rest):
        out.append({**rows[i], "rank": position + 1 if position < len(ranking.order) else None})
    return out
