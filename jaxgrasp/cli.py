"""The `jaxgrasp` command: a thin layer over the Python API.

  jaxgrasp solve CASE.json [--json] [--solver highs|ipm|pdhg|auto]
  jaxgrasp solve CASES.jsonl --json        one JSON object per input line, in order
  jaxgrasp table2 [--json]                 the paper's Table II beside ours (stand-in hand)
  jaxgrasp case --hand H --object O (--q Q | --keyframe K) [--fingers F,..] > case.json
                                           the grasp case of a hand posture on an object
  jaxgrasp candidates --hand H --object O --n N [--fingers F,..] --out DIR
                                           sample N contact sets, IK, rho* for each
  jaxgrasp rank --hand H --object O --n N [--top K] --out DIR
                                           rank candidates by rho* (29), max load, max CM deviation
  jaxgrasp search --hand H --object O --n N [--steps S] [--target T] --out DIR
                                           posture search where (29) fails or rho* > 1
  jaxgrasp capacity CASE(.json|.jsonl) (--load | --cm-box DX,DY,DZ | --force FX,FY,FZ) [--json]
                                           the largest REWS scale t supported with rho <= 1
  jaxgrasp fig6 [--out DIR] [--p-max MM,..] [--cm-max MM] [--cm-points N]
                                           the paper's Fig. 6 on the stand-in (CSV, JSON, PNG)
  jaxgrasp simulate (--q Q | --keyframe K) [--trials N] [--engine mjx|c] [--check-c N] --out DIR
                                           the paper's Fig. 7 in MJX: outcome groups A-D of the
                                           proposed (29) and conventional (6) inputs

fig6, candidates, rank and search are resumable sweeps: --config FILE (TOML or YAML)
gives their options, --chunk-size the work per chunk, --quiet silences the
progress bar, and rerunning the command after an interruption resumes it
(--restart discards the previous run instead).

Compiled programs are kept in ${XDG_CACHE_HOME:-~/.cache}/jaxgrasp between
runs; JAXGRASP_CACHE=DIR moves the cache, JAXGRASP_CACHE=off disables it.

Exit status: 0 when every case was read and solved (whatever its grasp status),
1 when some case had bad input (each gets its own error line or record),
2 for a bad command line (including a hand, object, finger or posture it names
that cannot be used; the message names the option).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys

import jax


def _enable_x64():
    jax.config.update("jax_enable_x64", True)


class InputError(ValueError):
    """An input file that cannot be read (exit 1); the message names the file."""


MAX_FILE_BYTES = 2**30
"""Largest .jsonl file (1 GiB, about 200,000 cases of Table II's size): every
case is parsed before the first is solved, so a larger one is refused (split
it); so is a line that never ends (a device such as /dev/zero)."""


def _read_line(f, limit: int):
    """The next line of a binary file (b"" at its end), at most `limit` bytes;
    a longer line is read past in pieces, and (None, its length) comes back."""
    line = f.readline(limit + 1)
    if len(line) <= limit or line.endswith(b"\n"):
        return line, len(line)
    length = len(line)
    while line and not line.endswith(b"\n") and length <= MAX_FILE_BYTES:
        line = f.readline(2**20)
        length += len(line)
    return None, length


def _cases(path) -> list:
    """(label, line number or None, text or CaseError) for each case in a .json
    or .jsonl file.

    A .jsonl file is read line by line: a line that is not UTF-8 or longer
    than `case.MAX_CASE_BYTES` is a CaseError of its own, and the other lines
    are read. A byte-order mark at the start of the file is skipped. Blank
    lines and lines whose first non-blank character is "#" (comments) are
    skipped. Raises InputError where the file is missing, a directory or
    unreadable, where a .json file is not UTF-8 or larger than a case may be,
    for a .jsonl file larger than MAX_FILE_BYTES and for one with no case.
    """
    from jaxgrasp.io.case import MAX_CASE_BYTES, CaseError

    if not os.path.exists(path):
        raise InputError(f"{path}: no such file")
    if os.path.isdir(path):
        raise InputError(f"{path}: is a directory; expected a .json case file or a .jsonl "
                         "file of cases")
    try:
        with open(path, "rb") as f:
            if not path.endswith(".jsonl"):
                data = f.read(MAX_CASE_BYTES + 1)
                if len(data) > MAX_CASE_BYTES:
                    raise InputError(f"{path}: more than {MAX_CASE_BYTES} bytes; a case may "
                                     f"have at most {MAX_CASE_BYTES}")
                try:
                    return [(path, None, data.decode("utf-8-sig"))]  # a leading BOM is skipped
                except UnicodeDecodeError as e:
                    raise InputError(f"{path}: not UTF-8 text (byte {e.start})") from None
            cases, total, number = [], 0, 0
            while True:
                raw, length = _read_line(f, MAX_CASE_BYTES)
                total += length
                if total > MAX_FILE_BYTES:
                    raise InputError(f"{path}: more than {MAX_FILE_BYTES} bytes; a .jsonl file "
                                     f"may have at most {MAX_FILE_BYTES} (split it)")
                if raw == b"":
                    break
                number += 1
                label = f"{path} line {number}"
                if raw is None:
                    cases.append((label, number, CaseError(
                        "(json)", f"{length} bytes; a case may have at most {MAX_CASE_BYTES}")))
                    continue
                try:
                    line = raw.decode("utf-8-sig" if number == 1 else "utf-8")
                except UnicodeDecodeError as e:
                    cases.append((label, number, CaseError(
                        "(json)", f"not UTF-8 text (byte {e.start} of the line)")))
                    continue
                stripped = line.strip(" \t\r\n")  # JSON's whitespace
                if stripped and not stripped.startswith("#"):
                    cases.append((label, number, line))
    except OSError as e:
        raise InputError(f"{path}: {e.strerror}") from None
    if not cases:
        raise InputError(f"{path}: no cases (expected one JSON case per line)")
    return cases


def _parse(text):
    """The GraspProblem of a case's text, or the CaseError of `_cases` or of parsing."""
    from jaxgrasp.io.case import CaseError, decode, parse_case

    if isinstance(text, CaseError):
        raise text
    return parse_case(decode(text))


def _invalid_record(path, line, message) -> dict:
    """The --json record of a case that could not be parsed (status invalid_input)."""
    return {"case": path, "line": line, "status": "invalid_input", "error": message}


def format_solution(label: str, record: dict) -> str:
    """Readable summary of one solved case's record (`GraspSolution.to_dict`)."""
    lines = [f"case: {label}", f"status: {record['status']} - {record['message']}"]
    if record["rho"] is None:
        return "\n".join(lines)
    lines.append(f"rho* = {record['rho']:.6g}   (ratio of required to available joint torque)")
    wrenches = record["internal_wrenches"]
    soft = len(wrenches[0]) == 4
    head = f"{'contact':>8}{'fx [N]':>11}{'fy [N]':>11}{'fz [N]':>11}"
    head += f"{'phi [Nm]':>11}" if soft else ""
    head += f"{'mu_eq':>9}{'dw_max':>10}"
    lines += ["internal contact wrenches E gamma*:", head]
    margins = record["margins"]
    for i, w in enumerate(wrenches):
        row = f"{'C' + str(i + 1):>8}" + "".join(f"{v:>11.4f}" for v in w)
        row += f"{margins['mu_eq'][i]:>9.4f}{margins['wrench_max'][i]:>10.4g}"
        lines.append(row)
    lines.append("joint torques J^T E gamma* [N m]: "
                 + " ".join(f"{t:.4f}" for t in record["joint_torques"]))
    ratio = [max(col) for col in zip(*record["torque_ratio"])]
    lines.append("torque ratio (|tau| + bound) / tau_max, worst REWS vertex: "
                 + " ".join(f"{r:.3f}" for r in ratio))
    if record["desired_posture_offset"] is not None:
        lines.append("desired posture offset K^-1 J^T E gamma* (30) [rad]: "
                     + " ".join(f"{d:.5f}" for d in record["desired_posture_offset"]))
    if "sensitivity" in record:
        lines += format_sensitivity(record["sensitivity"])
    return "\n".join(lines)


def format_sensitivity(sens: dict | None) -> list[str]:
    """Readable lines of a record's "sensitivity" entry (`sensitivity_record`)."""
    if sens is None:
        return ["sensitivity: none (the grasp has no rho*)"]
    lines = ["sensitivity (envelope theorem; one-sided where the LP is degenerate):",
             f"  d rho*/d P°max = {sens['p_max_object']:.6g} 1/m,"
             f"  d rho*/d P^F_max = {sens['p_max_finger']:.6g} 1/m",
             f"  d rho*/d mu_s = {sens['mu_s']:.6g},  d rho*/d mu_m = {sens['mu_m']:.6g} 1/m",
             "  d rho*/d tau_max [1/(N m)]: " + " ".join(f"{v:.4g}" for v in sens["tau_max"])]
    for i, row in enumerate(sens["position"]):
        lines.append(f"  d rho*/d position C{i + 1} [1/m]: " + " ".join(f"{v:.4g}" for v in row))
    return lines


def sensitivity_record(sens, status) -> dict | None:
    """JSON-ready d rho*/d(data) of one grasp (`sensitivity.Sensitivity`), or
    None where `solve`'s status has no rho*."""
    import numpy as np

    from jaxgrasp.sensitivity import derivative_fields
    from jaxgrasp.core.types import Status

    solved = status in (Status.GRASPABLE, Status.CANNOT_GRASP)
    if not solved:
        return None
    # + 0.0: no "-0.0" in the records.
    return {name: (np.asarray(getattr(sens, name)) + 0.0).tolist() for name in derivative_fields()}


def _usage_errors(command):
    """Run a command, turning UsageError into 'error: ...' and exit status 2."""
    def run(args):
        try:
            return command(args)
        except UsageError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
    return run


def solve_records(problems, solver, sensitivities=False):
    """Solve a list of GraspProblems of any shapes, a grasp-family chunk at a
    time (`family.solve_chunk`: one compiled program per family); yields
    (indices, records) per chunk as soon as it is solved, each record with a
    "sensitivity" entry if `sensitivities` (from the solve's own x*, y*:
    `sensitivity.sensitivity_at`, no second LP solve). A chunk whose solve
    raises (a defect, never expected) gets invalid_input records that say
    so, and the other chunks are solved."""
    from jaxgrasp.family import groups, solve_chunk

    for family, indices in groups(problems):
        try:
            solutions = solve_chunk(problems, family, indices, solver,
                                    sensitivities=sensitivities)
        except Exception as e:  # noqa: BLE001 - one chunk never loses the others
            message = f"could not be solved ({type(e).__name__}: {str(e)[:200]})"
            yield indices, [{"status": "invalid_input", "error": message}] * len(indices)
            continue
        records = []
        for item in solutions:
            solution, sens = item if sensitivities else (item, None)
            record = solution.to_dict()
            if sensitivities:
                record["sensitivity"] = sensitivity_record(sens, solution.statuses[0])
            records.append(record)
        yield indices, records


def solve_all(problems, solver, sensitivities=False) -> list:
    """`solve_records`' records in input order."""
    records = [None] * len(problems)
    for indices, chunk in solve_records(problems, solver, sensitivities):
        for i, record in zip(indices, chunk):
            records[i] = record
    return records


@_usage_errors
def cmd_solve(args) -> int:
    from jaxgrasp.io.case import CaseError

    solver = _solver(args.solver)
    try:
        cases = _cases(args.case)
    except InputError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    entries = []  # (label, line, problem or error message)
    for label, line, text in cases:
        try:
            entries.append((label, line, _parse(text)))
        except CaseError as e:
            entries.append((label, line, f"{label}: {e}"))
    valid = [i for i, e in enumerate(entries) if not isinstance(e[2], str)]
    records, printed, failed = {}, 0, 0

    def flush():
        # Input order: each record is printed once every line before it is.
        nonlocal printed
        while printed < len(entries) and (isinstance(entries[printed][2], str)
                                          or printed in records):
            label, line, item = entries[printed]
            if not isinstance(item, str) and "error" in records[printed]:
                item = f"{label}: {records.pop(printed)['error']}"  # its chunk failed
            if isinstance(item, str):
                if args.json:
                    print(json.dumps(_invalid_record(args.case, line, item)))
                else:
                    print(f"error: {item}", file=sys.stderr)
            elif args.json:
                print(json.dumps({"case": args.case, "line": line, **records.pop(printed)}))
            else:
                print(format_solution(label, records.pop(printed)))
                print()
            printed += 1
        sys.stdout.flush()

    flush()
    for indices, chunk in solve_records([entries[i][2] for i in valid], solver,
                                        sensitivities=args.sensitivity):
        records.update((valid[i], record) for i, record in zip(indices, chunk))
        failed += sum("error" in record for record in chunk)
        flush()
    return 1 if failed or len(valid) < len(entries) else 0


def cmd_table2(args) -> int:
    from jaxgrasp.paper import table2

    result = table2.reproduce()
    if args.json:
        print(json.dumps(result))
    else:
        print(table2.format_table(result))
    return 0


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

    wanted = GraspSettings(
        model=args.model, formulation=getattr(args, "formulation", "uncertain"), load=args.load,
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
    return {k: getattr(checked, k) for k in fields}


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


def _simulation_checks(args, prefix: str) -> None:
    """The options shared by `simulate` (prefix "") and the --simulate hooks ("sim_")."""
    _positive(args, prefix + "trials", prefix + "chunk_size")
    if _floats(args.gravity, _opt(args, "gravity"), 3) != [0.0, -1.0, 0.0]:
        raise UsageError(f"{_opt(args, 'gravity')}: simulated trials lift against -y; "
                         "expected 0,-1,0")


def _uncertain_only(args, command: str) -> None:
    if args.formulation != "uncertain":
        raise UsageError(f"{_opt(args, 'formulation')}: {command} works on LP (29) "
                         f"('uncertain'), got {args.formulation!r}")


def _positive(args, *dests):
    for dest in dests:
        if not getattr(args, dest) >= 1:
            raise UsageError(f"{_opt(args, dest)}: expected a positive integer")


def _sampled_candidates(args, command: str, *counts):
    """The set-up of rank and search: (hand, object, fingers, grasp settings,
    solver, candidates.plan of --n contact sets), after checking the options."""
    from jaxgrasp.planning import candidates

    _uncertain_only(args, command)
    hand, obj, fingers = _hand_object_fingers(args)
    settings = _problem_settings(args)
    _positive(args, "n", "chunk_size", *counts)
    if args.simulate:
        _simulation_checks(args, "sim_")
        _hand_mjcf(args)
    solver = _solver(args.solver, _opt(args, "solver"))
    sampled = candidates.plan(hand, obj, fingers, args.n, seed=args.seed,
                              object_pose=_object_pose(args))
    return hand, obj, fingers, settings, solver, sampled


SIMULATE_PREFIXES = ("simulate", "sim_")
DISPLAY_ONLY = ("top", "sample")
"""Options that only change what a finished sweep prints or draws (rank's
--top, search's --sample): a rerun with another value re-renders the run."""


def sweep_config(resolved: dict) -> dict:
    """The options that decide a sweep's rows (its manifest's config hash): the
    resolved options without the display-only ones and the simulated check,
    which runs after the sweep."""
    return {k: v for k, v in resolved.items()
            if not k.startswith(SIMULATE_PREFIXES) and k not in DISPLAY_ONLY}


def default_out(parser, args) -> str:
    """fig6's default output folder: runs/fig6-<first 8 hex digits of the hash of
    its options>, so that runs of other options never share a folder."""
    from jaxgrasp.io import config as config_lib
    from jaxgrasp.io.sweep import config_hash

    digest = config_hash(sweep_config(config_lib.resolved(parser, args, args.command)))
    return os.path.join("runs", f"{args.command}-{digest[:8]}")


def _simulate_options(p):
    """The --simulate hook of rank and search."""
    p.add_argument("--simulate", action="store_true",
                   help="check the survivors in simulated trials (MJX) and add the outcome "
                   "group to their records")
    p.add_argument("--sim-trials", type=int, default=10,
                   help="seeded trials per survivor (trial 0 unperturbed; default 10)")
    p.add_argument("--sim-top", type=int, help="simulate only the best K survivors by rho*")
    p.add_argument("--sim-engine", choices=["mjx", "c"], default="mjx")
    p.add_argument("--sim-chunk-size", type=int, default=50, help="trials per MJX call")
    p.add_argument("--sim-seed", type=int, default=0)


def _simulate_survivors(args, hand, obj, fingers, settings, rows, survives, rho_key):
    """rows with their "simulation" entries when --simulate (survivors.check), else rows."""
    from jaxgrasp.sim import survivors
    from jaxgrasp.io.progress import bar

    if not args.simulate:
        return rows, None
    _simulation_checks(args, "sim_")
    if args.sim_top is not None and args.sim_top < 1:
        raise UsageError(f"{_opt(args, 'sim_top')}: expected a positive integer")
    pose = _object_pose(args)
    best = sorted((r[rho_key], i) for i, r in enumerate(rows) if survives(r))
    keep = {i for _, i in best[:args.sim_top]}
    total = len(keep) * args.sim_trials
    with bar(total, "trials", args.quiet) as progress:
        checked = survivors.check(
            hand, _hand_mjcf(args), obj, fingers, settings, rows, keep, trials=args.sim_trials,
            seed=args.sim_seed, engine=args.sim_engine, chunk_size=args.sim_chunk_size,
            solver=_solver(args.solver, _opt(args, "solver")), object_pose=pose,
            progress=progress.update)
    return checked, survivors.summary(checked)


def _simulated_line(simulated: dict) -> str:
    groups = " ".join(f"{g} {n}" for g, n in simulated["unperturbed_groups"].items())
    lifted = simulated["mean_lifted"]
    return (f"simulated {simulated['simulated']} survivors: unperturbed groups {groups}; mean "
            f"fraction lifted (A+B) {'n/a' if lifted is None else f'{lifted:.2f}'}")


def _sweep(args, items, work, label: str, results_name: str):
    """Run `work` over `items` resumably in args.out (sweep.run); saves config.toml."""
    from pathlib import Path

    from jaxgrasp.io import config as config_lib
    from jaxgrasp.io import sweep

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    resolved = config_lib.resolved(args.parser, args, args.command)
    if args.restart:
        sweep.discard(out, (results_name,))
    hashed = sweep_config(resolved)
    try:
        run = sweep.run(hashed, items, work, out, args.chunk_size, quiet=args.quiet,
                        label=label, results_name=results_name)
    except sweep.SweepError as e:
        raise UsageError(f"{_opt(args, 'out')}: {e}") from None
    (out / "config.toml").write_text(config_lib.dumps_toml(resolved))
    resumed = run.num_chunks - run.computed_now
    if resumed and run.computed_now < run.num_chunks:
        print(f"resumed {out}: {resumed} of {run.num_chunks} chunks were already done",
              file=sys.stderr)
    if not run.complete:
        print(f"{run.done} of {run.num_chunks} chunks done in {out}; the process that finishes "
              "the last one writes the results", file=sys.stderr)
    return run


@_usage_errors
def cmd_candidates(args) -> int:
    from collections import Counter

    from jaxgrasp.planning import candidates

    hand, obj, fingers = _hand_object_fingers(args)
    settings = _problem_settings(args)
    _positive(args, "n", "chunk_size")
    solver = _solver(args.solver, _opt(args, "solver"))
    sampled = candidates.plan(hand, obj, fingers, args.n, seed=args.seed,
                              object_pose=_object_pose(args))

    def work(indices):
        return candidates.evaluate(hand, obj, sampled, settings, indices=indices,
                                   solver=solver).records(hand)

    run = _sweep(args, list(range(args.n)), work, "candidates", "candidates.jsonl")
    if not run.complete:
        return 0
    counts = Counter(r["status"] for r in run.rows)
    solved = sorted((r["rho"], r["index"]) for r in run.rows if r["rho"] is not None)
    print(f"{args.n} candidates for {hand.name} fingers "
          f"{[hand.finger_names[f] for f in fingers]} on {args.object}: sampling "
          f"{sampled.seconds:.1f} s, IK + LPs {sum(run.seconds):.1f} s over {run.num_chunks} "
          f"chunks (solver {args.solver}); wrote {run.path}")
    for status, count in sorted(counts.items()):
        print(f"  {status:20s} {count}")
    if solved:
        print(f"  best rho* {solved[0][0]:.4f} (candidate {solved[0][1]})")
    return 0


@_usage_errors
def cmd_fig6(args) -> int:
    from jaxgrasp.paper import fig6

    p_max = _floats(args.p_max, _opt(args, "p_max"))
    if any(p < 0 for p in p_max):
        raise UsageError(f"{_opt(args, 'p_max')}: expected values >= 0 [mm]")
    if not args.cm_max > 0:
        raise UsageError(f"{_opt(args, 'cm_max')}: expected a positive number [mm]")
    if args.cm_points < 2:
        raise UsageError(f"{_opt(args, 'cm_points')}: expected an integer >= 2")
    _positive(args, "chunk_size")
    solver = _solver(args.solver, _opt(args, "solver"))
    items = fig6.points(fig6.MODELS, p_max, args.cm_max, args.cm_points)
    run = _sweep(args, items, lambda chunk: fig6.solve_points(chunk, solver), "LPs",
                 "points.jsonl")
    if not run.complete:
        return 0
    result = fig6.from_rows(run.rows, {"solve (all chunks)": sum(run.seconds)})
    tolerated = fig6.tolerated_p_max(2.0, "fpc", solver=solver)
    found = fig6.claims(result, tolerated)
    paths = fig6.write(result, found, args.out, tolerated)
    print(fig6.format_summary(result, found))
    print("wrote " + ", ".join(str(p) for p in paths.values()))
    return 0


@_usage_errors
def cmd_rank(args) -> int:
    from pathlib import Path

    from jaxgrasp.planning import candidates, rank
    from jaxgrasp.paper.plot import ranking_png
    from jaxgrasp.io.sweep import atomic_write

    hand, obj, fingers, settings, solver, sampled = _sampled_candidates(
        args, "rank (which solves (6) beside it)", "top")

    def work(indices):
        result = candidates.evaluate(hand, obj, sampled, settings, indices=indices, solver=solver)
        return rank.score(result, hand, settings, solver)

    run = _sweep(args, list(range(args.n)), work, "candidates", "scores.jsonl")
    if not run.complete:
        return 0
    ranking = rank.from_records(run.rows)
    found = rank.agreement(ranking, args.top)
    out = Path(args.out)
    records = rank.records(ranking, run.rows)
    records, simulated = _simulate_survivors(
        args, hand, obj, fingers, settings, records,
        lambda r: r["status"] == "graspable", "rho_uncertain")
    atomic_write(out / "rank.jsonl", "".join(json.dumps(r) + "\n" for r in records))
    atomic_write(out / "rank_summary.json", json.dumps(
        {**found, "simulation": simulated,
         "seconds": {"sample": sampled.seconds, "score (all chunks)": sum(run.seconds)}},
        indent=1) + "\n")
    ranking_png(ranking, out / "rank.png")
    print(f"{args.n} candidates, {len(ranking.order)} solved; top {args.top} by rho* of (29):")
    print(f"{'rank':>4} {'cand':>5} {'rho(29)':>8} {'rho(6)':>8} {'load N':>7} {'CM mm':>6}  "
          "contact points [mm]")

    def fmt(v, spec):
        return "n/a" if v is None else format(v, spec)

    for r in records[:args.top]:
        if r["rank"] is None:
            break
        points = " ".join("(" + ",".join(f"{1e3 * v:.0f}" for v in p) + ")" for p in r["points"])
        print(f"{r['rank']:>4} {r['index']:>5} {fmt(r['rho_uncertain'], '8.4f')} "
              f"{fmt(r['rho_conventional'], '8.4f')} {fmt(r['max_load_N'], '7.3f')} "
              f"{fmt(r['max_cm_mm'], '6.2f')}  {points}")
    if simulated is not None:
        print(_simulated_line(simulated))
    spearman = "n/a" if found["spearman"] is None else f"{found['spearman']:.3f}"
    best_rank = found["conventional_best_rank_by_29"]
    best = ("no candidate is solved by both" if found["conventional_best"] is None else
            f"the best by (6) (candidate {found['conventional_best']}) ranks "
            f"{'n/a' if best_rank is None else best_rank + 1} by (29)")
    print(f"Spearman rank correlation of (29) and (6) over {found['solved_by_both']} candidates: "
          f"{spearman}; {len(found['swapped_pairs_in_top'])} pairs of the top {args.top} swap "
          f"order under (6); {best}")
    print(f"wrote {out / 'rank.jsonl'}, {out / 'rank_summary.json'}, {out / 'rank.png'} "
          f"(sampling {sampled.seconds:.1f} s, scoring {sum(run.seconds):.1f} s)")
    return 0


@_usage_errors
def cmd_search(args) -> int:
    from pathlib import Path

    from jaxgrasp.planning import search
    from jaxgrasp.paper.plot import search_png
    from jaxgrasp.io.sweep import atomic_write

    if args.simulate and args.optimise_pose:
        raise UsageError(f"{_opt(args, 'simulate')}: the simulated scene holds the object at "
                         "one pose; it cannot check grasps of --optimise-pose")
    for dest in ("target", "learning_rate", "contact_tol"):
        if not getattr(args, dest) > 0:
            raise UsageError(f"{_opt(args, dest)}: expected a positive number")
    if args.project_iterations < 0:
        raise UsageError(f"{_opt(args, 'project_iterations')}: expected an integer >= 0")
    hand, obj, fingers, settings, solver, sampled = _sampled_candidates(
        args, "search", "steps", "sample")
    search_settings = search.SearchSettings(
        target=args.target, steps=args.steps, learning_rate=args.learning_rate,
        contact_tol=args.contact_tol, optimise_pose=args.optimise_pose,
        project_iterations=args.project_iterations)

    def work(indices):
        return search.search_candidates(hand, obj, sampled, settings, search_settings,
                                        indices=indices, solver=solver)

    run = _sweep(args, list(range(args.n)), work, "candidates", "search.jsonl")
    if not run.complete:
        return 0
    out = Path(args.out)
    summary = search.summarise(run.rows, {"sample": sampled.seconds,
                                          "search (all chunks)": sum(run.seconds)})
    rows, simulated = _simulate_survivors(args, hand, obj, fingers, settings, run.rows,
                                          lambda r: r["rescued"], "rho")
    if simulated is not None:
        summary["simulation"] = simulated
        atomic_write(out / "search.jsonl", "".join(json.dumps(r) + "\n" for r in rows))
    atomic_write(out / "search_summary.json", json.dumps(summary, indent=1) + "\n")
    search_png(run.rows, out / "search.png", sample=args.sample, target=args.target)
    fraction = summary["fraction_rescued"]
    print(f"{args.n} candidates; searched {summary['searched']} (friction_infeasible or "
          f"cannot_grasp), rescued {summary['rescued']}"
          + ("" if fraction is None else f" ({100 * fraction:.1f} %)")
          + f"; median steps of the rescued {summary['median_steps_rescued']}; "
          f"{sum(run.seconds):.1f} s over {run.num_chunks} chunks")
    for status, entry in sorted(summary["by_initial_status"].items()):
        print(f"  {status:20s} searched {entry['searched']:5d}  rescued {entry['rescued']:5d}")
    if summary["best_rescued_rho"] is not None:
        print(f"  best rescued rho* (HiGHS re-verified) {summary['best_rescued_rho']:.4f}; "
              f"largest |rho_search - rho_verified| {summary['max_abs_rho_search_minus_verified']:.2e}")
    if simulated is not None:
        print(_simulated_line(simulated))
    print(f"wrote {out / 'search.jsonl'}, {out / 'search_summary.json'}, {out / 'search.png'}")
    return 0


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
                          progress=progress.update, object_pose=_object_pose(args))
    record.update(hand=hand.name, object=args.object, fingers=[hand.finger_names[f] for f in fingers],
                  q=list(map(float, q)))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write(out / "fig7.json", json.dumps(record, separators=(",", ":")) + "\n")
    fig7.plot(record, out / "fig7.png")
    print(fig7.format_table(record))
    print(f"{record['seconds']:.1f} s; wrote {out / 'fig7.json'}, {out / 'fig7.png'}")
    return 0


CAPACITY_MEANING = {
    "load": "largest load = t x the case's load (REWS scaled by t)",
    "cm_box": "largest CM box = t x the given half-widths, at the case's load",
    "force": "largest extra force at the CM = t x the given force, on top of the REWS",
}


@_usage_errors
def cmd_capacity(args) -> int:
    import numpy as np

    from jaxgrasp import capacity
    from jaxgrasp.io.case import CaseError

    chosen = [k for k in ("load", "cm_box", "force") if getattr(args, k)]
    if len(chosen) != 1:
        raise UsageError("give exactly one of --load, --cm-box and --force")
    kind = chosen[0]
    solver = _solver(args.solver)
    if kind == "cm_box":
        box = _floats(args.cm_box, "--cm-box", 3)
        if min(box) < 0 or not any(box):
            raise UsageError(f"--cm-box: expected half-widths >= 0, not all 0, got {args.cm_box!r}")
    elif kind == "force":
        force = _floats(args.force, "--force", 3)
        if not any(force):
            raise UsageError("--force: expected a nonzero direction")
    try:
        cases = _cases(args.case)
    except InputError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    bad = 0
    for label, line, text in cases:
        try:
            problem = _parse(text)
        except CaseError as e:
            bad += 1
            if args.json:
                print(json.dumps({**_invalid_record(args.case, line, f"{label}: {e}"),
                                  "kind": kind, "t": None}))
            else:
                print(f"error: {label}: {e}", file=sys.stderr)
            continue
        rews = np.asarray(problem.rews)
        if kind == "load":
            base, direction = capacity.load_directions(rews)
        elif kind == "cm_box":
            base, direction = capacity.cm_directions(rews, box)
        else:
            base, direction = capacity.force_directions(rews, force)
        try:
            # Only an extra force can support t > 0 but not the case's REWS (capacity docstring).
            result = capacity.solve_capacity(problem, base, direction, solver=solver,
                                             check_base=kind == "force")
        except Exception as e:  # noqa: BLE001 - a defect; one case never loses the others
            bad += 1
            message = f"{label}: could not be solved ({type(e).__name__}: {str(e)[:200]})"
            if args.json:
                print(json.dumps({**_invalid_record(args.case, line, message),
                                  "kind": kind, "t": None}))
            else:
                print(f"error: {message}", file=sys.stderr)
            continue
        status = capacity.CapacityStatus(int(result.status))
        t = None if np.isnan(result.t) else float(result.t)
        record = {"case": args.case, "line": line, "kind": kind, "status": status.label, "t": t,
                  "meaning": CAPACITY_MEANING[kind]}
        if args.json:
            print(json.dumps(record))
        else:
            shown = "n/a" if t is None else f"{t:.6g}"
            print(f"{label}: t = {shown} ({status.label}); {CAPACITY_MEANING[kind]}")
    return 1 if bad else 0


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


def _run_options(p, chunk_size: int, out: str | None, out_help: str):
    """Options of the resumable sweep commands (fig6, candidates, rank)."""
    p.add_argument("--config", help="a TOML or YAML file of this command's options "
                   "(e.g. configs/fig6.toml, configs/rank.yaml, configs/search.toml; options "
                   "given here override it)")
    p.add_argument("--out", default=out, help=out_help + (
        "" if out or "default:" in out_help else " (required)"))
    p.add_argument("--solver", default="auto", help="auto (default: on a GPU the fused IPM "
                   "kernel, else the batched IPM for FPC LPs and HiGHS for soft-finger ones: "
                   "the fastest exact choice in experiments/bench_pipeline.py), highs, pdhg, "
                   "ipm, fused-ipm")
    p.add_argument("--chunk-size", type=int, default=chunk_size,
                   help=f"work items per resumable chunk (default {chunk_size})")
    p.add_argument("--quiet", action="store_true",
                   help="no progress bar (there is none either when stderr is not a terminal)")
    p.add_argument("--restart", action="store_true",
                   help="discard a previous run in --out instead of resuming it")


def _sampling_options(p, n: int, out_help: str):
    """Options of the commands that sample candidates."""
    _grasp_options(p)
    p.add_argument("--n", type=int, default=n)
    p.add_argument("--seed", type=int, default=0)
    _run_options(p, 512, None, out_help)


def build_parser() -> argparse.ArgumentParser:
    from jaxgrasp.io.config import OptionParser

    parser = OptionParser(prog="jaxgrasp", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("solve", help="solve LP (29)/(6) for a grasp case (.json) or cases (.jsonl)")
    p.add_argument("case", help="a .json case file or a .jsonl file of cases, one per line")
    p.add_argument("--json", action="store_true", help="print JSON (one object per case)")
    p.add_argument("--solver", default="highs",
                   help="LP solver: highs (default, float64 reference), ipm, fused-ipm, pdhg, "
                   "or auto (on a GPU the fused IPM kernel, else the IPM for FPC, HiGHS for soft)")
    p.add_argument("--sensitivity", action="store_true",
                   help="also d rho*/d(P_max, mu, REWS, tau_max, contact positions) "
                   "(envelope theorem, from the solve's own primal and dual solution)")
    p.set_defaults(func=cmd_solve)
    p = sub.add_parser("table2", help="reproduce the paper's Table II (on a stand-in hand)")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=cmd_table2)
    p = sub.add_parser("case", help="write the grasp case of a hand posture on an object")
    _grasp_options(p)
    _posture_options(p)
    p.add_argument("--pretty", action="store_true", help="indent the JSON")
    p.set_defaults(func=cmd_case)
    p = sub.add_parser("candidates", help="sample contact sets, IK, batched rho*",
                       allow_abbrev=False)
    _sampling_options(p, 4096, "output folder (candidates.jsonl, one record per candidate; "
                      "config.toml; the run's manifest and chunks)")
    p.set_defaults(func=cmd_candidates, parser=p)
    p = sub.add_parser("rank", help="rank sampled candidates by rho* (29), max load, max CM",
                       allow_abbrev=False)
    _sampling_options(p, 1024, "output folder (rank.jsonl, rank_summary.json, rank.png, "
                      "config.toml; the run's manifest and chunks)")
    p.add_argument("--top", type=int, default=10)
    _simulate_options(p)
    p.set_defaults(func=cmd_rank, parser=p)
    p = sub.add_parser("search", help="posture search from candidates that are friction-"
                       "infeasible or cannot grasp (optax), re-verified by HiGHS",
                       allow_abbrev=False)
    _sampling_options(p, 256, "output folder (search.jsonl, search_summary.json, search.png, "
                      "config.toml; the run's manifest and chunks)")
    p.add_argument("--steps", type=int, default=200, help="step limit per candidate")
    p.add_argument("--target", type=float, default=1.0, help="stop at rho* <= target")
    p.add_argument("--learning-rate", type=float, default=0.004, help="Adam step size [rad]")
    p.add_argument("--contact-tol", type=float, default=1e-4,
                   help="largest fingertip-surface error of a proposed grasp [m]")
    p.add_argument("--project-iterations", type=int, default=4,
                   help="IK iterations per step that put the fingertips back on the surface")
    p.add_argument("--optimise-pose", action="store_true",
                   help="also search the object pose relative to the hand")
    p.add_argument("--sample", type=int, default=24, help="candidates drawn in search.png")
    _simulate_options(p)
    p.set_defaults(func=cmd_search, parser=p)
    p = sub.add_parser("simulate", help="simulated trials (MJX) of the proposed (29) and "
                       "conventional (6) inputs at a posture: the paper's Fig. 7",
                       allow_abbrev=False)
    _grasp_options(p, model_choices=("fpc", "soft", "both"), model_default="both",
                   formulation=False)
    _posture_options(p)
    p.add_argument("--trials", type=int, default=100, help="seeded trials per input setting "
                   "(trial 0 unperturbed)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--engine", choices=["mjx", "c"], default="mjx",
                   help="mjx (batched, default) or c (MuJoCo's C engine, one trial at a time)")
    p.add_argument("--check-c", type=int, default=0,
                   help="rerun the first N trials of every setting in MuJoCo C and report "
                   "the group agreement")
    p.add_argument("--scales", default="1.5,2,2.5",
                   help="conventional scale factors simulated besides matched strength")
    p.add_argument("--collide", choices=["fingertips", "all"], default="fingertips",
                   help="hand geoms that touch the object (default: the fingertips)")
    p.add_argument("--chunk-size", type=int, default=50, help="trials per MJX call")
    p.add_argument("--solver", default="highs", help="highs (default), ipm, fused-ipm, pdhg, auto")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--out", required=True,
                   help="output folder (fig7.json, fig7.png; experiments/fig7_mjx.py writes "
                   "the committed experiments/results/fig7) (required)")
    p.set_defaults(func=cmd_simulate)
    p = sub.add_parser("capacity", help="largest REWS scale t with rho <= 1 (one LP per case)")
    p.add_argument("case", help="a .json case file or a .jsonl file of cases")
    p.add_argument("--load", action="store_true", help="scale the whole REWS (largest load)")
    p.add_argument("--cm-box", help="CM-box half-widths DX,DY,DZ [m] scaled by t, at the case's load")
    p.add_argument("--force", help="an extra force FX,FY,FZ [N] at the CM scaled by t")
    p.add_argument("--json", action="store_true")
    p.add_argument("--solver", default="highs", help="highs (default), ipm, fused-ipm, pdhg, auto")
    p.set_defaults(func=cmd_capacity)
    p = sub.add_parser("fig6", help="the paper's Fig. 6 (max load vs CM deviation) on the stand-in",
                       allow_abbrev=False)
    p.add_argument("--p-max", default="0,1,2,3", help="P_max values [mm] (default 0,1,2,3)")
    p.add_argument("--cm-max", type=float, default=20.0, help="largest CM deviation [mm]")
    p.add_argument("--cm-points", type=int, default=201, help="CM-deviation points per curve")
    _run_options(p, 4096, None, "output folder (fig6.csv/json/png, config.toml; the run's "
                 "manifest and chunks; default: runs/fig6-HASH, HASH the first 8 hex digits "
                 "of the options' hash, so that other options never share a folder)")
    p.set_defaults(func=cmd_fig6, parser=p)
    return parser


def main(argv=None) -> int:
    from jaxgrasp.io import config

    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser().parse_args(argv)
    if hasattr(args, "parser"):
        try:
            config.apply(args.parser, args, argv, args.command)
        except config.ConfigError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        if args.out is None and args.command == "fig6":
            args.out = default_out(args.parser, args)
        if args.out is None:
            print("error: --out: expected an output folder (the option, or `out` in --config)",
                  file=sys.stderr)
            return 2
    _enable_x64()
    from jaxgrasp.runtime.programs import enable_cache

    enable_cache()  # $JAXGRASP_CACHE, else ~/.cache/jaxgrasp (programs.py)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
