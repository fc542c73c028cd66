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

Multi-host: with `process_index` / `process_count` (default
jax.process_index() / jax.process_count() after jax.distributed.initialize),
process p runs the chunks with index % count == p on a shared folder; the
process that sees the last chunk done assembles the results. The per-chunk
records (not the manifest's `done` table, which each process rewrites from
them) are the truth, so concurrent processes never lose each other's work.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import time
from pathlib import Path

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
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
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
    """A run's state: `complete` when every chunk is done; then `rows` holds every
    item's row in item order and `path` the results file. `seconds`: the work
    time of each chunk (as recorded when it ran, over any number of sessions)."""

    out_dir: Path
    num_chunks: int
    done: int
    computed_now: int
    seconds: list
    rows: list | None
    path: Path | None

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
        process_index: int | None = None, process_count: int | None = None) -> Run:
    """Run `work` over `items` in chunks, resumably (see the module docstring)."""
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
            _refresh_manifest(out_dir, manifest, records)
            computed += 1
            bar.update(len(rows))
    # Other processes may have finished chunks meanwhile.
    records = {i: r for i in range(len(chunks)) if (r := _done(out_dir, i)) is not None}
    seconds = [records[i]["seconds"] if i in records else None for i in range(len(chunks))]
    if len(records) < len(chunks):
        return Run(out_dir, len(chunks), len(records), computed, seconds, None, None)
    _refresh_manifest(out_dir, manifest, records)
    text = "".join(chunk_path(out_dir, i).read_text() for i in range(len(chunks)))
    results = out_dir / results_name
    atomic_write(results, text)
    rows = [json.loads(line) for line in text.splitlines()]
    return Run(out_dir, len(chunks), len(chunks), computed, seconds, rows, results)
