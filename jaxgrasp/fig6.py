"""The paper's Fig. 6: largest supportable load against the largest CM deviation.

Sec. V-A: the REWS is the zero wrench and W [0, -1, 0, +-P_CM, 0, +-P_CM]
(NOTES.md), i.e. a load W along -y with a CM box of half-widths (P_CM, 0, P_CM)
(rews.load_vertices). Every row of (29) is positively homogeneous in (W, gamma)
(NOTES.md), so rho*(W) = W rho*(1 N) and the largest supportable load is
W_max = 1 / rho*(1 N): one LP per point (P_max, P_CM), no bisection. A point
whose LP is friction-infeasible at 1 N is infeasible at every W > 0: W_max = 0
(its status says so). Points that are not solved (invalid input, solver not
converged) get W_max = None with their status, never a number.

The grasp is the Table II grasp on the calibrated stand-in hand (a stand-in:
the paper's hand geometry is unpublished), P°max = P^Fmax = P_max.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from . import table2
from .solve import solve
from .types import Status

P_MAX_MM = (0.0, 1.0, 2.0, 3.0)
MODELS = ("fpc", "soft")
CM_MAX_MM = 20.0
CM_POINTS = 201


@dataclasses.dataclass(frozen=True)
class Fig6:
    """A sweep: for each model, P_max and CM deviation, rho*(1 N), W_max and a status.

    p_max_mm (np,), cm_mm (nd,); rho, load (nm, np, nd) with NaN where unsolved;
    status (nm, np, nd) Status values."""

    models: tuple
    p_max_mm: np.ndarray
    cm_mm: np.ndarray
    rho: np.ndarray
    load: np.ndarray
    status: np.ndarray
    seconds: dict

    def records(self):
        """One JSON-ready row per point."""
        rows = []
        for m, model in enumerate(self.models):
            for p, p_max in enumerate(self.p_max_mm):
                for d, cm in enumerate(self.cm_mm):
                    status = Status(int(self.status[m, p, d]))
                    rho, load = self.rho[m, p, d], self.load[m, p, d]
                    rows.append({"model": model, "p_max_mm": float(p_max), "cm_mm": float(cm),
                                 "status": status.label,
                                 "rho_1N": None if np.isnan(rho) else float(rho),
                                 "max_load_N": None if np.isnan(load) else float(load)})
        return rows


def problems(model: str, p_max_m: np.ndarray, cm_m: np.ndarray, hand=None):
    """Batched Table II problems (1 N) over a grid of P_max and CM deviation [m]."""
    hand = table2.standin_hand() if hand is None else hand
    base = table2.table2_problem(model, "uncertain", hand=hand)
    p_grid, cm_grid = np.meshgrid(p_max_m, cm_m, indexing="ij")
    p_flat, cm_flat = p_grid.ravel(), cm_grid.ravel()
    batch = p_flat.size
    rews = jnp.asarray(np.stack([rews_vertices(1.0, c) for c in cm_flat]))

    def tile(a):
        return jnp.broadcast_to(jnp.asarray(a), (batch,) + jnp.shape(a))

    return dataclasses.replace(
        jax.tree_util.tree_map(tile, base), rews=jnp.asarray(rews),
        p_max_object=jnp.asarray(p_flat), p_max_finger=jnp.asarray(p_flat))


def rews_vertices(load: float, cm: float) -> np.ndarray:
    """(5, 6) REWS of Sec. V-A: the zero wrench and load [0, -1, 0, +-cm, 0, +-cm]."""
    signs = [(s1, s2) for s1 in (1.0, -1.0) for s2 in (1.0, -1.0)]
    corners = [[0.0, -1.0, 0.0, s1 * cm, 0.0, s2 * cm] for s1, s2 in signs]
    return load * np.array([[0.0] * 6] + corners)


def sweep(models=MODELS, p_max_mm=P_MAX_MM, cm_max_mm: float = CM_MAX_MM,
          cm_points: int = CM_POINTS, solver=None, hand=None) -> Fig6:
    """Solve every point; one batched `solve` per contact model (the two models'
    LPs have different shapes)."""
    import time

    p_max_mm = np.asarray(p_max_mm, float)
    cm_mm = np.linspace(0.0, cm_max_mm, cm_points)
    rho = np.full((len(models), p_max_mm.size, cm_mm.size), np.nan)
    status = np.zeros(rho.shape, int)
    seconds = {}
    for m, model in enumerate(models):
        start = time.perf_counter()
        batch = problems(model, p_max_mm * 1e-3, cm_mm * 1e-3, hand)
        solution = solve(batch, solver=solver)
        seconds[model] = time.perf_counter() - start
        rho[m] = np.asarray(solution.rho).reshape(rho.shape[1:])
        status[m] = np.asarray(solution.status).reshape(rho.shape[1:])
    load = np.where(np.isin(status, [Status.GRASPABLE, Status.CANNOT_GRASP]), 1.0 / rho, np.nan)
    load = np.where(status == Status.FRICTION_INFEASIBLE, 0.0, load)
    return Fig6(models=tuple(models), p_max_mm=p_max_mm, cm_mm=cm_mm, rho=rho, load=load,
                status=status, seconds=seconds)


def tolerated_p_max(load_n: float, model: str = "fpc", cm_mm: float = 0.0, p_max_mm_max=6.0,
                    step_mm: float = 0.05, solver=None, hand=None) -> dict:
    """Largest P_max [mm] at which a `load_n` object with CM deviation `cm_mm` is
    still supported (the paper: 2 N, perfect CM, FPC -> 2 mm), from W_max(P_max)
    on a grid (one batched solve), linearly interpolated where it crosses load_n."""
    grid = np.arange(0.0, p_max_mm_max + step_mm / 2, step_mm)
    batch = problems(model, grid * 1e-3, np.array([cm_mm * 1e-3]), hand)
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

    from .plot import fig6_png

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
    lines.append(f"\n{result.load.size} LPs, one batched solve per contact model ({solve_time})")
    return "\n".join(lines)
