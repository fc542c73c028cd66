"""Starting one process of a multi-process sweep: who it is, its peers, jax.distributed.

A sweep over several hosts runs one process per host (`jaxgrasp launch`,
docs/sweeps.md). Each process needs its id p, the number of processes N and
the coordinator's address (process 0's host and a port), from options or from
SLURM's environment (`from_slurm`). `start(launch)` then

  1. meets its peers (`rendezvous`): process 0 listens on the coordinator
     address, every other process connects (retrying) and says who it is, the
     hash of its options and N; process 0 answers `ok` once all N are there
     (a peer that joined and went away is forgotten and may join again), or
     stops every joined process with a message naming the missing ids, a
     duplicate id or a mismatch. The meeting ends after `timeout` seconds: a
     peer that never comes up is an error with a message, never a hang (JAX's
     own initialisation would abort the process after its timeout with a C++
     stack trace);
  2. calls `jax.distributed.initialize` (process 0 hosts the coordination
     service on the same port) and reads the device topology: every process
     sees the N processes' devices, `jax.process_index()` = p and
     `jax.process_count()` = N (initialisation and its shutdown barrier take
     `timeout` too; a peer that dies in the moment between the meeting and
     the shutdown makes JAX abort the others);
  3. calls `jax.distributed.shutdown()`. jaxgrasp's sweeps need no
     communication after the start (each process solves its own chunks on its
     local devices and meets the others in the shared folder), and a
     coordination service left running would tie the processes together: a
     process that finishes first waits at JAX's shutdown barrier, after
     `shutdown_timeout_seconds` (300 s) the service aborts every process (the
     ones still working too), and a killed process aborts the others once its
     heartbeats stop. After the shutdown each process finishes, or is killed,
     on its own; `jax.process_index()` and `jax.process_count()` keep their
     values, so `io.sweep` splits the chunks by them.

A coordinator on a loopback address (127.0.0.1, localhost, ::1) listens
there only; elsewhere it listens on every interface unless `bind` names one.
"""

from __future__ import annotations

import contextlib
import dataclasses
import errno
import ipaddress
import select
import math
import os
import re
import socket
import time

PROTOCOL = "jaxgrasp-launch 1"
DEFAULT_TIMEOUT = 300.0
SLURM_PORT_BASE = 20000  # SLURM's port: SLURM_PORT_BASE + SLURM_JOB_ID % 10000


class LaunchError(RuntimeError):
    """A launch that cannot start: a peer that never came, a mismatch, a port in use."""


class LaunchOptionError(ValueError):
    """An option or SLURM variable that cannot describe a launch; the message names it."""


@dataclasses.dataclass(frozen=True)
class Launch:
    """One process of a launch: coordinator host and port (process 0's), N and p.

    source: "options" or "slurm"; bind: the address process 0 listens on
    (None: the coordinator host if it is a loopback address, else every
    interface); timeout: seconds any process waits for its peers."""

    host: str
    port: int
    num_processes: int
    process_id: int
    source: str = "options"
    bind: str | None = None
    timeout: float = DEFAULT_TIMEOUT

    @property
    def coordinator(self) -> str:
        return f"[{self.host}]:{self.port}" if ":" in self.host else f"{self.host}:{self.port}"

    @property
    def bind_host(self) -> str:
        if self.bind is not None:
            return self.bind
        return self.host if is_loopback(self.host) else "::"

    def describe(self) -> str:
        return f"process {self.process_id} of {self.num_processes}"


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def parse_address(text: str, option: str = "--coordinator") -> tuple[str, int]:
    """(host, port) of HOST:PORT or [IPv6]:PORT."""
    match = re.fullmatch(r"\[([^\]]+)\]:(\d+)|([^:\[\]]+):(\d+)", text or "")
    if match is None:
        raise LaunchOptionError(f"{option}: expected HOST:PORT, got {text!r}")
    host = match.group(1) or match.group(3)
    port = int(match.group(2) or match.group(4))
    if not 0 < port < 65536:
        raise LaunchOptionError(f"{option}: expected a port in 1-65535, got {port}")
    return host, port


