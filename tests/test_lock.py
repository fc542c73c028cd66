"""The results lock (io.lock) and the last-writer step of a sweep (io.sweep):
one writer among processes that finish together, the stale-lock rule."""

import json
import os
import socket
import subprocess
import sys
import textwrap
import time

from jaxgrasp.io import lock, sweep

ROUNDS = 5
HOLD = 0.5  # seconds a winner holds the lock: every contender arrives meanwhile


def dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def claim_file(path, generation, owner, age=0.0):
    target = path.with_name(f"{path.name}.{generation}")
    target.write_text(json.dumps(owner) + "\n")
    if age:
        stamp = time.time() - age
        os.utime(target, (stamp, stamp))
    return target


def test_one_holder_and_release(tmp_path):
    path = tmp_path / "results.lock"
    with lock.held(path) as first:
        assert first.held and first.owner["pid"] == os.getpid()
        assert [p.name for p in tmp_path.iterdir()] == ["results.lock.0"]
        # Another claimant while the owner lives (this process, so alive): refused.
        with lock.held(path) as second:
            assert not second.held and second.owner["token"] == first.owner["token"]
    assert list(tmp_path.iterdir()) == []  # released
    with lock.held(path) as again:
        assert again.held


def test_a_claim_of_a_dead_process_on_this_host_is_stale(tmp_path):
    path = tmp_path / "results.lock"
    claim_file(path, 0, {"host": socket.gethostname(), "pid": dead_pid()})
    with lock.held(path) as claim:
        assert claim.held
        assert sorted(p.name for p in tmp_path.iterdir()) == ["results.lock.1"]


def test_another_hosts_claim_is_stale_only_when_not_refreshed(tmp_path):
    path = tmp_path / "results.lock"
    other = {"host": "another-host.invalid", "pid": 1}
    claim_file(path, 0, other, age=lock.STALE_AFTER - 20)
    with lock.held(path) as claim:
        assert not claim.held and claim.describe() == "another-host.invalid:1"
    claim_file(path, 0, other, age=lock.STALE_AFTER + 20)
    with lock.held(path) as claim:
        assert claim.held
    assert list(tmp_path.iterdir()) == []


def test_the_holder_keeps_its_claim_fresh(tmp_path):
    path = tmp_path / "results.lock"
    with lock.held(path, refresh_every=0.05) as claim:
        assert claim.held
        target = tmp_path / "results.lock.0"
        stamp = time.time() - 100
        os.utime(target, (stamp, stamp))
        time.sleep(0.5)
        assert time.time() - target.stat().st_mtime < 5
        assert not lock.is_stale(target, claim.owner, stale_after=5)


CONTENDER = textwrap.dedent("""
    import json, os, sys, time
    from pathlib import Path
    from jaxgrasp.io import lock

    folder, go, rounds, hold = Path(sys.argv[1]), Path(sys.argv[2]), int(sys.argv[3]), float(sys.argv[4])
    for r in range(rounds):
        while not (go.parent / f"{go.name}.{r}").exists():
            time.sleep(0.001)
        with lock.held(folder / f"round{r}" / "results.lock") as claim:
            if claim.held:
                # No other holder may be inside at the same time.
                inside = folder / f"round{r}" / "inside"
                fd = os.open(inside, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
                os.write(fd, str(os.getpid()).encode())
                os.close(fd)
                time.sleep(hold)
                (folder / f"round{r}" / f"won.{os.getpid()}").write_text("")
                inside.unlink()
""")


def contend(tmp_path, prepare, processes=3):
    """`processes` processes race for the lock in ROUNDS fresh folders (each
    prepared by prepare(path)); returns the winners' pids per round."""
    script = tmp_path / "contender.py"
    script.write_text(CONTENDER)
    for r in range(ROUNDS):
        (tmp_path / f"round{r}").mkdir()
        prepare(tmp_path / f"round{r}" / "results.lock")
    go = tmp_path / "go"
    procs = [subprocess.Popen([sys.executable, str(script), str(tmp_path), str(go), str(ROUNDS),
                               str(HOLD)], stderr=subprocess.PIPE, text=True)
             for _ in range(processes)]
    time.sleep(2.0)  # every contender imported and waiting
    for r in range(ROUNDS):
        (tmp_path / f"go.{r}").write_text("")
        time.sleep(HOLD + 0.5)
    for proc in procs:
        _, err = proc.communicate(timeout=120)
        assert proc.returncode == 0, err[-2000:]
    return [sorted(p.name for p in (tmp_path / f"round{r}").glob("won.*")) for r in range(ROUNDS)]


