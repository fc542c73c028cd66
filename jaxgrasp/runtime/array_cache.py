"""Arrays computed once and kept on disk: the pre-computation of large meshes.

`cached(kind, key, compute)` returns compute()'s dict of numpy arrays, read
from `<cache folder>/<kind>/<sha256 of key>.npz` when an earlier process wrote
it. The folder is that of the program cache (`programs.default_folder()`:
$JAXGRASP_CACHE, else ~/.cache/jaxgrasp); where the cache is off, or the
folder cannot be written, compute() runs every time. Files are written under
a temporary name and renamed, so that processes sharing the folder never read
half a file; an unreadable file is computed again and replaced.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
import zipfile
from pathlib import Path
from typing import Callable

import numpy as np

from jaxgrasp.runtime import programs


def digest(*parts) -> str:
    """SHA-256 of the parts: numpy arrays by dtype, shape and bytes, others by repr."""
    sha = hashlib.sha256()
    for part in parts:
        if isinstance(part, np.ndarray):
            sha.update(f"{part.dtype}{part.shape}".encode())
            sha.update(np.ascontiguousarray(part).tobytes())
        else:
            sha.update(repr(part).encode())
    return sha.hexdigest()


def path_for(kind: str, key: str) -> Path | None:
    """Where `cached` keeps (kind, key); None where the cache is off."""
    folder = programs.default_folder()
    return None if folder is None else folder / kind / f"{key}.npz"


def cached(kind: str, key: str, compute: Callable[[], dict]) -> dict:
    """compute() (a dict of numpy arrays), kept on disk under (kind, key)."""
    path = path_for(kind, key)
    if path is not None and path.is_file():
        try:
            with np.load(path, allow_pickle=False) as stored:
                return {name: stored[name] for name in stored.files}
        except (OSError, ValueError, zipfile.BadZipFile):
            pass  # unreadable: compute and replace it
    arrays = compute()
    if path is not None:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            handle, temporary = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
            with os.fdopen(handle, "wb") as file:
                np.savez(file, **arrays)
            os.replace(temporary, path)
        except OSError:
            pass  # a read-only or full disk costs the next process the computation
    return arrays
