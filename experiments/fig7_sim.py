"""The paper's Fig. 7 experiment in simulation (issue 7, in progress; MuJoCo C engine).

    python experiments/fig7_sim.py [--trials 100] [--seed 0]

For the Table II grasp of the stand-in (1 N, P_max = 3 mm), FPC and soft finger:
the proposed inputs of (29), the conventional ones of (6), the conventional ones
scaled to the proposed total normal force ("matched strength"), and a sweep of
conventional scale factors 1 to 2.5. Each setting runs `--trials` seeded trials
(trial 0 unperturbed; the others with the object displaced up to 3 mm, weight
0.5-1 N) through jaxgrasp.simulate and counts the outcome groups A-D. Writes
experiments/results/fig7_sim.json and fig7_sim.png and prints the table; also
the unperturbed trial's fingertip normal forces beside the planned ones.
"""

import argparse
import collections
import json
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from jaxgrasp import contacts, simulate, table2  # noqa: E402
from jaxgrasp.solve import solve  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
TIPS = ("thumb_distal", "index_distal", "middle_distal")


def planned(hand, obj, q, model, formulation):
    touch = contacts.posture_contacts(hand, jnp.asarray(q), obj, (0, 1, 2), model)
    solution = solve(contacts.grasp_problem(touch.contacts, hand, model=model,
                                            formulation=formulation, load=1.0))
    internal = np.asarray(solution.readout.internal_wrenches)[:, :3]
    normal = np.sum(internal * np.asarray(touch.contacts.normal), axis=1)
    return np.asarray(solution.readout.desired_posture_offset), normal, float(solution.rho)


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--trials", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    hand, obj = table2.standin_hand(), table2.cylinder()
    hand_xml = (ROOT / "configs" / "hands" / "kanazawa_standin.xml").read_text()
    q = np.asarray(hand.mj.key("table2").qpos)
    settings, forces = [], {}
    start = time.perf_counter()
    for model in ("fpc", "soft"):
        offset_p, normal_p, rho_p = planned(hand, obj, q, model, "uncertain")
        offset_c, normal_c, rho_c = planned(hand, obj, q, model, "conventional")
        matched = float(normal_p.sum() / normal_c.sum())
        runs = [("proposed (29)", offset_p, 1.0), ("conventional (6)", offset_c, 1.0),
                (f"conventional x {matched:.2f} (matched strength)", offset_c, matched)]
        runs += [(f"conventional x {s:g}", offset_c, s) for s in (1.5, 2.0, 2.5)]
        for label, offset, scale in runs:
            rows = simulate.run_trials(hand_xml, obj, hand.joint_names, q, q + scale * offset,
                                       args.trials, args.seed, model=model)
            counts = collections.Counter(r["group"] for r in rows)
            settings.append({"model": model, "inputs": label, "scale": scale,
                             "counts": {g: counts.get(g, 0) for g in "ABCD"}, "trials": rows})
            print(f"{model:5s} {label:42s} " + " ".join(f"{g} {counts.get(g, 0):3d}" for g in "ABCD"),
                  flush=True)
        for label, offset, normal in (("proposed", offset_p, normal_p),
                                      ("conventional", offset_c, normal_c)):
            trial = simulate.run_trial(simulate.scene_xml(hand_xml, obj, model=model),
                                       hand.joint_names, q, q + offset, fingertip_bodies=TIPS)
            simulated = [trial.hold_normal_forces.get(t, 0.0) for t in TIPS]
            forces[f"{model} {label}"] = {"planned_N": normal.tolist(), "simulated_N": simulated,
                                          "ratio": (np.array(simulated) / normal).tolist()}
            print(f"{model} {label}: planned normal forces {np.round(normal, 3)}, simulated "
                  f"(before the lift, object on the table) {np.round(simulated, 3)}")
    seconds = time.perf_counter() - start
    out = ROOT / "experiments" / "results"
    record = {"engine": "MuJoCo C (mj_step)", "trials_per_setting": args.trials, "seed": args.seed,
              "hand": "kanazawa_standin (stand-in)", "load_N": 1.0, "p_max_m": 0.003,
              "groups": "A lifted, tilt < 5 deg; B lifted, tilted or slipped; C lifted then "
                        "dropped; D never lifted (jaxgrasp/simulate.py)",
              "settings": settings, "forces": forces, "seconds": seconds}
    (out / "fig7_sim.json").write_text(json.dumps(record, separators=(",", ":")) + "\n")
    plot(settings, out / "fig7_sim.png", args.trials)
    print(f"{seconds:.1f} s; wrote {out / 'fig7_sim.json'}, {out / 'fig7_sim.png'}")


def plot(settings, path, trials):
    from jaxgrasp.plot import plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), sharey=True)
    colors = {"A": "tab:green", "B": "tab:olive", "C": "tab:orange", "D": "tab:red"}
    for ax, model in zip(axes, ("fpc", "soft")):
        rows = [s for s in settings if s["model"] == model]
        bottom = np.zeros(len(rows))
        for g in "ABCD":
            values = np.array([r["counts"][g] for r in rows])
            ax.bar(range(len(rows)), values, bottom=bottom, color=colors[g], label=g)
            bottom += values
        ax.set_xticks(range(len(rows)), [r["inputs"].replace(" (", "\n(") for r in rows],
                      rotation=30, ha="right", fontsize=7)
        ax.set_title({"fpc": "Frictional point contact", "soft": "Soft finger"}[model], fontsize=10)
    axes[0].set_ylabel(f"trials (of {trials})")
    axes[1].legend(title="group", fontsize=8)
    fig.suptitle("Fig. 7 in simulation (MuJoCo C, stand-in hand, 1 N, object displaced up to "
                 "3 mm)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    main()
