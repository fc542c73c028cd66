"""The commands on one hand posture: `case`, `table2` and `simulate`."""

from __future__ import annotations

import json
import sys

from jaxgrasp.cli.common import (UsageError, _floats, _hand_mjcf, _hand_object_fingers,
                                 _object_pose, _opt, _positive, _posture, _problem_settings,
                                 _solver, _stage_printer, _usage_errors)


def cmd_table2(args) -> int:
    from jaxgrasp.paper import table2

    result = table2.reproduce()
    if args.json:
        print(json.dumps(result))
    else:
        print(table2.format_table(result))
    return 0


@_usage_errors
def cmd_case(args) -> int:
    import jax.numpy as jnp
    import numpy as np

    from jaxgrasp.robot import contacts as contacts_lib
    from jaxgrasp.io.case import problem_to_case

    hand, obj, fingers = _hand_object_fingers(args)
    settings = _problem_settings(args)
    q = _posture(args, hand)
    posture = contacts_lib.posture_contacts(hand, jnp.asarray(q), obj, fingers, settings["model"],
                                            object_pose=_object_pose(args))
    for f, gap in zip(fingers, np.asarray(posture.signed_distance)):
        if abs(gap) > 1e-4:
            print(f"warning: fingertip {hand.finger_names[f]!r} is {gap * 1e3:+.2f} mm from the "
                  "surface (contact assumed at the closest point)", file=sys.stderr)
    problem = contacts_lib.grasp_problem(posture.contacts, hand, **settings)
    case = problem_to_case(problem, name=f"{hand.name} on {args.object}")
    print(json.dumps(case, indent=1 if args.pretty else None))
    return 0


def _simulation_checks(args, prefix: str) -> None:
    """The options shared by `simulate` (prefix "") and the --simulate hooks ("sim_")."""
    _positive(args, prefix + "trials")
    for dest in (prefix + "chunk_size", prefix + "threads"):
        if getattr(args, dest) is not None:
            _positive(args, dest)
    if _floats(args.gravity, _opt(args, "gravity"), 3) != [0.0, -1.0, 0.0]:
        raise UsageError(f"{_opt(args, 'gravity')}: simulated trials lift against -y; "
                         "expected 0,-1,0")


@_usage_errors
def cmd_simulate(args) -> int:
    from pathlib import Path

    from jaxgrasp.paper import fig7
    from jaxgrasp.io.progress import bar
    from jaxgrasp.io.sweep import atomic_write

    hand_xml = _hand_mjcf(args)
    hand, obj, fingers = _hand_object_fingers(args)
    settings = _problem_settings(args)
    _simulation_checks(args, "")
    if args.check_c < 0:
        raise UsageError(f"{_opt(args, 'check_c')}: expected an integer >= 0")
    scales = _floats(args.scales, _opt(args, "scales")) if args.scales else []
    if any(not v > 0 for v in scales):
        raise UsageError(f"{_opt(args, 'scales')}: expected positive scale factors")
    q = _posture(args, hand)
    models = fig7.MODELS if args.model == "both" else (args.model,)
    settings_per_model = 1 + (1 + 1 + len(scales))  # proposed, conventional, matched, scales
    with bar(len(models) * settings_per_model * args.trials, "trials", args.quiet) as progress:
        record = fig7.run(hand, hand_xml, obj, q, fingers, settings, models=models,
                          trials=args.trials, seed=args.seed, engine=args.engine,
                          check_c=args.check_c, scales=scales, chunk_size=args.chunk_size,
                          collide=args.collide, solver=_solver(args.solver, _opt(args, "solver")),
                          progress=progress.update, object_pose=_object_pose(args),
                          precision=args.precision, threads=args.threads,
                          stage=_stage_printer(args.quiet))
    record.update(hand=hand.name, object=args.object, fingers=[hand.finger_names[f] for f in fingers],
                  q=list(map(float, q)))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write(out / "fig7.json", json.dumps(record, separators=(",", ":")) + "\n")
    fig7.plot(record, out / "fig7.png")
    print(fig7.format_table(record))
    print(f"{record['seconds']:.1f} s; wrote {out / 'fig7.json'}, {out / 'fig7.png'}")
    return 0


def hand_summary(name) -> dict:
    """What a registered hand (or a hand file) provides, for `jaxgrasp hands`."""
    import numpy as np

    from jaxgrasp.robot import hand as hand_lib

    hand = hand_lib.load_hand(name)
    config = hand_lib.config_for(name)
    try:
        hand_lib.mjcf_text(name)
        scenes = True
    except hand_lib.HandError:
        scenes = False
    return {"name": hand.name, "model": str(config.model),
            "fingertips": "mapping" if config.fingertips else "markers in the model",
            "fingers": {f: round(float(r), 6) for f, r in zip(hand.finger_names,
                                                               np.asarray(hand.tip_radius))},
            "joints": hand.num_joints,
            "tau_max_N_m": [round(float(t), 6) for t in np.asarray(hand.tau_max)],
            "stiffness": bool(np.any(np.asarray(hand.stiffness) > 0)),
            "keyframes": [hand.mj.key(k).name for k in range(hand.mj.nkey)],
            "simulation_scenes": scenes}


def cmd_hands(args) -> int:
    from jaxgrasp.robot import hand as hand_lib

    names = args.hand or list(hand_lib.REGISTRY)
    rows, failed = [], False
    for name in names:
        try:
            rows.append(hand_summary(name))
        except hand_lib.HandError as e:
            print(f"error: {name}: {e}", file=sys.stderr)
            failed = True
    if args.json:
        print(json.dumps(rows, indent=1))
    else:
        for r in rows:
            fingers = ", ".join(f"{f} ({1e3 * radius:.1f} mm)" for f, radius in r["fingers"].items())
            print(f"{r['name']}: {r['joints']} joints; fingertips ({r['fingertips']}): {fingers}")
            print(f"  model: {r['model']}")
            print(f"  tau_max [N m]: {min(r['tau_max_N_m']):.3g}-{max(r['tau_max_N_m']):.3g}; "
                  f"joint stiffness: {'yes' if r['stiffness'] else 'none'}; keyframes: "
                  f"{', '.join(r['keyframes']) or 'none'}; simulation scenes: "
                  f"{'yes' if r['simulation_scenes'] else 'no'}")
    return 2 if failed else 0