def first_node(nodelist: str, variable: str = "SLURM_NODELIST") -> str:
    """The first host of a SLURM node list: 'gpu[003-007,012],cpu1' -> 'gpu003',
    'rack[1-2]-node[01-04]' -> 'rack1-node01', 'n[1-2]-ib' -> 'n1-ib'."""
    text = nodelist or ""
    first, depth = "", 0
    for char in text:  # the first comma-separated entry (commas in brackets do not count)
        if char == "," and depth == 0:
            break
        depth += {"[": 1, "]": -1}.get(char, 0)
        if depth not in (0, 1):
            break
        first += char
    host = re.sub(r"\[([^\]]*)\]", lambda m: re.split(r"[-,]", m.group(1))[0], first)
    if (depth != 0 or not host or "[" in host or "]" in host
            or not re.fullmatch(r"[A-Za-z0-9._-]+", host) or first.startswith("[")):
        raise LaunchOptionError(f"{variable}: expected a SLURM node list, got {nodelist!r}")
    return host


def _integer(text, name: str, low: int) -> int:
    try:
        value = int(text)
    except (TypeError, ValueError):
        raise LaunchOptionError(f"{name}: expected an integer >= {low}, got {text!r}") from None
    if value < low:
        raise LaunchOptionError(f"{name}: expected an integer >= {low}, got {value}")
    return value


def from_slurm(environ, port: int | None = None) -> Launch | None:
    """The launch SLURM describes (one task per process, `srun`), None outside SLURM.

    p = SLURM_PROCID, N = SLURM_NTASKS, the coordinator is the first node of
    SLURM_STEP_NODELIST (else SLURM_JOB_NODELIST, SLURM_NODELIST), port `port`
    or SLURM_PORT_BASE + SLURM_JOB_ID % 10000."""
    if "SLURM_PROCID" not in environ or "SLURM_NTASKS" not in environ:
        return None
    process_id = _integer(environ["SLURM_PROCID"], "SLURM_PROCID", 0)
    num_processes = _integer(environ["SLURM_NTASKS"], "SLURM_NTASKS", 1)
    if process_id >= num_processes:
        raise LaunchOptionError(f"SLURM_PROCID: expected 0 <= SLURM_PROCID < SLURM_NTASKS "
                                f"({num_processes}), got {process_id}")
    for variable in ("SLURM_STEP_NODELIST", "SLURM_JOB_NODELIST", "SLURM_NODELIST"):
        if environ.get(variable):
            host = first_node(environ[variable], variable)
            break
    else:
        raise LaunchOptionError("SLURM_NODELIST: not set (SLURM_PROCID and SLURM_NTASKS are); "
                                "give --coordinator HOST:PORT")
    if port is None:
        port = SLURM_PORT_BASE + _integer(environ.get("SLURM_JOB_ID", "0"), "SLURM_JOB_ID", 0) % 10000
    elif not 0 < port < 65536:
        raise LaunchOptionError(f"--port: expected a port in 1-65535, got {port}")
    return Launch(host, port, num_processes, process_id, source="slurm")


def resolve(coordinator: str | None, num_processes, process_id, *, port: int | None = None,
            bind: str | None = None, timeout: float = DEFAULT_TIMEOUT,
            environ=None) -> Launch:
    """The launch from options (--coordinator, --num-processes, --process-id),
    else from SLURM's environment; errors name the option or variable."""
    environ = os.environ if environ is None else environ
    if not (isinstance(timeout, (int, float)) and math.isfinite(timeout) and timeout > 0):
        raise LaunchOptionError(f"--timeout: expected a positive number of seconds, got {timeout!r}")
    given = {"--coordinator": coordinator, "--num-processes": num_processes,
             "--process-id": process_id}
    if all(v is None for v in given.values()):
        launch = from_slurm(environ, port)
        if launch is None:
            raise LaunchOptionError(
                "--coordinator: expected --coordinator HOST:PORT, --num-processes N and "
                "--process-id P (or SLURM_PROCID, SLURM_NTASKS and SLURM_NODELIST from srun)")
        return dataclasses.replace(launch, bind=bind, timeout=float(timeout))
    missing = [name for name, v in given.items() if v is None]
    if missing:
        raise LaunchOptionError(f"{missing[0]}: missing (--coordinator, --num-processes and "
                                "--process-id go together)")
    host, coordinator_port = parse_address(coordinator)
    if port is not None:
        raise LaunchOptionError("--port: only with SLURM (--coordinator gives the port)")
    n = _integer(num_processes, "--num-processes", 1)
    p = _integer(process_id, "--process-id", 0)
    if p >= n:
        raise LaunchOptionError(f"--process-id: expected 0 <= P < --num-processes ({n}), got {p}")
    return Launch(host, coordinator_port, n, p, bind=bind, timeout=float(timeout))


