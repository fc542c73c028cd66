"""The paper's Fig. 6: largest supportable load against the largest CM deviation.

Sec. V-A: the REWS is the zero wrench and W [0, -1, 0, +-P_CM, 0, +-P_CM]
(docs/paper.md), i.e. a load W along -y with a CM box of half-widths (P_CM, 0, P_CM)
(rews.load_vertices). Every row of (29) is positively homogeneous in (W, gamma)
(docs/paper.md), so rho*(W) = W rho*(1 N) and the largest supportable load is
W_max = 1 / rho*(1 N): one LP per point (P_max, P_CM), no bisection. A point
whose LP is friction-infeasible at 1 N is infeasible at every W > 0: W_max = 0
(its status says so). Points that are not solved (invalid input, solver not
converged) get W_max = None with their status, never a number.

The grasp is the Table II grasp on the calibrated stand-in hand (a stand-in:
the paper's hand geometry is unpublished), P°max = P^Fmax = P_max.
"""

from __future__ import annotations

import dataclasses
import time

import jax
import numpy as np

from jaxgrasp.core.types import Status
from jaxgrasp.paper import table2
from jaxgrasp.solve import solve

P_MAX_MM = (0.0, 1.0, 2.0, 3.0)
MODELS = ("fpc", "soft")
CM_MAX_MM = 20.0
CM_POINTS = 201


@dataclasses.dataclass(frozen=True)
class Fig6:
    """A sweep: for each model, P_max and CM deviation, rho*(1 N), W_max and a status.

    p_max_mm (np,), cm_mm (nd,); rho, load (nm, np, nd) with NaN where unsolved;
    status (nm, np, nd) Status values; seconds: wall time (per model, or per chunk)."""

    models: tuple
    p_max_mm: np.ndarray
    cm_mm: np.ndarray
    rho: np.ndarray
    load: np.ndarray
    status: np.ndarray
    seconds: dict

    def records(self):
        """One JSON-ready row per point, model-major then P_max then CM (`points` order)."""
        rows = []
        for m, model in enumerate(self.models):
            for p, p_max in enumerate(self.p_max_mm):
                for d, cm in enumerate(self.cm_mm):
                    rows.append(_row({"model": model, "p_max_mm": float(p_max), "cm_mm": float(cm)},
                                     self.rho[m, p, d], int(self.status[m, p, d])))
        return rows


def _row(point: dict, rho: float, status: int) -> dict:
    status = Status(status)
    solved = status in (Status.GRASPABLE, Status.CANNOT_GRASP)
    load = 1.0 / rho if solved else (0.0 if status == Status.FRICTION_INFEASIBLE else None)
    return {**point, "status": status.label, "rho_1N": float(rho) if solved else None,
            "max_load_N": None if load is None else float(load)}


def points(models=MODELS, p_max_mm=P_MAX_MM, cm_max_mm: float = CM_MAX_MM,
           cm_points: int = CM_POINTS) -> list[dict]:
    """The sweep's work items: {model, p_max_mm, cm_mm}, model-major, then P_max, then CM."""
    cm_mm = np.linspace(0.0, cm_max_mm, cm_points)
    return [{"model": model, "p_max_mm": float(p), "cm_mm": float(c)}
            for model in models for p in p_max_mm for c in cm_mm]


def problems(model: str, p_max_m, cm_m, hand=None):
    """Batched Table II problems (1 N), one per (P_max [m], CM deviation [m]) pair,
    on `hand` (default: the stand-in, its problem from the program cache)."""
    base = table2.table2_problem(model, "uncertain", hand=hand)
    p_flat, cm_flat = np.ravel(p_max_m), np.ravel(cm_m)
    batch = p_flat.size
    rews = jax.device_put(np.stack([rews_vertices(1.0, c) for c in cm_flat]))

    def tile(a):
        # On the host, then one transfer: jnp.broadcast_to (and jnp.asarray of
        # a numpy array) would each be a small compiled program per leaf shape.
        return jax.device_put(np.array(np.broadcast_to(np.asarray(a), (batch,) + np.shape(a))))

    return dataclasses.replace(
        jax.tree_util.tree_map(tile, base), rews=rews,
        p_max_object=jax.device_put(p_flat), p_max_finger=jax.device_put(p_flat))


