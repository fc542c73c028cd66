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


def names(folder):
    return sorted(p.name for p in folder.iterdir())


def released(folder, name):
    return bool(json.loads((folder / name).read_text()).get("released"))


def test_one_holder_and_release(tmp_path):
    path = tmp_path / "results.lock"
    with lock.held(path) as first:
        assert first.held and first.owner["pid"] == os.getpid()
        assert names(tmp_path) == ["results.lock.0"]
        # Another claimant while the owner lives (this process, so alive): refused.
        with lock.held(path) as second:
            assert not second.held and second.owner["token"] == first.owner["token"]
    # Released: the claim stays, marked, so that its number is never used again.
    assert names(tmp_path) == ["results.lock.0"] and released(tmp_path, "results.lock.0")
    with lock.held(path) as again:
        assert again.held and names(tmp_path) == ["results.lock.1"]
    assert released(tmp_path, "results.lock.1")


def test_a_claimant_that_decided_late_never_holds_beside_the_holder(tmp_path, monkeypatch):
    """C finds claim 0 stale; before C makes claim 1, A takes over (1) and
    releases, and B takes the next (2). C's claim 1 is then not the highest:
    C withdraws it and finds B holding."""
    path = tmp_path / "results.lock"
    claim_file(path, 0, {**lock.machine(), "pid": dead_pid()})
    judged, holders = lock.is_stale, {}

    def late(target, owner, stale_after=lock.STALE_AFTER):
        verdict = judged(target, owner, stale_after)
        if not holders:
            holders["A"] = "running"
            with lock.held(path) as a:
                holders["A"] = a.held
            holders["B"] = lock.held(path)
            holders["B claim"] = holders["B"].__enter__()
        return verdict

    monkeypatch.setattr(lock, "is_stale", late)
    with lock.held(path) as c:
        monkeypatch.setattr(lock, "is_stale", judged)
        assert holders["A"] is True and holders["B claim"].held
        assert not c.held and c.owner["token"] == holders["B claim"].owner["token"]
        assert names(tmp_path) == ["results.lock.2"]
        with lock.held(path) as d:
            assert not d.held
    holders["B"].__exit__(None, None, None)


def test_a_claim_of_a_dead_process_on_this_host_is_stale(tmp_path):
    path = tmp_path / "results.lock"
    claim_file(path, 0, {**lock.machine(), "pid": dead_pid()})
    with lock.held(path) as claim:
        assert claim.held
        assert names(tmp_path) == ["results.lock.1"]


def test_a_dead_pid_of_another_machine_with_this_host_name_is_not_stale(tmp_path):
    """Cloned machines share host names; a pid means nothing across boots or
    pid namespaces: such a claim goes stale only by its age."""
    path = tmp_path / "results.lock"
    for other in ({"boot": "another-boot"}, {"pidns": "pid:[1]"}):
        claim_file(path, 0, {**lock.machine(), **other, "pid": dead_pid()})
        with lock.held(path) as claim:
            assert not claim.held


def test_another_hosts_claim_is_stale_only_when_not_refreshed(tmp_path):
    path = tmp_path / "results.lock"
    other = {"host": "another-host.invalid", "pid": 1}
    claim_file(path, 0, other, age=lock.STALE_AFTER - 20)
    with lock.held(path) as claim:
        assert not claim.held and claim.describe() == "another-host.invalid:1"
    claim_file(path, 0, other, age=lock.STALE_AFTER + 20)
    with lock.held(path) as claim:
        assert claim.held
    assert names(tmp_path) == ["results.lock.1"] and released(tmp_path, "results.lock.1")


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
        here = folder / f"round{r}"
        with lock.held(here / "results.lock") as claim:
            answered = time.time()
            if claim.held:
                # No other holder may be inside at the same time.
                fd = os.open(here / "inside", os.O_CREAT | os.O_EXCL | os.O_WRONLY)
                os.close(fd)
                time.sleep(hold)
                (here / "inside").unlink()
                record = {"token": claim.owner["token"], "claiming": claim.owner["time"],
                          "acquired": answered, "released": time.time()}
            else:
                record = {"owner": claim.owner.get("token"), "answered": answered}
        kind = "won" if claim.held else "lost"
        (here / f"{kind}.{os.getpid()}").write_text(json.dumps(record))