def _hello(launch: Launch, sweep_hash: str) -> bytes:
    return f"{PROTOCOL} {launch.num_processes} {launch.process_id} {sweep_hash}\n".encode()


def _read_line(conn: socket.socket, deadline: float) -> str:
    data = b""
    while not data.endswith(b"\n") and len(data) < 1024:
        conn.settimeout(max(deadline - time.monotonic(), 0.01))
        chunk = conn.recv(1024)
        if not chunk:
            break
        data += chunk
    return data.decode(errors="replace").strip()


def _listen(launch: Launch) -> socket.socket:
    family = socket.AF_INET6 if ":" in launch.bind_host else socket.AF_INET
    try:
        server = socket.create_server((launch.bind_host, launch.port), family=family,
                                      dualstack_ipv6=family == socket.AF_INET6
                                      and socket.has_dualstack_ipv6()
                                      and launch.bind_host == "::")
    except OSError as e:
        hint = ("; is another launch using the port?" if e.errno == errno.EADDRINUSE else
                "; --bind must be an address of this host" if e.errno == errno.EADDRNOTAVAIL
                else "")
        raise LaunchError(f"{launch.describe()}: cannot listen on {launch.bind_host} port "
                          f"{launch.port} for the coordinator ({e.strerror or e}){hint}") from None
    return server


def _alive(conn: socket.socket) -> bool:
    """Whether the peer behind `conn` is still there (it has not closed it)."""
    try:
        readable, _, _ = select.select([conn], [], [], 0)
        return not readable or conn.recv(1, socket.MSG_PEEK) != b""
    except OSError:
        return False


def _send(conn: socket.socket, line: str) -> None:
    with contextlib.suppress(OSError):
        conn.sendall(f"{line}\n".encode())


def _gather(launch: Launch, sweep_hash: str) -> None:
    """Process 0's side of the rendezvous. A peer that joined and then went
    away is forgotten (it may join again); a mismatch stops every process that
    has joined, with the reason."""
    deadline = time.monotonic() + launch.timeout
    joined: dict[int, socket.socket] = {}
    expected = set(range(1, launch.num_processes))
    server = _listen(launch)
    try:
        while True:
            for p in [p for p, conn in joined.items() if not _alive(conn)]:
                joined.pop(p).close()
            if set(joined) == expected:
                break
            left = deadline - time.monotonic()
            if left <= 0:
                missing = sorted(expected - set(joined))
                problem = (f"{len(joined) + 1} of {launch.num_processes} processes joined at "
                           f"{launch.coordinator} within {launch.timeout:g} s; missing process "
                           f"ids: {', '.join(map(str, missing))}")
                for conn in joined.values():
                    _send(conn, f"error: {problem}")
                raise LaunchError(f"{launch.describe()}: {problem} (were they started, with "
                                  f"--coordinator {launch.coordinator}?)")
            server.settimeout(min(left, 1.0))
            try:
                conn, _ = server.accept()
            except socket.timeout:
                continue
            try:
                words = _read_line(conn, min(deadline, time.monotonic() + 10)).split()
            except OSError:
                conn.close()
                continue
            problem = _check_hello(words, launch, sweep_hash, joined)
            if problem is None:
                joined[int(words[3])] = conn
                continue
            _send(conn, f"error: {problem}")
            conn.close()
            if problem.startswith("not a jaxgrasp launch"):
                continue
            for other in joined.values():
                _send(other, f"error: {problem}")
            raise LaunchError(f"{launch.describe()}: {problem}")
        for conn in joined.values():
            conn.sendall(b"ok\n")
    finally:
        for conn in joined.values():
            conn.close()
        server.close()


