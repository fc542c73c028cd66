"""Hostile input through `jaxgrasp solve` and `capacity`: seeded mutations of
valid cases (hostile_cases.py), each as a .jsonl line between good lines and
some as a single file. No exception may leave the command; each line gets one
record; a good line's record is its record alone; a mutated line is
invalid_input naming a field, or, where the mutation left a valid case, the
status and rho* of the independent numpy + scipy reference.

JAXGRASP_FUZZ_MUTATIONS (default 96) and JAXGRASP_FUZZ_SEED (default 0) run
a longer or another seeded run.
"""

import contextlib
import io
import json
import os
import pathlib
import sys
import traceback

import pytest

from jaxgrasp.capacity import T_CAP
from jaxgrasp.cli import main

import hostile_cases

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "experiments"))
import numpy_reference  # noqa: E402 (numpy + scipy only)

COUNT = int(os.environ.get("JAXGRASP_FUZZ_MUTATIONS", "96"))
SEED = int(os.environ.get("JAXGRASP_FUZZ_SEED", "0"))
GOOD_EVERY = 8  # a good line after every GOOD_EVERY mutated ones
SINGLE_FILES = 24  # mutations also run as a .json file of their own
BASES = ["table2_fpc_uncertain.json", "table2_soft_uncertain.json", "table2_fpc_conventional.json"]
SOLVED = {"graspable", "cannot_grasp", "friction_infeasible"}


def run(argv):
    """(exit status, stdout, stderr) of the command; fails the test on any exception."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(argv)
        except SystemExit as e:  # argparse
            code = e.code
        except BaseException:  # noqa: BLE001 - a traceback is the failure looked for
            pytest.fail(f"{argv}: traceback\n{traceback.format_exc()}")
    return code, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def hostile(tmp_path_factory):
    """The bases, the mutations and a .jsonl file of both (good lines between)."""
    folder = tmp_path_factory.mktemp("hostile")
    bases = [json.loads((ROOT / "configs" / "cases" / name).read_text()) for name in BASES]
    items = list(hostile_cases.mutations(bases, COUNT, SEED))
    lines, kinds = [], []  # kinds[i]: None for a good line (base index in good)
    good = {}
    for i, (kind, text) in enumerate(items):
        if i % GOOD_EVERY == 0:
            base = (i // GOOD_EVERY) % len(bases)
            good[len(lines)] = base
            lines.append(json.dumps(bases[base]).encode())
            kinds.append(None)
        lines.append(text)
        kinds.append(kind)
    path = folder / "hostile.jsonl"
    path.write_bytes(b"\n".join(lines) + b"\n")
    alone = {}
    for b, base in enumerate(bases):
        single = folder / f"base{b}.json"
        single.write_text(json.dumps(base))
        code, out, _ = run(["solve", str(single), "--json"])
        assert code == 0
        alone[b] = json.loads(out)
    return path, lines, kinds, good, alone, items, folder


def strip(record):
    return {k: v for k, v in record.items() if k not in ("case", "line")}


def check_mutated(record, text, kind):
    """invalid_input naming a field, or the reference's status and rho*."""
    if record["status"] == "invalid_input" and "error" in record:
        assert "field '" in record["error"] or "not UTF-8" in record["error"], (kind, record)
        return False
    case = json.loads(text)  # accepted, so it is JSON
    ref = numpy_reference.reference(case)
    assert record["status"] in SOLVED | {"invalid_input"}, (kind, record["status"], record)
    assert record["status"] == ref["status"], (kind, record["status"], ref)
    if ref["rho"] is not None:
        assert record["rho"] == pytest.approx(ref["rho"], rel=1e-6, abs=1e-9), kind
    return True


