"""What the commands share: option parsing and checking (the grasp options,
posture, hand, object, fingers, solver), usage errors and their exit status."""

from __future__ import annotations

import math
import sys
import jax


def _enable_x64():
    jax.config.update("jax_enable_x64", True)


class InputError(ValueError):
    """An input file that cannot be read (exit 1); the message names the file."""


def _usage_errors(command):
    """Run a command, turning UsageError into 'error: ...' and exit status 2."""
    def run(args):
        try:
            return command(args)
        except UsageError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
    return run


class UsageError(ValueError):
    """A command-line value that cannot be used (exit 2)."""


def _floats(text: str, option: str, count: int | None = None):
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise UsageError(f"{option}: expected comma-separated numbers, got {text!r}") from None
    if not all(math.isfinite(v) for v in values):
        raise UsageError(f"{option}: expected finite numbers, got {text!r}")
    if count is not None and len(values) != count:
        raise UsageError(f"{option}: expected {count} numbers, got {len(values)}")
    return values


def _hand_object_fingers(args):
    """(hand, object, finger indices) named by --hand, --object, --fingers."""
    from jaxgrasp.robot import hand as hand_lib
    from jaxgrasp.robot import objects

    try:
        hand = hand_lib.load_hand(args.hand)
    except hand_lib.HandError as e:
        raise UsageError(f"{_opt(args, 'hand')}: {e}") from None
    try:
        obj = objects.parse_object_spec(args.object)
    except objects.ObjectError as e:
        raise UsageError(f"{_opt(args, 'object')}: {e}") from None
    try:
        if args.fingers:
            fingers = tuple(hand.finger_index(f.strip()) for f in args.fingers.split(","))
        elif hand.name == "kanazawa_standin":
            fingers = tuple(hand.finger_index(f) for f in ("thumb", "index", "middle"))
        else:
            fingers = tuple(range(hand.num_fingers))
    except hand_lib.HandError as e:
        raise UsageError(f"{_opt(args, 'fingers')}: {e}") from None
    if len(set(fingers)) != len(fingers):
        raise UsageError(f"{_opt(args, 'fingers')}: each finger once, got {args.fingers!r}")
    return hand, obj, fingers


# The grasp setting each grasp option sets, where their names differ.
_SETTING_OPTIONS = {"cm_deviation": "cm_box"}


def _problem_settings(args) -> dict:
    """Keyword arguments of contacts.grasp_problem from the grasp options,
    checked by settings.GraspSettings (the limits case files have too)."""
    from jaxgrasp.core.settings import GraspSettings, SettingsError

    # simulate's --model both runs each model: checked as the stricter soft finger.
    wanted = GraspSettings(
        model="soft" if args.model == "both" else args.model, formulation=getattr(args, "formulation", "uncertain"), load=args.load,
        gravity=tuple(_floats(args.gravity, _opt(args, "gravity"), 3)),
        cm_deviation=tuple(_floats(args.cm_box, _opt(args, "cm_box"), 3)), mu_s=args.mu_s,
        mu_m=args.mu_m, p_max_object=args.p_max_object, p_max_finger=args.p_max_finger,
        facets=args.facets)
    try:
        checked = wanted.checked()
    except SettingsError as e:
        option = _opt(args, _SETTING_OPTIONS.get(e.field, e.field))
        raise UsageError(f"{option}: {e.message}") from None
    fields = ("model", "formulation", "load", "gravity", "cm_deviation", "mu_s", "mu_m",
              "p_max_object", "p_max_finger", "facets")
    return {**{k: getattr(checked, k) for k in fields}, "model": args.model}


def _object_pose(args):
    """contacts.Pose of the object in the hand's MJCF frame from --object-pose."""
    import numpy as np

    from jaxgrasp.robot.contacts import IDENTITY, Pose

    if args.object_pose is None:
        return IDENTITY
    where = _opt(args, "object_pose")
    values = _floats(args.object_pose, where)
    if len(values) not in (3, 7):
        raise UsageError(f"{where}: expected x,y,z or x,y,z,qw,qx,qy,qz")
    quat = np.array(values[3:] if len(values) == 7 else [1.0, 0.0, 0.0, 0.0])
    if not np.linalg.norm(quat) > 0:
        raise UsageError(f"{where}: the quaternion must be nonzero")
    return Pose(np.array(values[:3]), quat / np.linalg.norm(quat))


