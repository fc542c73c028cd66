"""A lock file on a shared folder: which of several processes writes a sweep's results.

Processes that finish a sweep's last chunks at the same moment all see every
chunk done; exactly one of them must assemble the results and write the
products (figures, summaries, a simulated check). `held(path)` elects it:

  * a claim is a file `<path>.<g>` created with O_CREAT | O_EXCL (one creator
    wins, on a local disk and on NFS v3+ alike), holding its owner (host, pid,
    time); the current claim is the one with the highest generation g;
  * while held, a daemon thread touches the file every `refresh_every`
    seconds; on leaving the `with` block the owner deletes it;
  * **stale-lock rule**: a claim is stale when its owner is a process of this
    host that no longer runs, or when the file has not been touched for
    `stale_after` seconds (60 by default) by the shared folder's own clock (the
    modification time of a file written there now, so the hosts' clocks need
    not agree). A stale claim g is taken over by creating g + 1 exclusively:
    of several processes that find the same stale claim exactly one wins, and
    nobody deletes a claim another process has just made.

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


@dataclasses.dataclass(frozen=True)
class Claim:
    """held: this process holds the lock; owner: the holder's record (host, pid,
    time) when another process holds it, else this process's own."""

    held: bool
    owner: dict | None

    def describe(self) -> str:
        owner = self.owner or {}
        return f"{owner.get('host', '?')}:{owner.get('pid', '?')}"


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
    if owner.get("host") == socket.gethostname() and not _running_here(owner.get("pid")):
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


@contextlib.contextmanager
def held(path, *, stale_after: float = STALE_AFTER, refresh_every: float = REFRESH_EVERY):
    """Try to take the lock `path` (files path.<g> beside it); yields a Claim.

    Never waits for another holder: a live claim yields Claim(held=False, owner)."""
    path = Path(path)
    me = {"host": socket.gethostname(), "pid": os.getpid(), "token": uuid.uuid4().hex,
          "time": time.time()}
    mine = None
    for _ in range(100):  # each pass either decides or sees another process move
        generations = _generations(path)
        if not generations:
            if _create(_file(path, 0), me):
                mine = _file(path, 0)
                break
            continue
        top = _file(path, generations[-1])
        owner = _read(top)
        if owner is None:  # released meanwhile: look again
            continue
        if not is_stale(top, owner, stale_after):
            yield Claim(False, owner)
            return
        if _create(_file(path, generations[-1] + 1), me):
            mine = _file(path, generations[-1] + 1)
            for g in generations:
                with contextlib.suppress(FileNotFoundError):
                    _file(path, g).unlink()
            break
    if mine is None:
        raise RuntimeError(f"{path}: could not take or read the lock (it changed hands "
                           "100 times while this process looked)")
    stop = threading.Event()
    thread = threading.Thread(target=_refresh, args=(mine, stop, refresh_every), daemon=True)
    thread.start()
    try:
        yield Claim(True, me)
    finally:
        stop.set()
        thread.join()
        if (_read(mine) or {}).get("token") == me["token"]:
            with contextlib.suppress(FileNotFoundError):
                mine.unlink()