def test_every_line_of_a_hostile_jsonl_gets_its_own_record(hostile):
    path, lines, kinds, good, alone, _, _ = hostile
    code, out, err = run(["solve", str(path), "--json"])
    records = [json.loads(line) for line in out.splitlines()]
    assert [r["line"] for r in records] == list(range(1, len(lines) + 1)), err[-2000:]
    accepted = 0
    for i, (record, kind) in enumerate(zip(records, kinds)):
        if kind is None:
            assert strip(record) == strip(alone[good[i]]), i
        else:
            accepted += check_mutated(record, lines[i], kind)
    rejected = len(lines) - len(good) - accepted
    assert code == (1 if rejected else 0)
    assert rejected >= COUNT // 2  # the mutations are mostly hostile
    assert "Warning" not in err and "Traceback" not in err


def test_capacity_reads_a_hostile_jsonl_line_by_line(hostile):
    path, lines, kinds, good, _, _, folder = hostile
    alone = {}
    for b in set(good.values()):
        code, out, _ = run(["capacity", str(folder / f"base{b}.json"), "--load", "--json"])
        assert code == 0
        alone[b] = json.loads(out)
    code, out, err = run(["capacity", str(path), "--load", "--json"])
    records = [json.loads(line) for line in out.splitlines()]
    assert [r["line"] for r in records] == list(range(1, len(lines) + 1)), err[-2000:]
    for i, (record, kind) in enumerate(zip(records, kinds)):
        if kind is None:
            assert strip(record) == strip(alone[good[i]]), i
        elif record["status"] == "invalid_input" and "error" in record:
            assert "field '" in record["error"] or "not UTF-8" in record["error"], (kind, record)
        else:
            assert record["status"] in ("optimal", "unbounded", "infeasible_at_zero",
                                        "friction_infeasible", "invalid_input"), (kind, record)
    assert code == 1 and "Traceback" not in err


def test_a_hostile_single_file_exits_1_with_one_error_line(hostile):
    _, _, _, _, _, items, folder = hostile
    for k, (kind, text) in enumerate(items[:SINGLE_FILES]):
        single = folder / f"single{k}.json"
        single.write_bytes(text)
        code, out, err = run(["solve", str(single)])
        if code == 0:  # still a valid case: solved, as the reference says
            assert "status:" in out, kind
            continue
        assert code == 1, (kind, code, err)
        assert out == "" and err.startswith("error: ") and len(err.splitlines()) == 1, (kind, err)


def test_a_chunk_that_fails_loses_only_its_own_lines(hostile, monkeypatch):
    """A defect in one grasp family's solve (simulated) gives its lines
    invalid_input records that say so; the other families' lines are solved."""
    from jaxgrasp import family

    _, _, _, _, alone, _, folder = hostile
    bases = [json.loads((folder / f"base{b}.json").read_text()) for b in range(len(BASES))]
    path = folder / "two_families.jsonl"
    path.write_text("\n".join(json.dumps(b) for b in bases) + "\n")
    solve_chunk = family.solve_chunk

    def failing(problems, fam, members, *args, **kwargs):
        if fam.model.value == "soft":
            raise RuntimeError("simulated defect")
        return solve_chunk(problems, fam, members, *args, **kwargs)

    monkeypatch.setattr(family, "solve_chunk", failing)
    code, out, _ = run(["solve", str(path), "--json"])
    records = [json.loads(line) for line in out.splitlines()]
    assert code == 1 and [r["line"] for r in records] == [1, 2, 3]
    assert strip(records[0]) == strip(alone[0]) and strip(records[2]) == strip(alone[2])
    assert records[1]["status"] == "invalid_input"
    assert "could not be solved (RuntimeError: simulated defect)" in records[1]["error"]


def test_comments_blank_lines_and_a_byte_order_mark(hostile):
    """Blank lines and lines starting with # are skipped (documented), a
    leading BOM is read past, and // is no comment: its line is invalid_input."""
    _, _, _, _, alone, _, folder = hostile
    good = (folder / "base0.json").read_text()
    path = folder / "comments.jsonl"
    path.write_bytes(b"\xef\xbb\xbf" + "\n".join(
        [good, "# a comment", "   ", "  # an indented comment", "// not a comment", good]).encode()
        + b"\n")
    code, out, _ = run(["solve", str(path), "--json"])
    records = [json.loads(line) for line in out.splitlines()]
    assert code == 1 and [r["line"] for r in records] == [1, 5, 6]
    assert strip(records[0]) == strip(records[2]) == strip(alone[0])
    assert "a comment line starts with #" in records[1]["error"]


