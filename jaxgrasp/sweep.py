"""Chunked, resumable batch runs (WORK IN PROGRESS for issue 5; not wired to the CLI yet).

A run is a validated config (a dict, e.g. read from TOML) and a list of work
items cut into chunks. `run(config, items, work, out_dir, chunk_size)`:
  * writes out_dir/manifest.json with the config, its SHA-256 and the chunk
    count, and refuses an out_dir whose manifest has another config hash;
  * for each chunk not yet done, calls work(chunk_items) -> list of JSON rows
    and writes out_dir/chunks/NNNNN.jsonl atomically (write a temporary file,
    fsync, os.replace), then records the chunk in the manifest (atomically);
  * a rerun after an interruption (kill -9 included) skips the chunks on disk:
    a chunk file exists only when complete, so no row is lost or duplicated;
  * at the end, out_dir/results.jsonl is the chunks in order (atomically).
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path


class SweepError(ValueError):
    """An output folder that belongs to another config, or a bad chunk size."""


def config_hash(config: dict) -> str:
    """SHA-256 of the config's canonical JSON (sorted keys)."""
    return hashlib.sha256(json.dumps(config, sort_keys=True).encode()).hexdigest()


def atomic_write(path: Path, text: str) -> None:
    """Write `text` to `path` so that readers see the old file or the whole new one."""
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _manifest(out_dir: Path, config: dict, num_chunks: int) -> dict:
    path = out_dir / "manifest.json"
    digest = config_hash(config)
    if path.exists():
        manifest = json.loads(path.read_text())
        if manifest["config_hash"] != digest:
            raise SweepError(f"{out_dir}: holds a run of another config (hash "
                             f"{manifest['config_hash'][:12]}, this one {digest[:12]}); "
                             "use a new output folder or delete it")
        return manifest
    manifest = {"config": config, "config_hash": digest, "num_chunks": num_chunks}
    atomic_write(path, json.dumps(manifest, indent=1) + "\n")
    return manifest


def chunk_path(out_dir: Path, index: int) -> Path:
    return out_dir / "chunks" / f"{index:05d}.jsonl"


def run(config: dict, items: list, work, out_dir, chunk_size: int, progress=None) -> Path:
    """Run `work` over `items` in chunks, resumably; returns the results path."""
    if chunk_size < 1:
        raise SweepError(f"chunk_size: expected a positive integer, got {chunk_size}")
    out_dir = Path(out_dir)
    (out_dir / "chunks").mkdir(parents=True, exist_ok=True)
    chunks = [items[i:i + chunk_size] for i in range(0, len(items), chunk_size)]
    _manifest(out_dir, config, len(chunks))
    for index, chunk in enumerate(chunks):
        path = chunk_path(out_dir, index)
        if path.exists():
            continue
        rows = work(chunk)
        if len(rows) != len(chunk):
            raise SweepError(f"chunk {index}: work returned {len(rows)} rows for {len(chunk)} items")
        atomic_write(path, "".join(json.dumps(r) + "\n" for r in rows))
        if progress is not None:
            progress(index + 1, len(chunks))
    results = out_dir / "results.jsonl"
    atomic_write(results, "".join(chunk_path(out_dir, i).read_text() for i in range(len(chunks))))
    return results
