"""The `jaxgrasp` command: a thin layer over the Python API.

  jaxgrasp solve CASE.json [--json] [--solver highs|pdhg|ipm]
  jaxgrasp solve CASES.jsonl --json        one JSON object per input line, in order
  jaxgrasp table2 [--json]                 the paper's Table II beside ours

Exit status: 0 when every case was read and solved (whatever its grasp status),
1 when some case had bad input (each gets its own error line or record),
2 for a bad command line.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import jax


def _enable_x64():
    jax.config.update("jax_enable_x64", True)


def _cases(path):
    """(label, line number or None, text) for each case in a .json or .jsonl file."""
    with open(path) as f:
        text = f.read()
    if path.endswith(".jsonl"):
        for number, line in enumerate(text.splitlines(), start=1):
            if line.strip():
                yield f"{path} line {number}", number, line
    else:
        yield path, None, text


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
    return "\n".join(lines)


def shape_key(problem):
    """Grasps with equal keys have equal LP shapes and can be solved as one batch."""
    c = problem.contacts
    return (problem.model, problem.formulation, problem.facets, problem.nmu_friction,
            c.num_contacts, c.num_joints, problem.rews.shape[0], problem.stiffness is None)


def solve_all(problems, solver):
    """Solve a list of GraspProblems, batching those of one shape; records in input order."""
    import jax
    import jax.numpy as jnp

    from .solve import solve

    records = [None] * len(problems)
    groups = {}
    for i, problem in enumerate(problems):
        groups.setdefault(shape_key(problem), []).append(i)
    for members in groups.values():
        batch = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *[problems[i] for i in members])
        solution = solve(batch, solver=solver)
        for k, i in enumerate(members):
            records[i] = solution[k].to_dict()
    return records


def cmd_solve(args) -> int:
    from .case import CaseError, decode, parse_case
    from .lp import get_solver

    try:
        solver = get_solver(args.solver)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if not os.path.exists(args.case):
        print(f"error: {args.case}: no such file", file=sys.stderr)
        return 1
    entries = []  # (label, line, problem or error message)
    for label, line, text in _cases(args.case):
        try:
            entries.append((label, line, parse_case(decode(text))))
        except CaseError as e:
            entries.append((label, line, f"{label}: {e}"))
    valid = [i for i, e in enumerate(entries) if not isinstance(e[2], str)]
    records = dict(zip(valid, solve_all([entries[i][2] for i in valid], solver)))
    for i, (label, line, item) in enumerate(entries):
        if isinstance(item, str):
            if args.json:
                print(json.dumps({"case": args.case, "line": line, "status": "invalid_input",
                                  "error": item}))
            else:
                print(f"error: {item}", file=sys.stderr)
        elif args.json:
            print(json.dumps({"case": args.case, "line": line, **records[i]}))
        else:
            print(format_solution(label, records[i]))
            print()
    return 1 if len(valid) < len(entries) else 0


def cmd_table2(args) -> int:
    from . import table2

    result = table2.reproduce()
    if args.json:
        print(json.dumps(result))
    else:
        print(table2.format_table(result))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="jaxgrasp", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("solve", help="solve LP (29)/(6) for a grasp case (.json) or cases (.jsonl)")
    p.add_argument("case", help="a .json case file or a .jsonl file of cases, one per line")
    p.add_argument("--json", action="store_true", help="print JSON (one object per case)")
    p.add_argument("--solver", default="highs",
                   help="LP solver: highs (default, float64 reference), pdhg, ipm")
    p.set_defaults(func=cmd_solve)
    p = sub.add_parser("table2", help="reproduce the paper's Table II (on a stand-in hand)")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=cmd_table2)
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    _enable_x64()
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