def _corner(base, name, change):
    case = json.loads(json.dumps(base))
    change(case)
    case["name"] = name
    return case


def _range_corners(bases):
    fpc, soft = bases[0], bases[1]
    nq = len(fpc["tau_max"])
    alternating = [1e6 if k % 2 else 1e-6 for k in range(nq)]
    big_box = {"load": 1e6, "gravity": [1.0, 1.0, 1.0], "cm_deviation": [10.0, 10.0, 10.0]}
    tiny_load = {"load": 1e-6, "gravity": [0.0, -1.0, 0.0], "cm_deviation": [0.0, 0.0, 0.0]}

    def scale(name, factor):
        def change(case):
            for contact in case["contacts"]:
                contact[name] = (json.loads(json.dumps(contact[name]),
                                            parse_float=lambda s: float(s) * factor))
        return change

    return [
        _corner(fpc, "torque limits 1e-6", lambda c: c.update(tau_max=[1e-6] * nq)),
        _corner(fpc, "torque limits 1e-6 beside 1e6", lambda c: c.update(tau_max=alternating)),
        _corner(soft, "soft, limits 1e-6 beside 1e6", lambda c: c.update(tau_max=alternating)),
        _corner(fpc, "1e6 N, 10 m CM box", lambda c: c.update(rews=big_box)),
        _corner(fpc, "1e6 N, 10 m box, limits 1e-6",
                lambda c: c.update(rews=big_box, tau_max=[1e-6] * nq)),
        _corner(fpc, "1e-6 N on limits of 1e6", lambda c: c.update(rews=tiny_load, tau_max=[1e6] * nq)),
        _corner(soft, "mu_m 1e-5", lambda c: c.update(mu_m=1e-5)),
        _corner(fpc, "P^F_max 1 m", lambda c: c.update(p_max_finger=1.0)),
        _corner(fpc, "dJ/dq x 1e4", scale("jacobian_dq", 1e4)),
        _corner(fpc, "Jacobians x 1e-6", scale("jacobian", 1e-6)),
    ]


def test_the_corners_of_the_ranges_solve_as_the_reference_says(hostile):
    """Cases at the corners of the documented ranges (tiny beside huge) are
    solved: HiGHS's status and rho* as the numpy reference's, and capacity's
    largest load is 1 / rho* (the LP is homogeneous in the REWS)."""
    _, _, _, _, _, _, folder = hostile
    bases = [json.loads((ROOT / "configs" / "cases" / name).read_text()) for name in BASES]
    cases = _range_corners(bases)
    path = folder / "corners.jsonl"
    path.write_text("".join(json.dumps(c) + "\n" for c in cases))
    code, out, _ = run(["solve", str(path), "--json"])
    records = [json.loads(line) for line in out.splitlines()]
    assert code == 0 and len(records) == len(cases)
    code, out, _ = run(["capacity", str(path), "--load", "--json"])
    loads = [json.loads(line) for line in out.splitlines()]
    for case, record, load in zip(cases, records, loads):
        ref = numpy_reference.reference(case)
        assert record["status"] == ref["status"], case["name"]
        assert record["status"] in ("graspable", "cannot_grasp"), case["name"]
        assert record["rho"] == pytest.approx(ref["rho"], rel=1e-7), case["name"]
        if 1.0 / record["rho"] < T_CAP:
            assert load["status"] == "optimal", case["name"]
            assert load["t"] * record["rho"] == pytest.approx(1.0, rel=1e-9), case["name"]
        else:  # the load could grow beyond capacity's cap
            assert load["status"] == "unbounded", case["name"]
