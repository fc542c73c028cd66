"""`jaxgrasp launch`: real jax.distributed processes on 127.0.0.1 share a sweep,
survive a SIGKILL and resume, fail clearly when a peer never comes; the
launch options and SLURM's variables."""

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import jax
import pytest

from jaxgrasp.runtime import distributed

# A small fig6 sweep: 2 models x 3 P_max x 21 CM points = 126 LPs in 63 chunks.
SWEEP = ["fig6", "--p-max", "0,1,2", "--cm-points", "21", "--chunk-size", "2", "--solver",
         "highs", "--quiet"]
CHUNKS = 63
TIMING_KEYS = {"seconds"}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def environment() -> dict:
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    # The suite's persistent compilation cache (conftest sets it through
    # jax.config, which a subprocess does not inherit).
    if jax.config.jax_compilation_cache_dir:
        env["JAX_COMPILATION_CACHE_DIR"] = jax.config.jax_compilation_cache_dir
    return env


def jaxgrasp(*args, **popen):
    return subprocess.Popen([sys.executable, "-m", "jaxgrasp", *map(str, args)],
                            env=environment(), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, **popen)


def launch(port, process_id, out, timeout=60, num_processes=2, sweep=SWEEP):
    return jaxgrasp("launch", "--coordinator", f"127.0.0.1:{port}", "--num-processes",
                    num_processes, "--process-id", process_id, "--timeout", timeout, *sweep,
                    "--out", out)


def finished(proc, limit=300):
    out, err = proc.communicate(timeout=limit)
    return proc.returncode, out, err


def both(out, port=None):
    port = free_port() if port is None else port
    procs = [launch(port, p, out) for p in (0, 1)]
    return [finished(proc) for proc in procs]


def without_timing(value):
    if isinstance(value, dict):
        return {k: without_timing(v) for k, v in value.items() if k not in TIMING_KEYS}
    if isinstance(value, list):
        return [without_timing(v) for v in value]
    return value