def _solver(name: str, where: str = "--solver"):
    """The LP solver named by --solver."""
    from jaxgrasp.lp import get_solver

    try:
        return get_solver(name, where)
    except ValueError as e:
        raise UsageError(str(e)) from None


def _opt(args, dest: str) -> str:
    """The option's name in messages: its flag, or the config file and field it came from."""
    from jaxgrasp.io.config import label

    return label(args, dest)


def _posture(args, hand):
    """The posture given by --q or --keyframe (exactly one)."""
    import numpy as np

    if (args.q is None) == (args.keyframe is None):
        raise UsageError("give the posture with exactly one of --q and --keyframe")
    if args.keyframe is not None:
        names = [hand.mj.key(k).name for k in range(hand.mj.nkey)]
        if args.keyframe not in names:
            raise UsageError(f"{_opt(args, 'keyframe')}: {hand.name!r} has no keyframe "
                             f"{args.keyframe!r}; its keyframes are {names}")
        return np.array(hand.mj.key(args.keyframe).qpos)
    return np.array(_floats(args.q, _opt(args, "q"), hand.num_joints))


def _hand_mjcf(args) -> str:
    from jaxgrasp.robot import hand as hand_lib

    try:
        return hand_lib.mjcf_text(args.hand)
    except hand_lib.HandError as e:
        raise UsageError(f"{_opt(args, 'hand')}: {e}") from None


def _stage_printer(quiet: bool):
    """A stage callback of simulate: each line to stderr, unless quiet."""
    if quiet:
        return None
    return lambda line: print(line, file=sys.stderr, flush=True)


def _positive(args, *dests):
    for dest in dests:
        if not getattr(args, dest) >= 1:
            raise UsageError(f"{_opt(args, dest)}: expected a positive integer")


def _grasp_options(p, model_choices=("fpc", "soft"), model_default="fpc", formulation=True):
    p.add_argument("--hand", default="kanazawa_standin",
                   help="registry name (kanazawa_standin, shadow) or MJCF path")
    p.add_argument("--object", default="cylinder:r=0.038,h=0.025",
                   help="primitive spec (cylinder:r=..,h=.., box:x=..,y=..,z=.., sphere:r=.., "
                   "capsule:r=..,h=..), a shipped mesh name or a mesh path")
    p.add_argument("--object-pose", help="the object frame's pose in the hand's MJCF frame: "
                   "x,y,z[,qw,qx,qy,qz] (default: identity, the stand-in's convention)")
    p.add_argument("--fingers", help="comma-separated finger names (default: thumb,index,middle "
                   "for the stand-in, else all)")
    p.add_argument("--model", choices=list(model_choices), default=model_default)
    if formulation:
        p.add_argument("--formulation", choices=["uncertain", "conventional"], default="uncertain")
    # Defaults: the paper's Table II setting (settings.TABLE2).
    from jaxgrasp.core.settings import TABLE2

    def vector(v):
        return ",".join(f"{x:g}" for x in v)

    p.add_argument("--load", type=float, default=TABLE2.load,
                   help=f"load [N] (default {TABLE2.load:g})")
    p.add_argument("--gravity", default=vector(TABLE2.gravity),
                   help=f"load direction (default {vector(TABLE2.gravity)})")
    p.add_argument("--cm-box", default=vector(TABLE2.cm_deviation),
                   help="CM uncertainty half-widths [m]")
    p.add_argument("--mu-s", type=float, default=TABLE2.mu_s)
    p.add_argument("--mu-m", type=float, default=TABLE2.mu_m, help="soft-finger mu_m [m]")
    p.add_argument("--p-max-object", type=float, default=TABLE2.p_max_object, help="P°max [m]")
    p.add_argument("--p-max-finger", type=float, default=TABLE2.p_max_finger,
                   help="P^F_max [m]")
    p.add_argument("--facets", type=int, default=TABLE2.facets)


def _posture_options(p):
    """--q or --keyframe (`_posture`)."""
    p.add_argument("--q", help="posture: comma-separated joint values (MJCF joint order)")
    p.add_argument("--keyframe", help="posture: a keyframe of the hand MJCF (e.g. table2)")
