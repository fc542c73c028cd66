"""Figures (matplotlib, non-interactive Agg backend): files only, no windows."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

MODEL_TITLES = {"fpc": "Frictional point contact", "soft": "Soft finger contact"}


def fig6_png(result, path, note: str = "stand-in hand (the paper's hand geometry is unpublished)"):
    """The paper's Fig. 6 layout: FPC above, soft finger below; one curve per P_max of
    the largest supportable load [N] against the largest CM deviation [mm]."""
    fig, axes = plt.subplots(len(result.models), 1, figsize=(6.0, 3.2 * len(result.models)),
                             sharex=True, squeeze=False)
    for m, (model, ax) in enumerate(zip(result.models, axes[:, 0])):
        for p, p_max in enumerate(result.p_max_mm):
            load = result.load[m, p]
            ok = ~np.isnan(load)
            ax.plot(result.cm_mm[ok], load[ok], label=f"P_max = {p_max:g} mm")
        ax.set_title(MODEL_TITLES.get(model, model), fontsize=10)
        ax.set_ylabel("max. supportable load [N]")
        ax.set_ylim(bottom=0.0)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    axes[-1, 0].set_xlabel("max. CM deviation P_CMmax [mm]")
    fig.suptitle(f"Fig. 6 (ours): Table II grasp, {note}", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def ranking_png(ranking, path):
    """Distribution of rho* (29) and (6) over the solved candidates, and (29) vs (6)."""
    fig, (left, right) = plt.subplots(1, 2, figsize=(10.0, 3.8))
    both = np.isfinite(ranking.rho_uncertain) & np.isfinite(ranking.rho_conventional)
    finite = np.concatenate([ranking.rho_uncertain[np.isfinite(ranking.rho_uncertain)],
                             ranking.rho_conventional[np.isfinite(ranking.rho_conventional)]])
    low, high = (finite.min(), finite.max()) if finite.size else (0.1, 10.0)
    bins = np.geomspace(max(low, 1e-3), max(high, 2 * low, 1e-2), 40)
    left.hist(ranking.rho_uncertain[np.isfinite(ranking.rho_uncertain)], bins=bins, alpha=0.7,
              label="rho* of (29), with uncertainty")
    left.hist(ranking.rho_conventional[np.isfinite(ranking.rho_conventional)], bins=bins,
              alpha=0.7, label="rho* of (6), conventional")
    left.axvline(1.0, color="k", lw=0.8)
    left.set_xscale("log")
    left.set_xlabel("rho* (required / available joint torque), log scale")
    left.set_ylabel("candidates")
    left.legend(fontsize=8)
    right.scatter(ranking.rho_conventional[both], ranking.rho_uncertain[both], s=6)
    right.set_xscale("log")
    right.set_yscale("log")
    right.axhline(1.0, color="k", lw=0.8)
    right.set_xlabel("rho* of (6)")
    right.set_ylabel("rho* of (29)")
    right.grid(alpha=0.3)
    fig.suptitle("Candidate scores (stand-in hand); (6) also solves candidates that (29) "
                 "finds friction-infeasible", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def search_png(rows, path, sample: int = 24, target: float = 1.0):
    """rho* (+ M t* while friction-infeasible) of the elastic LP against the step, for a
    sample of searched candidates (records of `search.SearchResult.records`; rescued
    solid, others dashed), log scale."""
    fig, ax = plt.subplots(figsize=(6.5, 4.0))
    searched = [r for r in rows if r.get("history_lp")]
    picked = np.unique(np.linspace(0, len(searched) - 1, min(sample, len(searched))).astype(int)) \
        if searched else []
    for i in picked:
        trace = np.array(searched[i]["history_lp"], float)
        ax.plot(np.arange(trace.size), trace, lw=1.0, ls="-" if searched[i]["rescued"] else "--")
    ax.axhline(target, color="k", lw=0.8)
    ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.set_ylabel("rho* + M t* (elastic LP (29)), log scale")
    ax.grid(alpha=0.3)
    rescued = sum(bool(r["rescued"]) for r in searched)
    ax.set_title(f"Posture search: {rescued} of {len(searched)} rescued; {len(picked)} shown "
                 "(solid: rescued, dashed: not)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
