"""The jaxgrasp command: solve (json / jsonl), table2, errors and exit codes."""

import json
import pathlib
import subprocess
import sys

import pytest

from jaxgrasp.cli import main
from jaxgrasp.paper import table2

ROOT = pathlib.Path(__file__).resolve().parents[1]
CASES = ROOT / "configs" / "cases"


def test_solve_json_has_result_fields(capsys):
    assert main(["solve", str(CASES / "table2_fpc_uncertain.json"), "--json"]) == 0
    record = json.loads(capsys.readouterr().out)
    for key in ("status", "rho", "gamma", "internal_wrenches", "joint_torques"):
        assert key in record
    paper = table2.PAPER[("fpc", "uncertain")]["wrenches"]
    assert record["internal_wrenches"][0][0] == pytest.approx(paper[0][0], rel=5e-3)
    assert len(record["internal_wrenches"]) == 3 and len(record["joint_torques"]) == 12


def test_solve_summary_is_readable(capsys):
    assert main(["solve", str(CASES / "table2_soft_uncertain.json")]) == 0
    out = capsys.readouterr().out
    assert "rho* =" in out and "phi [Nm]" in out and "status:" in out


def test_jsonl_bad_line_gets_its_own_record(tmp_path, capsys):
    lines = (CASES / "table2_all.jsonl").read_text().splitlines()
    bad = json.loads(lines[0])
    bad["mu_s"] = -1
    path = tmp_path / "mixed.jsonl"
    path.write_text("\n".join([lines[1], json.dumps(bad), "{not json", lines[3]]) + "\n")
    assert main(["solve", str(path), "--json"]) == 1
    records = [json.loads(r) for r in capsys.readouterr().out.splitlines()]
    assert [r["line"] for r in records] == [1, 2, 3, 4]
    assert records[0]["status"] in ("graspable", "cannot_grasp")
    assert records[1]["status"] == "invalid_input" and "field 'mu_s'" in records[1]["error"]
    assert "line 2" in records[1]["error"]
    assert "not valid JSON" in records[2]["error"]
    expected = main(["solve", str(CASES / "table2_soft_conventional.json"), "--json"])
    single = json.loads(capsys.readouterr().out.splitlines()[-1])
    assert expected == 0 and records[3]["rho"] == pytest.approx(single["rho"], rel=1e-12)


def test_bad_case_one_line_error_and_exit_code(tmp_path):
    case = json.loads((CASES / "table2_fpc_uncertain.json").read_text())
    case["contacts"][1]["normal"] = [0, 0, 0]
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(case))
    proc = subprocess.run([sys.executable, "-m", "jaxgrasp", "solve", str(path)],
                          capture_output=True, text=True)
    assert proc.returncode == 1
    assert proc.stderr.strip().count("\n") == 0  # one line, no traceback
    assert "field 'contacts[1].normal'" in proc.stderr and "Traceback" not in proc.stderr


def test_missing_file_and_unknown_solver(capsys):
    assert main(["solve", "no/such/case.json"]) == 1
    assert "no such file" in capsys.readouterr().err
    assert main(["solve", str(CASES / "table2_fpc_uncertain.json"), "--solver", "cplex"]) == 2
    assert capsys.readouterr().err == UNKNOWN_SOLVER


UNKNOWN_SOLVER = "error: --solver: expected one of ['auto', 'fused-ipm', 'highs', 'ipm', 'pdhg'], got 'cplex'\n"


@pytest.mark.parametrize("command", [["capacity", str(CASES / "table2_fpc_uncertain.json"), "--load"],
                                     ["fig6", "--out", "unused"]])
def test_every_command_names_an_unknown_solver_alike(command, capsys):
    assert main(command + ["--solver", "cplex"]) == 2
    assert capsys.readouterr().err == UNKNOWN_SOLVER


@pytest.mark.parametrize("command", [["solve"], ["capacity", "--load"]])
def test_unreadable_case_files_get_one_error_line(tmp_path, capsys, command):
    """A directory, a file that is not UTF-8, an empty .jsonl and a missing
    file: `error: PATH: ...` and exit 1 from solve and capacity alike, no
    traceback and no records."""
    (tmp_path / "bytes.json").write_bytes(bytes(range(128, 228)))
    (tmp_path / "empty.jsonl").write_text("\n  \n")
    for path, fragment in ((tmp_path, "is a directory"),
                           (tmp_path / "bytes.json", "not UTF-8 text"),
                           (tmp_path / "empty.jsonl", "no cases"),
                           (tmp_path / "missing.json", "no such file")):
        argv = [command[0], str(path), *command[1:], "--json"]
        assert main(argv) == 1, argv
        captured = capsys.readouterr()
        assert captured.err.startswith(f"error: {path}: {fragment}"), captured.err
        assert captured.err.count("\n") == 1, captured.err
        assert captured.out == ""


def test_simulate_needs_an_out_folder(capsys):
    """No default --out: a run never writes over the committed Fig. 7 results."""
    with pytest.raises(SystemExit) as exit_:
        main(["simulate", "--keyframe", "table2", "--trials", "1"])
    assert exit_.value.code == 2
    assert "--out" in capsys.readouterr().err


