"""Progress bars (tqdm) with rate and ETA, on stderr, off when quiet or not a terminal."""

from __future__ import annotations

import shutil
import sys

from tqdm import tqdm


def enabled(quiet: bool, stream=None) -> bool:
    """A bar is shown unless `quiet` or the stream (default stderr) is not a terminal."""
    stream = sys.stderr if stream is None else stream
    return not quiet and hasattr(stream, "isatty") and stream.isatty()


def bar(total: int, label: str, quiet: bool, initial: int = 0, stream=None):
    """A tqdm bar counting `label` (e.g. "LPs", "candidates") on `stream` (default
    stderr), with rate and ETA; a context manager. Disabled bars accept
    `update` and print nothing."""
    stream = sys.stderr if stream is None else stream
    # A terminal that reports no size (0 columns) would get an empty bar.
    columns = shutil.get_terminal_size((100, 20)).columns or 100
    return tqdm(total=total, initial=initial, unit=f" {label}", desc=label, file=stream,
                disable=not enabled(quiet, stream), ncols=columns, smoothing=0.3)
