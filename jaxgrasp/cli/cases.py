"""The commands that read case files: `solve` and `capacity` (.json or .jsonl,
line by line, streamed records)."""

from __future__ import annotations

import json
import os
import sys

from jaxgrasp.cli.common import InputError, UsageError, _floats, _solver, _usage_errors


MAX_FILE_BYTES = 2**30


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
