"""Fit the Kanazawa-hand stand-in's free dimensions to the paper's Table II rho values.

The paper's hand geometry is unpublished (docs/paper.md). This script adjusts the
stand-in's link lengths and finger-base positions (experiments/standin_mjcf.py)
so that its Table II rho values, for the Table II grasp (three fingertips on
C1..C3 of the 38 mm cylinder), come as close as the geometry allows to the
paper's: 0.59 / 0.275 (FPC proposed / conventional), 0.486 / 0.271 (soft).

The whole pipeline is differentiable: dimensions -> MJX model (body positions,
fingertip centres) -> IK posture (unrolled Levenberg-Marquardt) -> contacts,
Jacobians, dJ/dq -> margins -> rho* of (29) / (6) (envelope theorem through the
LP value). Adam (optax) minimises sum (log rho - log rho_paper)^2 over the
dimensions, each kept inside a plausible range by a sigmoid.

    python experiments/calibrate_standin.py [--steps 300] [--lr 0.1] [--init JSON] [--write]

--write regenerates jaxgrasp/data/hands/kanazawa_standin.xml (with the "table2"
keyframe) and experiments/results/calibrate_standin.json.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import optax  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
import standin_mjcf  # noqa: E402

from jaxgrasp.robot import hand as hand_lib  # noqa: E402
from jaxgrasp.paper import table2  # noqa: E402
from jaxgrasp.sensitivity import rho_star  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
XML = ROOT / "jaxgrasp" / "data" / "hands" / "kanazawa_standin.xml"
RESULT = ROOT / "experiments" / "results" / "calibrate_standin.json"

# Plausible ranges [m] for the free dimensions of a 4-finger hand this size.
RANGES = {
    "base_height": (0.02, 0.11),
    "thumb_offset": (0.03, 0.09), "thumb_link1": (0.03, 0.07), "thumb_link2": (0.02, 0.05),
    "finger_offset": (0.03, 0.09), "finger_spread": (0.012, 0.03),
    "finger_link1": (0.03, 0.07), "finger_link2": (0.02, 0.05),
}
NAMES = tuple(RANGES)
REACH_SCALE = 1e-3  # [m]
LOW = np.array([RANGES[n][0] for n in NAMES])
HIGH = np.array([RANGES[n][1] for n in NAMES])


def to_params(z) -> dict:
    """Unconstrained z -> dimensions inside RANGES."""
    value = LOW + (HIGH - LOW) * jax.nn.sigmoid(z)
    return dict(zip(NAMES, value))


def from_params(params: dict):
    frac = (np.array([params[n] for n in NAMES]) - LOW) / (HIGH - LOW)
    return jnp.asarray(np.log(frac / (1 - frac)))


def apply_params(hand: hand_lib.Hand, params: dict) -> hand_lib.Hand:
    """The hand with the MJX body positions and fingertip centres of `params`."""
    mj = hand.mj
    body_pos = hand.model.body_pos
    bases = standin_mjcf.finger_bases(params)
    tip_center = hand.tip_center
    for i, finger in enumerate(standin_mjcf.FINGERS):
        link1, link2 = standin_mjcf._links(params, finger)
        body_pos = body_pos.at[mj.body(f"{finger}_base").id].set(jnp.asarray(bases[finger][0]))
        body_pos = body_pos.at[mj.body(f"{finger}_distal").id].set(jnp.array([0.0, -link1, 0.0]))
        tip_center = tip_center.at[hand.finger_index(finger)].set(jnp.array([0.0, -link2, 0.0]))
    return hand.replace(model=hand.model.replace(body_pos=body_pos), tip_center=tip_center)


def rho_values(hand, q0):
    """The four Table II rho* (FPC proposed, FPC conventional, soft proposed, soft
    conventional) and the IK result of the Table II posture."""
    ik = table2.standin_posture(hand, q0)
    rhos = [rho_star(table2.table2_problem(model, formulation, hand=hand, q=ik.q))
            for model, formulation in table2.COLUMNS]
    return jnp.stack(rhos), ik


def main(argv=None):
    from jaxgrasp.runtime.programs import enable_cache

    enable_cache()  # the program cache (README): $JAXGRASP_CACHE or ~/.cache/jaxgrasp
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--lr", type=float, default=0.1)
    parser.add_argument("--write", action="store_true")
    parser.add_argument("--init", help="start from the params of a JSON file (e.g. the last "
                        "experiments/results/calibrate_standin.json) instead of the defaults")
    args = parser.parse_args(argv)

    if not XML.exists():
        write_xml(standin_mjcf.DEFAULTS, None)
    base_hand = hand_lib.load_hand(str(XML))
    target = jnp.log(jnp.array([table2.PAPER[c]["rho"] for c in table2.COLUMNS]))
    q0 = jnp.asarray(table2.STANDIN_Q0)

    def loss(z):
        rhos, ik = rho_values(apply_params(base_hand, to_params(z)), q0)
        # Unreachable Table II contacts are penalised (1 mm of IK error ~ 1.0).
        reach = jnp.sum((ik.error / REACH_SCALE) ** 2)
        return jnp.sum((jnp.log(rhos) - target) ** 2) + reach, (rhos, ik)

    value_and_grad = jax.jit(jax.value_and_grad(loss, has_aux=True))
    start_params = standin_mjcf.DEFAULTS
    if args.init:
        start_params = json.loads(Path(args.init).read_text())["params"]
    z = from_params(start_params)
    lr = args.lr
    optimiser = optax.adam(lr)
    state = optimiser.init(z)
    best = (np.inf, z, None)
    start = time.time()
    for step in range(args.steps):
        (value, (rhos, ik)), grad = value_and_grad(z)
        if not (np.isfinite(float(value)) and bool(jnp.all(jnp.isfinite(grad)))):
            # Back to the best point with half the step size.
            lr = lr / 2
            optimiser = optax.adam(lr)
            z, state = best[1], optimiser.init(best[1])
            print(f"step {step}: non-finite loss or gradient; lr -> {lr:g}")
            continue
        if bool(ik.converged) and float(value) < best[0]:
            best = (float(value), z, np.asarray(rhos))
        if step % 10 == 0 or step == args.steps - 1:
            print(f"step {step:4d}  loss {float(value):.3e}  rho " +
                  " ".join(f"{r:.4f}" for r in np.asarray(rhos)) +
                  ("" if bool(ik.converged) else "  (Table II contacts out of reach)"), flush=True)
        updates, state = optimiser.update(grad, state)
        z = optax.apply_updates(z, updates)
    elapsed = time.time() - start
    params = {k: float(v) for k, v in to_params(best[1]).items()}
    print("best loss", best[0], "params", json.dumps(params, indent=1))
    if args.write:
        write_xml(params, best[2])
        hand = hand_lib.load_hand(str(XML))
        rhos, ik = rho_values(hand, q0)
        record = {"params": params, "loss": best[0], "steps": args.steps, "lr": args.lr,
                  "init": start_params, "seconds": elapsed,
                  "rho": dict(zip([f"{m}/{f}" for m, f in table2.COLUMNS], map(float, rhos))),
                  "paper": {f"{m}/{f}": table2.PAPER[(m, f)]["rho"] for m, f in table2.COLUMNS},
                  "table2_q": [float(v) for v in ik.q]}
        RESULT.parent.mkdir(parents=True, exist_ok=True)
        RESULT.write_text(json.dumps(record, indent=2) + "\n")
        print(f"wrote {XML} and {RESULT}")


def write_xml(params: dict, rhos):
    """Write the stand-in MJCF for `params`, with its Table II keyframe from IK."""
    XML.parent.mkdir(parents=True, exist_ok=True)
    XML.write_text(standin_mjcf.standin_xml(params))
    hand = hand_lib.load_hand(str(XML))
    ik = table2.standin_posture(hand, jnp.asarray(table2.STANDIN_Q0))
    if not bool(ik.converged):
        raise SystemExit(f"Table II posture not reachable with {params}: errors {ik.error}")
    comment = ("Table II rho with these dimensions: " + " ".join(f"{r:.4f}" for r in rhos)
               if rhos is not None else "Dimensions: uncalibrated defaults.")
    XML.write_text(standin_mjcf.standin_xml(params, {"table2": np.asarray(ik.q)}, comment))


if __name__ == "__main__":
    main()