def test_processes_racing_for_a_free_lock_elect_one(tmp_path):
    winners = contend(tmp_path, lambda path: None)
    assert all(len(w) == 1 for w in winners), winners


def test_processes_racing_to_break_a_stale_lock_elect_one(tmp_path):
    stale = {"host": socket.gethostname(), "pid": dead_pid()}
    winners = contend(tmp_path, lambda path: claim_file(path, 0, stale))
    assert all(len(w) == 1 for w in winners), winners


FINISHER = textwrap.dedent("""
    import json, os, sys, time
    from pathlib import Path
    from jaxgrasp.io import sweep

    out, go, index = Path(sys.argv[1]), Path(sys.argv[2]), int(sys.argv[3])
    # Both processes must see every chunk done: each waits after its records
    # (long enough for the other's last one) before it looks.
    refresh = sweep._refresh_manifest
    sweep._refresh_manifest = lambda *a: (refresh(*a), time.sleep(0.3))

    def work(chunk):
        while chunk[0] >= 4 and not go.exists():  # the last chunks (2, 3) end together
            time.sleep(0.001)
        return [{"x": x, "square": x * x} for x in chunk]

    def finish(run):
        fd = os.open(out / "finished", os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        os.write(fd, str(os.getpid()).encode())
        os.close(fd)
        time.sleep(0.2)
        return 0

    run = sweep.run({"kind": "race"}, list(range(8)), work, out, 2, process_index=index,
                    process_count=2, finish=finish)
    print(json.dumps({"wrote": run.rows is not None, "writer": run.writer,
                      "complete": run.complete}))
""")


def test_processes_finishing_together_write_the_results_once(tmp_path):
    script = tmp_path / "finisher.py"
    script.write_text(FINISHER)
    for r in range(ROUNDS // 2):
        out, go = tmp_path / f"run{r}", tmp_path / f"go{r}"
        procs = [subprocess.Popen([sys.executable, str(script), str(out), str(go), str(i)],
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
                 for i in range(2)]
        while len(list(out.glob("chunks/*.done.json"))) < 2:  # chunks 0 and 1
            time.sleep(0.01)
        go.write_text("")
        reports = []
        for proc in procs:
            stdout, err = proc.communicate(timeout=120)
            assert proc.returncode == 0, err[-2000:]
            reports.append(json.loads(stdout.strip().splitlines()[-1]))
        assert all(r["complete"] for r in reports)  # both looked after the last chunk
        assert sorted(r["wrote"] for r in reports) == [False, True], reports
        writer = [r["writer"] for r in reports if r["wrote"]][0]
        assert all(r["writer"] == writer for r in reports)  # the other names the writer
        assert (out / "finished").read_text() == writer.rsplit(":", 1)[1]
        rows = [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()]
        assert rows == [{"x": x, "square": x * x} for x in range(8)]
        assert not list(out.glob("chunks/results.lock*")) and not list(out.glob("**/*.tmp"))


def test_a_rerun_after_a_writer_died_writes_the_results(tmp_path):
    work = lambda c: [{"x": x} for x in c]  # noqa: E731
    part = sweep.run({"a": 1}, list(range(4)), work, tmp_path, 2, process_index=0,
                     process_count=2)
    assert part.rows is None
    claim_file(tmp_path / "chunks" / "results.lock", 0,
               {"host": socket.gethostname(), "pid": dead_pid()})  # died while writing
    whole = sweep.run({"a": 1}, list(range(4)), work, tmp_path, 2, process_index=1,
                      process_count=2, finish=lambda run: 7)
    assert whole.finished == 7 and [r["x"] for r in whole.rows] == [0, 1, 2, 3]
    assert whole.writer == f"{socket.gethostname()}:{os.getpid()}"