def rews_vertices(load: float, cm: float) -> np.ndarray:
    """(5, 6) REWS of Sec. V-A: the zero wrench and load [0, -1, 0, +-cm, 0, +-cm]."""
    signs = [(s1, s2) for s1 in (1.0, -1.0) for s2 in (1.0, -1.0)]
    corners = [[0.0, -1.0, 0.0, s1 * cm, 0.0, s2 * cm] for s1, s2 in signs]
    return load * np.array([[0.0] * 6] + corners)


def solve_points(items: list[dict], solver=None, hand=None, seconds: dict | None = None
                 ) -> list[dict]:
    """One row per item ({model, p_max_mm, cm_mm}), in order: one batched `solve`
    per contact model among the items (the two models' LPs differ in shape).
    Adds each model's wall time to `seconds` when given."""
    rows = [None] * len(items)
    for model in dict.fromkeys(item["model"] for item in items):
        start = time.perf_counter()
        idx = [i for i, item in enumerate(items) if item["model"] == model]
        p = np.array([items[i]["p_max_mm"] for i in idx]) * 1e-3
        cm = np.array([items[i]["cm_mm"] for i in idx]) * 1e-3
        solution = solve(problems(model, p, cm, hand), solver=solver)
        rho, status = np.asarray(solution.rho), np.asarray(solution.status)
        for k, i in enumerate(idx):
            rows[i] = _row(items[i], rho[k], int(status[k]))
        if seconds is not None:
            seconds[model] = seconds.get(model, 0.0) + time.perf_counter() - start
    return rows


def from_rows(rows: list[dict], seconds: dict) -> Fig6:
    """The Fig6 arrays of a complete sweep's rows (in `points` order)."""
    models = tuple(dict.fromkeys(r["model"] for r in rows))
    p_max_mm = np.array(list(dict.fromkeys(r["p_max_mm"] for r in rows)))
    cm_mm = np.array(list(dict.fromkeys(r["cm_mm"] for r in rows)))
    shape = (len(models), p_max_mm.size, cm_mm.size)
    if len(rows) != np.prod(shape):
        raise ValueError(f"expected {np.prod(shape)} rows for a full grid, got {len(rows)}")
    rho = np.array([np.nan if r["rho_1N"] is None else r["rho_1N"] for r in rows]).reshape(shape)
    load = np.array([np.nan if r["max_load_N"] is None else r["max_load_N"] for r in rows])
    status = np.array([Status.from_label(r["status"]) for r in rows]).reshape(shape)
    return Fig6(models=models, p_max_mm=p_max_mm, cm_mm=cm_mm, rho=rho,
                load=load.reshape(shape), status=status, seconds=seconds)


def sweep(models=MODELS, p_max_mm=P_MAX_MM, cm_max_mm: float = CM_MAX_MM,
          cm_points: int = CM_POINTS, solver=None, hand=None) -> Fig6:
    """Solve every point in memory (one batched `solve` per contact model); the
    CLI runs the same `solve_points` in resumable chunks (sweep.run)."""
    seconds = {}
    rows = solve_points(points(models, p_max_mm, cm_max_mm, cm_points), solver, hand, seconds)
    return from_rows(rows, seconds)


def tolerated_p_max(load_n: float, model: str = "fpc", cm_mm: float = 0.0, p_max_mm_max=6.0,
                    step_mm: float = 0.05, solver=None, hand=None) -> dict:
    """Largest P_max [mm] at which a `load_n` object with CM deviation `cm_mm` is
    still supported (the paper: 2 N, perfect CM, FPC -> 2 mm), from W_max(P_max)
    on a grid (one batched solve), linearly interpolated where it crosses load_n."""
    grid = np.arange(0.0, p_max_mm_max + step_mm / 2, step_mm)
    batch = problems(model, grid * 1e-3, np.full(grid.size, cm_mm * 1e-3), hand)
    solution = solve(batch, solver=solver)
    status = np.asarray(solution.status)
    solved = np.isin(status, [Status.GRASPABLE, Status.CANNOT_GRASP])
    loads = np.where(solved, 1.0 / np.asarray(solution.rho), 0.0)
    above = np.flatnonzero(loads >= load_n)
    if above.size == 0:
        value = 0.0
    elif above[-1] == grid.size - 1:
        value = float(grid[-1])  # at least the grid's end
    else:
        k = above[-1]
        value = float(grid[k] + (loads[k] - load_n) / (loads[k] - loads[k + 1]) * step_mm)
    return {"load_N": load_n, "model": model, "cm_mm": cm_mm, "p_max_mm": value,
            "grid_end_mm": float(grid[-1]), "loads_at_grid": loads.tolist()}


