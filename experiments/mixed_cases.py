"""Random mixed grasp-case files: every kind of case the `solve` command reads.

    python experiments/mixed_cases.py OUT.jsonl [--count 200] [--seed 0]

Each case (README, "Grasp-case files") has random contacts on a sphere
(radius 25-80 mm, or flat faces), FPC or soft finger, 3-5 contacts on as many
fingers of 2-4 joints with random Jacobians and dJ/dq, 4, 6 or 8 facets, the
uncertain (29) or conventional (6) formulation, either n_mu option, a REWS of
1-9 explicit vertices or a load with a CM box, random P_max, mu_s, mu_m and
torque limits, and a joint stiffness or none: graspable, over-limit and
friction-infeasible grasps of many LP shapes. numpy only (no jaxgrasp).
"""

from __future__ import annotations

import argparse
import json

import numpy as np


def _tangent(normal):
    helper = np.array([1.0, 0.0, 0.0]) if abs(normal[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    t = helper - (helper @ normal) * normal
    return t / np.linalg.norm(t)


def mixed_case(rng: np.random.Generator, name: str) -> dict:
    """One random case (module docstring)."""
    model = str(rng.choice(["fpc", "soft"]))
    nc = int(rng.integers(3, 6))
    joints = int(rng.integers(2, 5))
    radius = float(rng.uniform(0.025, 0.08))
    flat = rng.uniform() < 0.15
    azimuth = np.linspace(0, 2 * np.pi, nc, endpoint=False) + rng.uniform(-0.3, 0.3, nc)
    elevation = rng.uniform(-0.35, 0.35, nc)
    outward = np.stack([np.cos(azimuth) * np.cos(elevation), np.sin(elevation),
                        np.sin(azimuth) * np.cos(elevation)], axis=1)
    nq, r = nc * joints, 3 if model == "fpc" else 4
    contacts = []
    for c in range(nc):
        jac = np.zeros((r, nq))
        cols = slice(c * joints, (c + 1) * joints)
        jac[:, cols] = rng.normal(0.0, 0.04, (r, joints))
        if r == 4:
            jac[3, cols] = rng.normal(0.0, 1.0, joints)
        dq = np.zeros((3, nq, nq))
        dq[:, cols, cols] = rng.normal(0.0, 0.04, (3, joints, joints))
        normal = -outward[c]
        contacts.append({"finger": c, "position": (radius * outward[c]).tolist(),
                         "normal": normal.tolist(), "tangent": _tangent(normal).tolist(),
                         "radius": None if flat else radius, "jacobian": jac.tolist(),
                         "jacobian_dq": dq.tolist()})
    p_max = float(rng.uniform(0.0, 0.25 * radius))
    case = {"name": name, "contact_model": model, "facets": int(rng.choice([4, 6, 8])),
            "mu_s": float(rng.uniform(0.15, 0.9)),
            "formulation": str(rng.choice(["uncertain", "conventional"])),
            "nmu_friction": str(rng.choice(["equivalent", "original"])),
            "p_max_object": p_max, "p_max_finger": float(rng.uniform(0.0, 0.004)),
            "tau_max": np.tile([0.805] + [0.232] * (joints - 1), nc).tolist()}
    if model == "soft":
        case["mu_m"] = float(rng.uniform(0.01, 0.04))
    if rng.uniform() < 0.5:
        case["stiffness"] = rng.uniform(1.0, 3.0, nq).tolist()
    load = float(rng.uniform(0.2, 4.0))
    if rng.uniform() < 0.5:
        case["rews"] = {"load": load, "gravity": [0.0, -1.0, 0.0],
                        "cm_deviation": rng.uniform(0.0, 0.02, 3).round(4).tolist()}
    else:
        count = int(rng.integers(1, 10))
        arm = rng.uniform(-0.02, 0.02, (count, 3))
        force = np.array([0.0, -load, 0.0])
        case["rews"] = {"vertices": [force.tolist() + np.cross(a, force).tolist() for a in arm]}
    case["contacts"] = contacts
    return case


def mixed_cases(count: int = 200, seed: int = 0) -> list[dict]:
    """`count` random cases (module docstring), reproducible from `seed`."""
    rng = np.random.default_rng(seed)
    return [mixed_case(rng, f"mixed_{seed}_{i}") for i in range(count)]


def write(path, cases) -> None:
    with open(path, "w") as f:
        for case in cases:
            f.write(json.dumps(case) + "\n")


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("out")
    parser.add_argument("--count", type=int, default=200)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    write(args.out, mixed_cases(args.count, args.seed))


if __name__ == "__main__":
    main()