def test_table2_prints_ours_beside_papers(capsys):
    assert main(["table2"]) == 0
    out = capsys.readouterr().out
    assert "stand-in" in out.lower() and "3.1270" in out
    assert main(["table2", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    ours = result["fpc/uncertain"]["ours"]["internal_wrenches"]
    assert ours[0][0] == pytest.approx(3.127, rel=5e-3)
    # The shipped stand-in is calibrated: its four rho values within 5 % of the paper's.
    for column in result.values():
        assert column["ours"]["rho"] == pytest.approx(column["paper"]["rho"], rel=0.05)


def test_batched_solver_matches_highs_on_mixed_jsonl(tmp_path, capsys, solver="ipm"):
    from conftest import random_problem
    from jaxgrasp.io.case import problem_to_case

    lines = (CASES / "table2_all.jsonl").read_text().splitlines()
    # Three families (FPC and soft with 3 contacts, FPC with 4) through the
    # command's family batching, with the batched IPM; every batched solver's
    # accuracy (PDHG's too) on every contact count is tests/solver_accuracy.py's.
    for seed, (model, nc) in enumerate([("fpc", 4), ("fpc", 3), ("soft", 3), ("fpc", 4)]):
        case = problem_to_case(random_problem(seed, model=model, num_contacts=nc, load=2.0 + seed))
        lines.append(json.dumps(case))
    path = tmp_path / "mixed.jsonl"
    path.write_text("\n".join(lines) + "\n")
    assert main(["solve", str(path), "--json", "--solver", "highs"]) == 0
    reference = [json.loads(r) for r in capsys.readouterr().out.splitlines()]
    assert main(["solve", str(path), "--json", "--solver", solver]) == 0
    records = [json.loads(r) for r in capsys.readouterr().out.splitlines()]
    assert [r["line"] for r in records] == list(range(1, len(lines) + 1))
    for ours, ref in zip(records, reference):
        assert ours["status"] == ref["status"]
        if ref["rho"] is not None:
            assert ours["rho"] == pytest.approx(ref["rho"], rel=1e-7)


def test_solve_sensitivity_json_and_summary(tmp_path, capsys):
    """--sensitivity: each solved case's record carries d rho*/d(data) equal to
    `sensitivity.sensitivity` of the parsed case; an unsolved case gets null;
    the summary prints it. (The values themselves are checked against central
    differences in tests/test_gradients.py.)"""
    import functools

    import jax
    import jax.numpy as jnp
    import numpy as np
    from conftest import random_problem
    from jaxgrasp.io.case import parse_case, problem_to_case
    from jaxgrasp.cli.cases import format_solution
    from jaxgrasp.lp import HiGHS
    from jaxgrasp.sensitivity import sensitivity

    solved = problem_to_case(random_problem(101, p_max=0.002))
    infeasible = dict(solved, mu_s=0.01)  # mu_eq <= 0 (19)
    path = tmp_path / "two.jsonl"
    path.write_text(json.dumps(solved) + "\n" + json.dumps(infeasible) + "\n")
    assert main(["solve", str(path), "--json", "--sensitivity"]) == 0
    first, second = [json.loads(r) for r in capsys.readouterr().out.splitlines()]
    assert first["status"] == "cannot_grasp" and second["status"] == "friction_infeasible"
    assert second["sensitivity"] is None
    batch = jax.tree_util.tree_map(lambda *a: jnp.stack(a),
                                   *[parse_case(c) for c in (solved, infeasible)])
    expected = jax.jit(jax.vmap(functools.partial(sensitivity, solver=HiGHS())))(batch)
    assert set(first["sensitivity"]) == {"p_max_object", "p_max_finger", "mu_s", "mu_m",
                                         "rews", "tau_max", "position"}
    for name, value in first["sensitivity"].items():
        np.testing.assert_allclose(value, np.asarray(getattr(expected, name))[0], rtol=1e-12,
                                   atol=1e-15, err_msg=name)
    assert np.isnan(float(expected.p_max_object[1]))
    summary = format_solution("two.jsonl:1", first)
    assert f"d rho*/d P°max = {float(expected.p_max_object[0]):.6g} 1/m" in summary
    assert main(["solve", str(path), "--json"]) == 0  # without the flag: no entry
    assert all("sensitivity" not in json.loads(r) for r in capsys.readouterr().out.splitlines())


def test_solve_streams_each_family_chunk_and_keeps_them_on_a_crash(tmp_path, capsys,
                                                                   monkeypatch):
    """Records come out, in input order, as each family chunk is solved: when
    the run is interrupted in the second chunk (Ctrl-C, here simulated), the
    lines of the first (and the bad line between them) are already out."""
    from jaxgrasp import family

    lines = (CASES / "table2_all.jsonl").read_text().splitlines()
    # FPC (lines 1-2), a bad line, then soft (lines 4-5): two families.
    path = tmp_path / "two_families.jsonl"
    path.write_text("\n".join([lines[0], lines[1], "[1]", lines[2], lines[3]]) + "\n")
    solve_chunk = family.solve_chunk
    calls = []

    def interrupted(*args, **options):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt("interrupted in the second chunk")
        return solve_chunk(*args, **options)

    monkeypatch.setattr(family, "solve_chunk", interrupted)
    with pytest.raises(KeyboardInterrupt, match="second chunk"):
        main(["solve", str(path), "--json"])
    records = [json.loads(r) for r in capsys.readouterr().out.splitlines()]
    assert [r["line"] for r in records] == [1, 2, 3]
    assert [r["status"] for r in records] == ["graspable", "graspable", "invalid_input"]
