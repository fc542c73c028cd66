"""Resumable chunked runs: identical results after a kill -9, refused config changes."""

import json
import os
import pathlib
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from jaxgrasp.io import sweep

SCRIPT = textwrap.dedent("""
    import sys, time
    from jaxgrasp.io import sweep

    def work(chunk):
        time.sleep(float(sys.argv[2]))
        return [{"item": i, "square": i * i} for i in chunk]

    sweep.run({"kind": "squares", "n": 40}, list(range(40)), work, sys.argv[1], chunk_size=4)
""")


def run_script(tmp_path, out, delay):
    script = tmp_path / "job.py"
    script.write_text(SCRIPT)
    return subprocess.Popen([sys.executable, str(script), str(out), str(delay)])


def test_kill_and_resume_gives_the_uninterrupted_result(tmp_path):
    reference = tmp_path / "reference"
    assert run_script(tmp_path, reference, 0.0).wait() == 0
    out = tmp_path / "interrupted"
    proc = run_script(tmp_path, out, 0.3)
    deadline = time.time() + 60
    while len(list((out / "chunks").glob("*.jsonl"))) < 3 and time.time() < deadline:
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    done_before = len(list((out / "chunks").glob("*.jsonl")))
    assert 3 <= done_before < 10 and not (out / "results.jsonl").exists()
    assert run_script(tmp_path, out, 0.0).wait() == 0
    assert (out / "results.jsonl").read_text() == (reference / "results.jsonl").read_text()
    rows = [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()]
    assert [r["item"] for r in rows] == list(range(40))


def test_changed_config_is_refused(tmp_path):
    sweep.run({"a": 1}, [1, 2], lambda c: [{"x": x} for x in c], tmp_path, chunk_size=1)
    with pytest.raises(sweep.SweepError, match="another config"):
        sweep.run({"a": 2}, [1, 2], lambda c: [{"x": x} for x in c], tmp_path, chunk_size=1)


