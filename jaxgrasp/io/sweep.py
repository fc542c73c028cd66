"""Chunked, resumable batch runs: the engine under `jaxgrasp fig6`, `candidates` and `rank`.

A run is a config (a JSON-ready dict: what determines the results) and a list
of work items cut into chunks of `chunk_size`. `run(config, items, work, out_dir,
chunk_size)`:

  * writes out_dir/manifest.json with the config, its SHA-256, the chunk
    layout and the code's fingerprint (`code_fingerprint`: the jaxgrasp
    version and its source files), and refuses an out_dir whose manifest holds
    another config or chunks computed by other code (a resumed run never mixes
    rows of two versions);
  * for each chunk not done yet, calls work(chunk_items) -> one JSON row per
    item, writes out_dir/chunks/NNNNN.jsonl atomically (temporary file, fsync,
    os.replace), then its record chunks/NNNNN.done.json (rows, seconds, SHA-256
    of the chunk file), then refreshes the manifest's `done` table;
  * a rerun after an interruption (kill -9 included) skips the chunks whose
    record exists and whose file matches it: a chunk is written whole or not
    at all, so no row is lost or duplicated, and the final results equal an
    uninterrupted run's;
  * when every chunk is done, out_dir/<results_name> is the chunks in order
    (atomically) and `run` returns a `Run` with the rows.

Several processes (`jaxgrasp launch`, docs/sweeps.md): with `process_index` /
`process_count` (default jax.process_index() / jax.process_count(), which
`jax.distributed.initialize` sets), process p runs the chunks with
index % count == p on a shared folder. The per-chunk records (not the
manifest's `done` table, which is rewritten from them) are the
truth, so concurrent processes never lose each other's work (with several
processes only the results' writer refreshes that table, once, so that a
slower process's partial view never lands after the final one). A process that
finds every chunk done when its own are finished takes the folder's results
lock (`io.lock`: exclusive create, stale-lock rule) and, holding it, writes the
results and runs `finish(run)` (the command's products); one that finds the
lock held by a live process leaves the writing to it (`Run.writer` says who
wrote). Every file is written whole by atomic rename under a name unique to
the host and process, so readers never see a part-written file.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import socket
import time
import uuid
from pathlib import Path

from jaxgrasp.io import lock as lock_lib
from jaxgrasp.io import progress as progress_lib


class SweepError(ValueError):
    """An output folder that belongs to another config, a bad chunk size, a work
    function that returned the wrong number of rows."""


def config_hash(config: dict) -> str:
    """SHA-256 of the config's canonical JSON (sorted keys)."""
    return hashlib.sha256(json.dumps(config, sort_keys=True).encode()).hexdigest()