def _check_hello(words, launch: Launch, sweep_hash: str, joined) -> str | None:
    if len(words) != 5 or " ".join(words[:2]) != PROTOCOL or not (
            words[2].isdigit() and words[3].isdigit()):
        return f"not a jaxgrasp launch (got {' '.join(words)[:80]!r})"
    n, p, theirs = int(words[2]), int(words[3]), words[4]
    if n != launch.num_processes:
        return (f"process {p} was started with --num-processes {n}, process 0 with "
                f"{launch.num_processes}")
    if not 0 < p < n:
        return f"a process joined with --process-id {p}; expected 1 to {n - 1}"
    if p in joined and _alive(joined[p]):
        return f"two processes joined with --process-id {p}"
    if theirs != sweep_hash:
        return (f"process {p} runs another sweep (options hash {theirs[:12]}) than process 0 "
                f"({sweep_hash[:12]}); every process must be given the same command")
    return None


def _join(launch: Launch, sweep_hash: str) -> None:
    """A process other than 0: connect to the coordinator (retrying), say hello, await ok."""
    deadline = time.monotonic() + launch.timeout
    while True:
        left = deadline - time.monotonic()
        if left <= 0:
            raise LaunchError(
                f"{launch.describe()}: no coordinator answered at {launch.coordinator} within "
                f"{launch.timeout:g} s (process 0 must run on {launch.host} with the same "
                "--coordinator)")
        try:
            conn = socket.create_connection((launch.host, launch.port), timeout=min(left, 2.0))
            conn.sendall(_hello(launch, sweep_hash))
            answer = _read_line(conn, deadline)
            conn.close()
        except OSError:
            time.sleep(min(0.2, max(deadline - time.monotonic(), 0)))
            continue
        if answer == "ok":
            return
        if answer.startswith("error: "):
            raise LaunchError(f"{launch.describe()}: process 0 stopped the launch: {answer[7:]}")
        if time.monotonic() >= deadline:
            raise LaunchError(
                f"{launch.describe()}: the coordinator at {launch.coordinator} took its hello, "
                f"but not every one of the {launch.num_processes} processes joined within "
                f"{launch.timeout:g} s")
        time.sleep(0.2)  # no answer (process 0 gone meanwhile, or not jaxgrasp): retry


def rendezvous(launch: Launch, sweep_hash: str = "-") -> None:
    """Wait until all N processes have come (module docstring, step 1)."""
    if launch.num_processes == 1:
        return
    (_gather if launch.process_id == 0 else _join)(launch, sweep_hash)


@dataclasses.dataclass(frozen=True)
class Started:
    """What `start` found: this process's index, the process count, its local
    devices and the devices of all processes."""

    process_index: int
    process_count: int
    local_devices: int
    devices: int

    def describe(self) -> str:
        return (f"process {self.process_index} of {self.process_count}: {self.local_devices} "
                f"local device(s), {self.devices} in all")


def start(launch: Launch, sweep_hash: str = "-") -> Started:
    """Rendezvous, jax.distributed.initialize, device discovery, and the
    coordination service released (module docstring). One process: nothing
    but the device count."""
    import jax

    if launch.num_processes > 1:
        rendezvous(launch, sweep_hash)
        seconds = max(int(math.ceil(launch.timeout)), 1)
        bind = (f"[{launch.bind_host}]:{launch.port}" if ":" in launch.bind_host
                else f"{launch.bind_host}:{launch.port}")
        jax.distributed.initialize(
            coordinator_address=launch.coordinator, num_processes=launch.num_processes,
            process_id=launch.process_id, coordinator_bind_address=bind,
            cluster_detection_method="deactivate", initialization_timeout=seconds,
            shutdown_timeout_seconds=seconds)
    started = Started(jax.process_index(), jax.process_count(), len(jax.local_devices()),
                      len(jax.devices()))
    if launch.num_processes > 1:
        jax.distributed.shutdown()
    if (started.process_index, started.process_count) != (launch.process_id,
                                                          launch.num_processes):
        raise LaunchError(f"{launch.describe()}: JAX reports process {started.process_index} "
                          f"of {started.process_count}")
    return started
