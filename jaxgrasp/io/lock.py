"""A lock file on a shared folder: which of several processes writes a sweep's results.

Processes that finish a sweep's last chunks at the same moment all see every
chunk done; exactly one of them must assemble the results and write the
products (figures, summaries, a simulated check). `held(path)` elects it:

  * a claim is a file `<path>.<g>` created with O_CREAT | O_EXCL (one creator
    wins, on a local disk and on NFS v3+ alike), holding its owner (host, boot
    and pid-namespace ids, pid, time); the current claim is the one with the
    highest generation g. A creator then lists the claims again and keeps its
    own only if it is still the highest (else it withdraws it and looks
    again), so a process that decided late on an old generation never holds
    beside the current holder;
  * while held, a daemon thread touches the file every `refresh_every`
    seconds; on leaving the `with` block the owner marks its claim released
    (rewritten atomically, and kept: generation numbers never repeat) and
    the next claimant takes g + 1; older claims are deleted;
  * **stale-lock rule**: a claim is stale when its owner is a process of this
    machine (same host name, boot id and pid namespace) that no longer runs,
    or when the file has not been touched for `stale_after` seconds (60 by
    default) by the shared folder's own clock (the modification time of a
    file written there now, so the hosts' clocks need not agree). A stale or
    released claim g is taken over by creating g + 1 exclusively: of several
    processes that find it so, exactly one wins.

A process that finds a live claim gets `Claim(held=False, owner=...)` and leaves
the writing to its owner. A process stopped for longer than `stale_after`
(e.g. SIGSTOP) while holding a claim can lose it; the results written are the
same either way (every file is written whole by atomic rename, from the same
chunks).
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import socket
import threading
import time
import uuid
from pathlib import Path

STALE_AFTER = 60.0
REFRESH_EVERY = 5.0
ATTEMPTS = 200
PAUSE = 0.02  # [s] between looks, after the first few


def _read_text(path: str) -> str | None:
    try:
        return Path(path).read_text().strip()
    except OSError:
        return None


def machine() -> dict:
    """What makes a pid meaningful here: the host name, the boot id and the pid
    namespace (None where the system does not say)."""
    namespace = None
    try:
        namespace = os.readlink("/proc/self/ns/pid")
    except OSError:
        pass
    return {"host": socket.gethostname(), "boot": _read_text("/proc/sys/kernel/random/boot_id"),
            "pidns": namespace}


@dataclasses.dataclass(frozen=True)
class Claim:
    """held: this process holds the lock; owner: the holder's record (host, pid,
    time) when another process holds it, else this process's own; previous:
    when held, the record of the released claim before it (None if the lock
    was new or taken from a stale claim)."""

    held: bool
    owner: dict | None
    previous: dict | None = None  # held: the released claim this one follows

    def describe(self) -> str:
        owner = self.owner or {}
        if "host" not in owner:
            return "another process (its claim is being written)"
        return f"{owner['host']}:{owner.get('pid', '?')}"


def _generations(path: Path) -> list[int]:
    found = []
    for candidate in path.parent.glob(f"{path.name}.*"):
        suffix = candidate.name[len(path.name) + 1:]
        if suffix.isdigit():
            found.append(int(suffix))
    return sorted(found)


def _file(path: Path, generation: int) -> Path:
    return path.with_name(f"{path.name}.{generation}")


def _create(path: Path, owner: dict) -> bool:
    try:
        fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
    except FileExistsError:
        return False
    with os.fdopen(fd, "w") as f:
        f.write(json.dumps(owner) + "\n")
        f.flush()
        os.fsync(f.fileno())
    return True


def _read(path: Path) -> dict | None:
    """The claim's owner, {} for a claim being written, None when it is gone."""
    try:
        text = path.read_text()
    except FileNotFoundError:
        return None
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return {}


def folder_now(folder: Path) -> float:
    """The shared folder's clock: the modification time of a file written there now."""
    probe = Path(folder) / f".clock.{socket.gethostname()}.{os.getpid()}.{uuid.uuid4().hex}"
    probe.write_bytes(b"")
    try:
        return probe.stat().st_mtime
    finally:
        probe.unlink()


def _running_here(pid) -> bool:
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return False
    except (PermissionError, TypeError, ValueError):
        return True
    return True


def is_stale(path: Path, owner: dict, stale_after: float = STALE_AFTER) -> bool:
    """The stale-lock rule (module docstring) for the claim file `path` of `owner`."""
    here = machine()
    same_machine = all(owner.get(k) == here[k] and here[k] is not None for k in ("boot", "pidns"))
    if owner.get("host") == here["host"] and same_machine and not _running_here(owner.get("pid")):
        return True
    try:
        touched = path.stat().st_mtime
    except FileNotFoundError:
        return True
    return folder_now(path.parent) - touched > stale_after


def _refresh(path: Path, stop: threading.Event, every: float) -> None:
    while not stop.wait(every):
        try:
            os.utime(path)
        except FileNotFoundError:
            return


def _take(path: Path, me: dict, stale_after: float):
    """(the claim file now held, None, the released claim it follows) or
    (None, the live owner's record, None)."""
    for attempt in range(ATTEMPTS):
        if attempt >= 3:
            time.sleep(PAUSE)
        generations, owner = _generations(path), None
        if generations:
            top = _file(path, generations[-1])
            owner = _read(top)
            if owner is None:  # deleted meanwhile: look again
                continue
            if not owner.get("released") and not is_stale(top, owner, stale_after):
                return None, owner, None
        mine = _file(path, generations[-1] + 1 if generations else 0)
        if not _create(mine, me):
            continue
        now = _generations(path)
        if not now or now[-1] != int(mine.name.rsplit(".", 1)[1]):
            mine.unlink(missing_ok=True)  # a later generation exists: this one decided late
            continue
        for g in generations:
            _file(path, g).unlink(missing_ok=True)
        return mine, None, owner if owner and owner.get("released") else None
    raise RuntimeError(f"{path}: could not take or read the lock (it changed hands "
                       f"{ATTEMPTS} times while this process looked)")


@contextlib.contextmanager
def held(path, *, stale_after: float = STALE_AFTER, refresh_every: float = REFRESH_EVERY):
    """Try to take the lock `path` (files path.<g> beside it); yields a Claim.

    Never waits for another holder: a live claim yields Claim(held=False, owner)."""
    path = Path(path)
    me = {**machine(), "pid": os.getpid(), "token": uuid.uuid4().hex, "time": time.time()}
    mine, owner, previous = _take(path, me, stale_after)
    if mine is None:
        yield Claim(False, owner)
        return
    stop = threading.Event()
    thread = threading.Thread(target=_refresh, args=(mine, stop, refresh_every), daemon=True)
    thread.start()
    try:
        yield Claim(True, me, previous)
    finally:
        stop.set()
        thread.join()
        if (_read(mine) or {}).get("token") == me["token"]:
            released = mine.with_name(f"{mine.name}.{me['token']}.tmp")
            released.write_text(json.dumps({**me, "released": time.time()}) + "\n")
            os.replace(released, mine)