def claims(result: Fig6, tolerated: dict | None = None) -> list[dict]:
    """The paper's Sec. V-A statements, each with what we measured and whether it holds."""
    load = np.where(np.isnan(result.load), -np.inf, result.load)
    tol = 1e-9
    falls = np.diff(load, axis=2) <= tol * np.maximum(1.0, np.abs(load[:, :, :-1]))
    ordered = np.diff(load, axis=1) <= tol * np.maximum(1.0, np.abs(load[:, :-1]))
    out = [
        {"claim": "at a constant P_max the supportable load decreases as the CM deviation grows",
         "measured": f"non-increasing on {falls.mean() * 100:.1f} % of the steps along the "
                     f"{len(result.models) * result.p_max_mm.size} curves",
         "holds": bool(falls.all())},
        {"claim": "a larger P_max supports a smaller load at the same CM deviation",
         "measured": f"ordered by P_max at {ordered.all(axis=1).mean() * 100:.1f} % of the "
                     "(model, CM deviation) points",
         "holds": bool(ordered.all())},
    ]
    if set(result.models) >= {"fpc", "soft"}:
        fpc, soft = load[result.models.index("fpc")], load[result.models.index("soft")]
        ratio = np.nanmedian(np.where(fpc > 0, soft / np.where(fpc > 0, fpc, 1.0), np.nan))
        out.append({"claim": "soft finger contact supports more than FPC (load, CM deviation, "
                             "contact uncertainty)",
                    "measured": f"soft >= FPC at {(soft >= fpc - tol).mean() * 100:.1f} % of the "
                                f"points; median soft / FPC load ratio {ratio:.2f}",
                    "holds": bool(np.all(soft >= fpc - tol))})
    if tolerated is not None:
        out.append({"claim": "a 2 N object with perfect CM estimation tolerates at most 2 mm of "
                             "contact uncertainty (FPC; the paper's hand)",
                    "measured": f"our stand-in: a {tolerated['load_N']:g} N object with perfect CM "
                                f"tolerates at most {tolerated['p_max_mm']:.2f} mm (FPC)",
                    "holds": None})
    return out


def write(result: Fig6, found: list, outdir, tolerated: dict | None = None) -> dict:
    """fig6.csv (one row per point), fig6.json (points, claims, timings) and fig6.png."""
    import csv
    import json
    from pathlib import Path

    from jaxgrasp.paper.plot import fig6_png

    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    rows = result.records()
    paths = {"csv": outdir / "fig6.csv", "json": outdir / "fig6.json", "png": outdir / "fig6.png"}
    with open(paths["csv"], "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    paths["json"].write_text(json.dumps({
        "hand": "kanazawa_standin (a stand-in: the paper's hand geometry is unpublished)",
        "grasp": "Table II (38 mm cylinder; thumb, index, middle on C1, C2, C3)",
        "rews": "zero wrench and W [0, -1, 0, +-P_CM, 0, +-P_CM]; max load = 1 / rho*(1 N)",
        "claims": found, "tolerated": tolerated, "seconds": result.seconds, "points": rows},
        separators=(",", ":")) + "\n")
    fig6_png(result, paths["png"])
    return paths


def format_summary(result: Fig6, found: list) -> str:
    """Loads at the ends of each curve and the claims, as text."""
    lines = ["Fig. 6: largest supportable load [N] vs largest CM deviation (Table II grasp,",
             "STAND-IN hand: the paper's hand geometry is unpublished)", ""]
    lines.append(f"{'model':6}{'P_max mm':>10}{'load @ 0 mm':>14}"
                 f"{'load @ ' + format(result.cm_mm[-1], 'g') + ' mm':>16}")
    for m, model in enumerate(result.models):
        for p, p_max in enumerate(result.p_max_mm):
            first, last = result.load[m, p, 0], result.load[m, p, -1]
            lines.append(f"{model:6}{p_max:>10g}{first:>14.4f}{last:>16.4f}")
    lines += ["", "The paper's claims beside ours:"]
    for c in found:
        verdict = {True: "holds", False: "DOES NOT HOLD", None: "compare"}[c["holds"]]
        lines.append(f"- {c['claim']}: {c['measured']} [{verdict}]")
    solve_time = ", ".join(f"{k} {v:.1f} s" for k, v in result.seconds.items())
    lines.append(f"\n{result.load.size} LPs, batched per contact model and chunk ({solve_time})")
    return "\n".join(lines)