def test_chunks_of_other_code_are_refused(tmp_path, monkeypatch):
    """A resumed run never mixes rows computed by two versions of jaxgrasp."""
    def work(chunk):
        return [{"x": x} for x in chunk]

    sweep.run({"a": 1}, [1, 2], work, tmp_path, chunk_size=1)
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    assert manifest["code"] == sweep.code_fingerprint()
    monkeypatch.setattr(sweep, "code_fingerprint", lambda: "f" * 64)
    with pytest.raises(sweep.SweepError, match="another jaxgrasp .*ffffffffffff"):
        sweep.run({"a": 1}, [1, 2], work, tmp_path, chunk_size=1)
    sweep.discard(tmp_path)
    assert sweep.run({"a": 1}, [1, 2], work, tmp_path, chunk_size=1).rows == [{"x": 1}, {"x": 2}]
    # A manifest from before the fingerprint was recorded.
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    del manifest["code"]
    (tmp_path / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(sweep.SweepError, match="not recorded"):
        sweep.run({"a": 1}, [1, 2], work, tmp_path, chunk_size=1)


def test_code_fingerprint_follows_the_source(tmp_path):
    import shutil
    import jaxgrasp

    copy = tmp_path / "jaxgrasp"
    shutil.copytree(os.path.dirname(jaxgrasp.__file__), copy)
    assert sweep.code_fingerprint(copy) == sweep.code_fingerprint()
    (copy / "io" / "sweep.py").write_text((copy / "io" / "sweep.py").read_text() + "\n")
    assert sweep.code_fingerprint(copy) != sweep.code_fingerprint()


def test_interrupted_fig6_command_resumes_to_the_uninterrupted_result(tmp_path, monkeypatch,
                                                                      capsys):
    from jaxgrasp.paper import fig6
    from jaxgrasp.cli import main

    argv = ["fig6", "--solver", "highs", "--p-max", "0,3", "--cm-max", "10", "--cm-points", "3",
            "--chunk-size", "2"]
    assert main([*argv, "--out", str(tmp_path / "whole")]) == 0
    solve_points, calls = fig6.solve_points, []

    def interrupted(chunk, solver):
        if len(calls) == 2:
            raise KeyboardInterrupt
        calls.append(len(chunk))
        return solve_points(chunk, solver)

    monkeypatch.setattr(fig6, "solve_points", interrupted)
    with pytest.raises(KeyboardInterrupt):
        main([*argv, "--out", str(tmp_path / "cut")])
    assert len(list((tmp_path / "cut" / "chunks").glob("*.done.json"))) == 2
    monkeypatch.setattr(fig6, "solve_points", solve_points)
    capsys.readouterr()
    assert main([*argv, "--out", str(tmp_path / "cut")]) == 0
    assert "2 of 6 chunks were already done" in capsys.readouterr().err
    for name in ("points.jsonl", "fig6.csv"):
        assert (tmp_path / "cut" / name).read_text() == (tmp_path / "whole" / name).read_text()
    # Another config in the same folder is refused; --restart discards the old run.
    assert main([*argv[:-1], "3", "--out", str(tmp_path / "cut")]) == 2
    assert "holds a run of another config" in capsys.readouterr().err
    assert main([*argv[:-1], "3", "--out", str(tmp_path / "cut"), "--restart"]) == 0
    assert len(list((tmp_path / "cut" / "chunks").glob("*.jsonl"))) == 4
    # Without --out, each config gets a folder of its own (runs/fig6-HASH): no refusal,
    # and the same config resumes its own run.
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 0 and main([*argv[:-1], "3"]) == 0
    folders = sorted((tmp_path / "runs").glob("fig6-*"))
    assert len(folders) == 2 and all((f / "fig6.csv").exists() for f in folders)
    capsys.readouterr()
    assert main(argv) == 0
    assert "6 of 6 chunks were already done" in capsys.readouterr().err
    assert (tmp_path / "whole" / "fig6.csv").read_text() in [
        (f / "fig6.csv").read_text() for f in folders]


def test_help_names_every_default_output_folder(capsys):
    from jaxgrasp.cli import main

    with pytest.raises(SystemExit):
        main(["fig6", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "default: runs/fig6-HASH" in text
    for command in ("candidates", "rank", "search", "simulate"):
        with pytest.raises(SystemExit):
            main([command, "--help"])
        text = " ".join(capsys.readouterr().out.split())
        assert "(required)" in text, command


def test_the_demo_writes_only_untracked_files():
    """make demo's Fig. 6 goes to demo/fig6 (configs/fig6.toml), which git
    ignores: a demo run never rewrites the committed experiments/results."""
    import subprocess

    from jaxgrasp.io import config

    root = pathlib.Path(__file__).resolve().parents[1]
    out = config.read(root / "configs" / "fig6.toml")["out"]
    assert out == "demo/fig6"
    assert "demo/" in (root / ".gitignore").read_text().splitlines()
    try:  # and git agrees, where this is a git work tree
        inside = subprocess.run(["git", "rev-parse", "--is-inside-work-tree"], cwd=root,
                                capture_output=True, text=True).stdout.strip() == "true"
    except OSError:  # no git
        inside = False
    for name in ("fig6.csv", "fig6.json", "fig6.png", "manifest.json") if inside else ():
        check = subprocess.run(["git", "check-ignore", "-q", f"{out}/{name}"], cwd=root)
        assert check.returncode == 0, name


def test_a_corrupted_chunk_is_recomputed(tmp_path):
    work = lambda c: [{"x": x} for x in c]  # noqa: E731
    first = sweep.run({"a": 1}, list(range(6)), work, tmp_path, chunk_size=2)
    sweep.chunk_path(tmp_path, 1).write_text('{"x": 99}\n')  # not what its record hashed
    again = sweep.run({"a": 1}, list(range(6)), work, tmp_path, chunk_size=2)
    assert again.computed_now == 1 and again.rows == first.rows == [{"x": x} for x in range(6)]


def test_processes_share_chunks(tmp_path):
    work = lambda c: [{"x": x} for x in c]  # noqa: E731
    part = sweep.run({"a": 1}, list(range(10)), work, tmp_path, 2, process_index=1,
                     process_count=2)
    assert not part.complete and part.done == 2 and part.rows is None
    whole = sweep.run({"a": 1}, list(range(10)), work, tmp_path, 2, process_index=0,
                      process_count=2)
    assert whole.complete and whole.computed_now == 3
    assert [r["x"] for r in whole.rows] == list(range(10))


def test_progress_bar_only_on_a_terminal():
    from jaxgrasp.io import progress

    class Stream:
        def __init__(self, tty):
            self.tty = tty

        def isatty(self):
            return self.tty

    assert progress.enabled(False, Stream(True))
    assert not progress.enabled(True, Stream(True))
    assert not progress.enabled(False, Stream(False))

    import io

    class Terminal(io.StringIO):
        def isatty(self):
            return True

    for quiet, tty in [(False, True), (True, True), (False, False)]:
        stream = Terminal() if tty else io.StringIO()
        with progress.bar(40, "LPs", quiet, initial=10, stream=stream) as bar:
            time.sleep(0.2)
            bar.update(10)
        text = stream.getvalue()
        if quiet or not tty:
            assert text == ""
        else:  # count, rate and ETA
            assert "20/40" in text and "LPs/s" in text and "<" in text
