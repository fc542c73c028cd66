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
