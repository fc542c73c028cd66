"""Progress bars (tqdm) with rate and ETA, on stderr, off when quiet or not a terminal."""

from __future__ import annotations

import sys

from tqdm import tqdm


def enabled(quiet: bool, stream=None) -> bool:
    """A bar is shown unless `quiet` or the stream (default stderr) is not a terminal."""
    stream = sys.stderr if stream is None else stream
    return not quiet and hasattr(stream, "isatty") and stream.isatty()


def bar(total: int, label: str, quiet: bool, initial: int = 0):
    """A tqdm bar counting `label` (e.g. "LPs", "candidates"); a context manager.

    Disabled bars accept `update` and print nothing."""
    return tqdm(total=total, initial=initial, unit=f" {label}", desc=label, file=sys.stderr,
                disable=not enabled(quiet), dynamic_ncols=True, smoothing=0.3)