""")


def contend(tmp_path, prepare, processes=3):
    """`processes` processes race for the lock in ROUNDS fresh folders (each
    prepared by prepare(path)), all let go at once. Asserts that each round has
    a holder, that holders never overlap (a later one is a process that
    arrived after the release: the machine is loaded), and that every process
    refused names a holder of that round (or found its claim still being
    written), refused after that holder began to claim. Returns the number of
    holders per round."""
    script = tmp_path / "contender.py"
    script.write_text(CONTENDER)
    for r in range(ROUNDS):
        (tmp_path / f"round{r}").mkdir()
        prepare(tmp_path / f"round{r}" / "results.lock")
    go = tmp_path / "go"
    procs = [subprocess.Popen([sys.executable, str(script), str(tmp_path), str(go), str(ROUNDS),
                               str(HOLD)], stderr=subprocess.PIPE, text=True)
             for _ in range(processes)]
    time.sleep(2.0)  # the contenders import and wait
    for r in range(ROUNDS):
        (tmp_path / f"go.{r}").write_text("")
        time.sleep(HOLD + 0.5)
    for proc in procs:
        _, err = proc.communicate(timeout=120)
        assert proc.returncode == 0, err[-2000:]
    holders = []
    for r in range(ROUNDS):
        here = tmp_path / f"round{r}"
        won = sorted((json.loads(p.read_text()) for p in here.glob("won.*")),
                     key=lambda w: w["acquired"])
        lost = [json.loads(p.read_text()) for p in here.glob("lost.*")]
        assert len(won) + len(lost) == processes and won
        for first, then in zip(won, won[1:]):  # one after the other (a late arrival)
            assert then["acquired"] >= first["released"]
        by_token = {w["token"]: w for w in won}
        for refused in lost:
            # The holder it names; None: it found the holder's claim still being
            # written (created, not yet filled), which counts as held.
            started = ([by_token[refused["owner"]]] if refused["owner"] is not None else won)
            assert any(refused["answered"] >= w["claiming"] for w in started)
        holders.append(len(won))
    return holders


def test_processes_racing_for_a_free_lock_never_hold_it_together(tmp_path):
    assert all(h >= 1 for h in contend(tmp_path, lambda path: None))


def test_processes_racing_to_break_a_stale_lock_never_hold_it_together(tmp_path):
    stale = {**lock.machine(), "pid": dead_pid()}
    assert all(h >= 1 for h in contend(tmp_path, lambda path: claim_file(path, 0, stale)))


FINISHER = textwrap.dedent("""
    import json, os, sys, time
    from pathlib import Path
    from jaxgrasp.io import sweep

    out, go, index = Path(sys.argv[1]), Path(sys.argv[2]), int(sys.argv[3])
    # Both processes must see every chunk done: each waits after its records
    # (long enough for the other's last one) before it looks.
    write = sweep.atomic_write

    def write_then_wait(path, text):
        write(path, text)
        if path.name.endswith(".done.json"):
            time.sleep(0.3)

    sweep.atomic_write = write_then_wait

    def work(chunk):
        while chunk[0] >= 4 and not go.exists():  # the last chunks (2, 3) end together
            time.sleep(0.001)
        return [{"x": x, "square": x * x} for x in chunk]

    def finish(run):
        fd = os.open(out / "finished", os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        os.write(fd, str(os.getpid()).encode())
        os.close(fd)
        time.sleep(0.5)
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
        locks = list(out.glob("chunks/results.lock*"))
        assert len(locks) == 1 and released(locks[0].parent, locks[0].name)
        assert not list(out.glob("**/*.tmp"))


def test_a_rerun_after_a_writer_died_writes_the_results(tmp_path):
    work = lambda c: [{"x": x} for x in c]  # noqa: E731
    part = sweep.run({"a": 1}, list(range(4)), work, tmp_path, 2, process_index=0,
                     process_count=2)
    assert part.rows is None
    claim_file(tmp_path / "chunks" / "results.lock", 0,
               {**lock.machine(), "pid": dead_pid()})  # died while writing
    whole = sweep.run({"a": 1}, list(range(4)), work, tmp_path, 2, process_index=1,
                      process_count=2, finish=lambda run: 7)
    assert whole.finished == 7 and [r["x"] for r in whole.rows] == [0, 1, 2, 3]
    assert whole.writer == f"{socket.gethostname()}:{os.getpid()}"


def test_a_peer_that_looks_after_the_writer_has_finished_does_not_write_again(tmp_path,
                                                                             monkeypatch):
    """Process 0's last record is written; before it looks, process 1 finishes,
    writes the results and its products and releases the lock. Process 0 then
    takes the (released) lock, finds the results written from the same chunks
    and leaves them: the products are written once."""
    work = lambda c: [{"x": x} for x in c]  # noqa: E731
    finished, write = [], sweep.atomic_write

    def peer_finishes_meanwhile(path, text):
        write(path, text)
        if path.name == "00002.done.json":  # process 0's last chunk
            other = sweep.run({"a": 1}, list(range(8)), work, tmp_path, 2, process_index=1,
                              process_count=2, finish=lambda run: finished.append(1))
            assert other.rows is not None and finished == [1]

    sweep.run({"a": 1}, list(range(8)), work, tmp_path, 2, process_index=1, process_count=2)
    (tmp_path / "chunks" / "00003.done.json").unlink()  # process 1 is not done yet
    monkeypatch.setattr(sweep, "atomic_write", peer_finishes_meanwhile)
    late = sweep.run({"a": 1}, list(range(8)), work, tmp_path, 2, process_index=0,
                     process_count=2, finish=lambda run: finished.append(0))
    assert late.complete and late.rows is None and finished == [1]
    assert late.writer == f"{socket.gethostname()}:{os.getpid()}"
    # A rerun (nothing left to compute) writes the results and products again.
    again = sweep.run({"a": 1}, list(range(8)), work, tmp_path, 2, process_index=0,
                      process_count=2, finish=lambda run: finished.append(2))
    assert again.rows == [{"x": x} for x in range(8)] and finished == [1, 2]
