"""Resumable chunked runs: identical results after a kill -9, refused config changes."""

import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from jaxgrasp import sweep

SCRIPT = textwrap.dedent("""
    import sys, time
    from jaxgrasp import sweep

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