def folder_contents(folder: Path) -> dict:
    """Every file's bytes, JSON files without their timing fields; the released
    results lock (who wrote the results, and when) is left out."""
    contents = {}
    for path in sorted(folder.rglob("*")):
        if path.is_file() and not path.name.startswith("results.lock."):
            key = path.relative_to(folder).as_posix()
            contents[key] = (without_timing(json.loads(path.read_text()))
                             if path.suffix == ".json" else path.read_bytes())
    return contents


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The same sweep in one plain process."""
    out = tmp_path_factory.mktemp("one") / "fig6"
    code, _, err = finished(jaxgrasp(*SWEEP, "--out", out))
    assert code == 0, err[-3000:]
    return folder_contents(out)


def test_two_processes_equal_one(reference, tmp_path):
    results = both(tmp_path / "two")
    for p, (code, _, err) in enumerate(results):
        assert code == 0, err[-3000:]
        assert f"launch: process {p} of 2: 1 local device(s), 2 in all" in err
    # The one whose finishing found every chunk done wrote the products.
    writers = [out for _, out, _ in results if "wrote " in out]
    assert len(writers) == 1
    assert folder_contents(tmp_path / "two") == reference


def test_a_killed_process_resumes_to_the_same_result(reference, tmp_path):
    out = tmp_path / "killed"
    port = free_port()
    first, second = launch(port, 0, out), launch(port, 1, out)
    # Process 1 runs the odd chunks: kill it once its first is written.
    deadline = time.time() + 240
    while not (out / "chunks" / "00001.done.json").exists():
        assert time.time() < deadline and second.poll() is None
        time.sleep(0.01)
    second.send_signal(signal.SIGKILL)
    assert second.wait(timeout=60) == -signal.SIGKILL
    code, _, err = finished(first)  # unaffected by its peer's death
    assert code == 0, err[-3000:]
    assert f"of {CHUNKS} chunks done in" in err
    done = sorted(int(p.name[:5]) for p in (out / "chunks").glob("*.done.json"))
    assert set(range(0, CHUNKS, 2)) <= set(done) and len(done) < CHUNKS  # mid-run
    assert not (out / "points.jsonl").exists()
    rerun = both(out)
    for code, _, err in rerun:
        assert code == 0, err[-3000:]
    assert f"32 of this process's 32 chunks were already done" in rerun[0][2]
    assert "of this process's 31 chunks were already done" in rerun[1][2]
    chunk_files = sorted(p.name for p in (out / "chunks").iterdir()
                         if not p.name.startswith("results.lock."))
    assert chunk_files == sorted([f"{i:05d}.jsonl" for i in range(CHUNKS)]
                                 + [f"{i:05d}.done.json" for i in range(CHUNKS)])
    assert len(list((out / "chunks").glob("results.lock.*"))) == 1  # the last writer's, released
    assert folder_contents(out) == reference


def test_a_peer_that_never_comes_fails_within_the_timeout(tmp_path):
    """Process 1 of one launch and process 0 of another, each alone."""
    start = time.monotonic()
    lone_peer = launch(free_port(), 1, tmp_path / "alone1", timeout=3)
    lone_coordinator = launch(free_port(), 0, tmp_path / "alone0", timeout=3)
    code, _, err = finished(lone_peer)
    assert code == 3 and "process 1 of 2: no coordinator answered at 127.0.0.1:" in err
    assert "within 3 s" in err and "Traceback" not in err
    code, _, err = finished(lone_coordinator)
    assert code == 3, err[-3000:]
    assert "process 0 of 2: 1 of 2 processes joined" in err and "missing process ids: 1" in err
    assert "Traceback" not in err
    assert time.monotonic() - start < 60  # start-ups and the 3-s timeouts


def test_bad_launch_command_lines_exit_2_before_waiting(tmp_path, capsys):
    from jaxgrasp.cli import main

    start = time.monotonic()
    port = free_port()
    base = ["launch", "--coordinator", f"127.0.0.1:{port}", "--num-processes", "2",
            "--process-id", "1", "--timeout", "120"]
    out = ["--out", str(tmp_path)]
    for argv, message in [
            ([*base, "solve", "case.json"], "launch: expected a sweep command"),
            ([*base, *SWEEP, *out, "--restart"], "--restart: with several processes"),
            (["launch", "--num-processes", "2", "fig6"], "--coordinator: missing"),
            ([*base[:-2], "--timeout", "0", "fig6"], "--timeout: expected a positive number"),
            # The sweep's own checks, before the process meets its (absent) peers.
            ([*base, *SWEEP, *out, "--chunk-size", "0"], "--chunk-size: expected a positive"),
            ([*base, *SWEEP, *out, "--p-max", "-1"], "--p-max: expected values >= 0"),
            ([*base, "rank", "--object", "cylinder", *out], "--object: object: 'cylinder'")]:
        assert main(argv) == 2, argv
        assert message in capsys.readouterr().err, argv
    assert time.monotonic() - start < 60


def rendezvous_all(launches, hashes=None, stagger=0.0):
    """Run the rendezvous of Launches in threads (each started `stagger` s after
    the one before): their errors (None when ok)."""
    hashes = hashes or ["a" * 12] * len(launches)
    errors = [None] * len(launches)

    def meet(i):
        try:
            distributed.rendezvous(launches[i], hashes[i])
        except distributed.LaunchError as e:
            errors[i] = str(e)

    threads = []
    for i in range(len(launches)):
        threads.append(threading.Thread(target=meet, args=(i,)))
        threads[-1].start()
        time.sleep(stagger)
    for t in threads:
        t.join(30)
    return errors


def local(port, n, p, timeout=5):
    return distributed.Launch("127.0.0.1", port, n, p, timeout=timeout)


def test_rendezvous_refuses_mismatched_processes():
    port = free_port()
    assert rendezvous_all([local(port, 2, 0), local(port, 2, 1)]) == [None, None]
    errors = rendezvous_all([local(port, 2, 0), local(port, 3, 1)])
    assert "process 1 was started with --num-processes 3, process 0 with 2" in errors[0]
    assert errors[1].startswith("process 1 of 3: process 0 stopped the launch: process 1 was")
    # Process 2 runs another sweep: process 1, which had joined, is told why at once.
    start = time.monotonic()
    errors = rendezvous_all([local(port, 3, 0, 20), local(port, 3, 1, 20), local(port, 3, 2, 20)],
                            hashes=["a" * 12, "a" * 12, "b" * 12], stagger=0.5)
    assert "process 2 runs another sweep (options hash bbbbbbbbbbbb) than process 0" in errors[0]
    assert errors[1].startswith("process 1 of 3: process 0 stopped the launch: process 2 runs")
    assert "process 0 stopped the launch: process 2 runs another sweep" in errors[2]
    assert time.monotonic() - start < 10  # not the 20-s timeout


def test_a_peer_that_joined_and_went_away_may_join_again():
    """Three processes: process 1 says hello and dies; process 0, still waiting
    for process 2, forgets it, and process 1's restart joins (no duplicate)."""
    port = free_port()
    errors = []
    zero = threading.Thread(target=lambda: errors.append(
        distributed.rendezvous(local(port, 3, 0, 30), "h")))
    zero.start()
    for _ in range(200):
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=1) as gone:
                gone.sendall(f"{distributed.PROTOCOL} 3 1 h\n".encode())
            break
        except OSError:
            time.sleep(0.05)
    time.sleep(1.5)  # process 0 looks at its peers every second
    assert rendezvous_all([local(port, 3, 1, 30), local(port, 3, 2, 30)], ["h", "h"],
                          stagger=0.5) == [None, None]
    zero.join(10)
    assert errors == [None]