def code_fingerprint(package_dir: Path | None = None) -> str:
    """SHA-256 of the jaxgrasp version and of every source file of the package
    (relative path and bytes, sorted by path): what, beside the config, decides
    a sweep's rows. package_dir: default the installed package."""
    from jaxgrasp import __version__
    package_dir = (Path(__file__).resolve().parents[1] if package_dir is None
                   else Path(package_dir))
    digest = hashlib.sha256(f"jaxgrasp {__version__}\n".encode())
    for path in sorted(package_dir.rglob("*.py")):
        digest.update(f"{path.relative_to(package_dir).as_posix()}\n".encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()


def atomic_write(path: Path, text: str) -> None:
    """Write `text` to `path` so that readers see the old file or the whole new one."""
    path = Path(path)
    tmp = path.with_name(f"{path.name}.{socket.gethostname()}.{os.getpid()}."
                         f"{uuid.uuid4().hex[:8]}.tmp")
    with open(tmp, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def chunk_path(out_dir: Path, index: int) -> Path:
    return Path(out_dir) / "chunks" / f"{index:05d}.jsonl"


def _record_path(out_dir: Path, index: int) -> Path:
    return Path(out_dir) / "chunks" / f"{index:05d}.done.json"


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@dataclasses.dataclass(frozen=True)
class Run:
    """A run's state: `complete` when every chunk is done. `rows` holds every
    item's row in item order and `path` the results file when this process
    wrote them; `writer` names the process (host:pid) that wrote or is writing
    them, None while chunks are missing; `finished` is what `finish` returned.
    `seconds`: the work time of each chunk (as recorded when it ran, over any
    number of sessions). `assigned`: the chunks this process is given (all of
    them for one process), `resumed` how many of those were done before it
    started."""

    out_dir: Path
    num_chunks: int
    done: int
    computed_now: int
    seconds: list
    rows: list | None
    path: Path | None
    writer: str | None = None
    finished: object = None
    assigned: int = 0
    resumed: int = 0

    @property
    def complete(self) -> bool:
        return self.done == self.num_chunks


def _done(out_dir: Path, index: int) -> dict | None:
    """The chunk's record when the chunk is complete and unaltered, else None."""
    record, path = _record_path(out_dir, index), chunk_path(out_dir, index)
    if not (record.exists() and path.exists()):
        return None
    info = json.loads(record.read_text())
    return info if info.get("sha256") == _sha256(path) else None


def _open_manifest(out_dir: Path, config: dict, layout: dict) -> dict:
    path = out_dir / "manifest.json"
    digest, code = config_hash(config), code_fingerprint()
    if path.exists():
        manifest = json.loads(path.read_text())
        if manifest.get("config_hash") != digest:
            raise SweepError(
                f"{out_dir}: holds a run of another config (hash {manifest.get('config_hash', '?')[:12]}, "
                f"this one {digest[:12]}); use a new output folder, or --restart to discard it")
        if manifest.get("code") != code:
            raise SweepError(
                f"{out_dir}: holds chunks computed by another jaxgrasp (code fingerprint "
                f"{(manifest.get('code') or 'not recorded')[:12]}, this one {code[:12]}); use a new "
                "output folder, or --restart to discard them")
        if {k: manifest.get(k) for k in layout} != layout:
            raise SweepError(f"{out_dir}: holds a run cut into other chunks "
                             f"({ {k: manifest.get(k) for k in layout} }); use a new output folder")
        return manifest
    manifest = {"config": config, "config_hash": digest, "code": code, **layout, "done": {}}
    atomic_write(path, json.dumps(manifest, indent=1) + "\n")
    return manifest


def _refresh_manifest(out_dir: Path, manifest: dict, records: dict) -> None:
    manifest = {**manifest, "done": {str(i): r for i, r in sorted(records.items())}}
    atomic_write(out_dir / "manifest.json", json.dumps(manifest, indent=1) + "\n")


def discard(out_dir, results_names=("results.jsonl",)) -> None:
    """Delete a run's state (manifest, chunks, results) from out_dir; other files stay."""
    out_dir = Path(out_dir)
    for path in list((out_dir / "chunks").glob("*")) if (out_dir / "chunks").exists() else []:
        path.unlink()
    for name in ("manifest.json", *results_names):
        if (out_dir / name).exists():
            (out_dir / name).unlink()


def run(config: dict, items: list, work, out_dir, chunk_size: int, *, quiet: bool = True,
        label: str = "items", results_name: str = "results.jsonl",
        process_index: int | None = None, process_count: int | None = None,
        finish=None) -> Run:
    """Run `work` over `items` in chunks, resumably (see the module docstring).

    finish(run): called with the complete Run by the one process that writes the
    results, while it holds the results lock (the command's products)."""
    if not isinstance(chunk_size, int) or chunk_size < 1:
        raise SweepError(f"chunk_size: expected a positive integer, got {chunk_size!r}")
    if process_index is None or process_count is None:
        import jax
        process_index, process_count = jax.process_index(), jax.process_count()
    out_dir = Path(out_dir)
    (out_dir / "chunks").mkdir(parents=True, exist_ok=True)
    chunks = [items[i:i + chunk_size] for i in range(0, len(items), chunk_size)]
    layout = {"num_items": len(items), "chunk_size": chunk_size, "num_chunks": len(chunks)}
    manifest = _open_manifest(out_dir, config, layout)
    records = {i: r for i in range(len(chunks)) if (r := _done(out_dir, i)) is not None}
    mine = [i for i in range(len(chunks)) if i % process_count == process_index]
    todo = [i for i in mine if i not in records]
    computed = 0
    mine_counts = {"assigned": len(mine), "resumed": len(mine) - len(todo)}
    with progress_lib.bar(sum(len(chunks[i]) for i in mine), label, quiet,
                          initial=sum(len(chunks[i]) for i in mine if i in records)) as bar:
        for index in todo:
            start = time.perf_counter()
            rows = work(chunks[index])
            if len(rows) != len(chunks[index]):
                raise SweepError(f"chunk {index}: work returned {len(rows)} rows for "
                                 f"{len(chunks[index])} items")
            path = chunk_path(out_dir, index)
            atomic_write(path, "".join(json.dumps(r) + "\n" for r in rows))
            records[index] = {"rows": len(rows), "seconds": time.perf_counter() - start,
                              "sha256": _sha256(path)}
            atomic_write(_record_path(out_dir, index), json.dumps(records[index]) + "\n")
            if process_count == 1:  # with peers, only the results' writer (below) writes it
                _refresh_manifest(out_dir, manifest, records)
            computed += 1
            bar.update(len(rows))
    # Other processes may have finished chunks meanwhile.
    records = {i: r for i in range(len(chunks)) if (r := _done(out_dir, i)) is not None}
    seconds = [records[i]["seconds"] if i in records else None for i in range(len(chunks))]
    if len(records) < len(chunks):
        return Run(out_dir, len(chunks), len(records), computed, seconds, None, None,
                   **mine_counts)
    with lock_lib.held(out_dir / "chunks" / "results.lock") as claim:
        if not claim.held:
            return Run(out_dir, len(chunks), len(records), computed, seconds, None, None,
                       writer=claim.describe(), **mine_counts)
        text = "".join(chunk_path(out_dir, i).read_text() for i in range(len(chunks)))
        results = out_dir / results_name
        if (process_count > 1 and computed and claim.previous is not None and results.exists()
                and results.read_text() == text):
            # A peer that finished with this process wrote them, with its products,
            # before this process looked; a rerun (nothing computed) writes them again.
            return Run(out_dir, len(chunks), len(chunks), computed, seconds, None, None,
                       writer=lock_lib.Claim(False, claim.previous).describe(), **mine_counts)
        _refresh_manifest(out_dir, manifest, records)
        atomic_write(results, text)
        for stray in (out_dir / "chunks").glob("*.tmp"):  # left by a killed process
            stray.unlink(missing_ok=True)
        rows = [json.loads(line) for line in text.splitlines()]
        run = Run(out_dir, len(chunks), len(chunks), computed, seconds, rows, results,
                  writer=claim.describe(), **mine_counts)
        if finish is not None:
            run = dataclasses.replace(run, finished=finish(run))
        return run