def test_the_coordinator_port_in_use_is_an_error():
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        with pytest.raises(distributed.LaunchError, match="cannot listen on 127.0.0.1 port"):
            distributed.rendezvous(distributed.Launch("127.0.0.1", port, 2, 0, timeout=2))


def test_slurm_variables():
    env = {"SLURM_PROCID": "3", "SLURM_NTASKS": "4", "SLURM_JOB_ID": "123456",
           "SLURM_JOB_NODELIST": "gpu[007-010,012],cpu1", "SLURM_STEP_NODELIST": "gpu[008-011]"}
    launch_ = distributed.resolve(None, None, None, environ=env, timeout=30)
    assert (launch_.host, launch_.port, launch_.num_processes, launch_.process_id) == (
        "gpu008", distributed.SLURM_PORT_BASE + 3456, 4, 3)
    assert launch_.source == "slurm" and launch_.timeout == 30 and launch_.bind_host == "::"
    del env["SLURM_STEP_NODELIST"]
    assert distributed.resolve(None, None, None, port=4000, environ=env).coordinator == "gpu007:4000"
    for nodelist, first in [("node-a", "node-a"), ("rack1-n[3-5]", "rack1-n3"),
                            ("n[1-2]-ib", "n1-ib"), ("rack[1-2]-node[01-04]", "rack1-node01"),
                            ("a[1-2],b[3]", "a1"), ("node[001-004]", "node001"),
                            ("gpu[007-010,012],cpu1", "gpu007"), ("h.example.org", "h.example.org")]:
        assert distributed.first_node(nodelist) == first, nodelist
    # Options win over SLURM's variables.
    launch_ = distributed.resolve("127.0.0.1:5000", "2", "0", environ=env)
    assert (launch_.coordinator, launch_.num_processes, launch_.bind_host) == (
        "127.0.0.1:5000", 2, "127.0.0.1")
    assert distributed.resolve("[::1]:5000", 2, 1).coordinator == "[::1]:5000"


@pytest.mark.parametrize("options, environ, message", [
    ((None, None, None), {}, "--coordinator: expected --coordinator HOST:PORT"),
    (("127.0.0.1:5000", 2, None), {}, "--process-id: missing"),
    (("127.0.0.1", 2, 0), {}, "--coordinator: expected HOST:PORT, got '127.0.0.1'"),
    (("127.0.0.1:70000", 2, 0), {}, "--coordinator: expected a port in 1-65535"),
    (("127.0.0.1:5000", 2, 2), {}, "--process-id: expected 0 <= P < --num-processes (2), got 2"),
    (("127.0.0.1:5000", "two", 0), {}, "--num-processes: expected an integer >= 1, got 'two'"),
    ((None, None, None), {"SLURM_PROCID": "0", "SLURM_NTASKS": "x"},
     "SLURM_NTASKS: expected an integer >= 1"),
    ((None, None, None), {"SLURM_PROCID": "0", "SLURM_NTASKS": "2"}, "SLURM_NODELIST: not set"),
    ((None, None, None), {"SLURM_PROCID": "0", "SLURM_NTASKS": "2", "SLURM_NODELIST": "[1-2]"},
     "SLURM_NODELIST: expected a SLURM node list"),
    ((None, None, None), {"SLURM_PROCID": "0", "SLURM_NTASKS": "2", "SLURM_NODELIST": "a[1-2"},
     "SLURM_NODELIST: expected a SLURM node list"),
    ((None, None, None), {"SLURM_PROCID": "2", "SLURM_NTASKS": "2", "SLURM_NODELIST": "a"},
     "SLURM_PROCID: expected 0 <= SLURM_PROCID < SLURM_NTASKS (2), got 2"),
])
def test_bad_launch_options_name_the_option(options, environ, message):
    with pytest.raises(distributed.LaunchOptionError) as error:
        distributed.resolve(*options, environ=environ)
    assert message in str(error.value)


@pytest.mark.parametrize("port", [0, 70000])
def test_a_slurm_port_out_of_range_is_an_error(port):
    env = {"SLURM_PROCID": "0", "SLURM_NTASKS": "2", "SLURM_NODELIST": "a"}
    with pytest.raises(distributed.LaunchOptionError, match="--port: expected a port in 1-65535"):
        distributed.resolve(None, None, None, port=port, environ=env)
