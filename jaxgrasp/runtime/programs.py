"""The on-disk program cache: traced programs and compiled executables kept between processes.

A first call of a jitted function pays twice: tracing and lowering it to
StableHLO (Python work: the LP builder's unrolled Jacobi sweeps take seconds),
then XLA's compilation. `enable_cache` keeps both on disk, under one folder:

- `xla/`: JAX's persistent compilation cache (the compiled executables);
- `exported/`: the traced programs of the functions wrapped by `cached`
  (`jax.export`, serialised), so that a new process neither traces nor,
  with `xla/`, compiles them again.

Where: $JAXGRASP_CACHE if set ("off", "0" or "" disables the cache), else
${XDG_CACHE_HOME:-~/.cache}/jaxgrasp. The command-line tool and the
experiment scripts call `enable_cache()` at start; a notebook calls it once
(`jaxgrasp.enable_cache()`). Several processes may share the folder:
exported programs are written to a temporary file and renamed into place;
JAX writes a compiled entry in one piece and, where a reader finds an entry
it cannot load, warns and compiles again. JAX's size-bounded mode is left
off: its eviction scans the whole folder at every write and takes a file
lock, which made a test suite of thousands of programs 1.5 times slower,
and it fails on entries that another process wrote without it.
An entry's key holds the program's name, its argument shapes and static
data, the versions of jax and jaxlib, the precision, the backend and a hash
of jaxgrasp's own sources, so that an edit or an upgrade never reads a
stale program.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import os
import pathlib
import tempfile
import warnings

import jax

ENV = "JAXGRASP_CACHE"
"""Environment variable: the cache folder, or "off" / "0" / "" for none."""

_state = {"folder": None}


def default_folder() -> pathlib.Path | None:
    """The cache folder that `enable_cache()` uses: $JAXGRASP_CACHE, or
    ${XDG_CACHE_HOME:-~/.cache}/jaxgrasp; None where the variable disables it."""
    value = os.environ.get(ENV)
    if value is not None:
        return None if value.strip().lower() in ("", "0", "off", "false", "no") else \
            pathlib.Path(value).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return pathlib.Path(base) / "jaxgrasp"


def enable_cache(folder: str | os.PathLike | None = None) -> pathlib.Path | None:
    """Keep traced programs and compiled executables on disk (module docstring).

    folder: where (default `default_folder()`). Returns the folder in use, or
    None where the cache is disabled. Call it before the first computation;
    JAX's compilation cache folder cannot change once a program was compiled
    in the process, so a second call with another folder moves only the
    exported programs.
    """
    path = pathlib.Path(folder).expanduser() if folder is not None else default_folder()
    if path is None:
        _state["folder"] = None
        return None
    try:
        (path / "exported").mkdir(parents=True, exist_ok=True)
        (path / "xla").mkdir(parents=True, exist_ok=True)
    except OSError as e:
        warnings.warn(f"jaxgrasp: no program cache ({path}: {e.strerror})", stacklevel=2)
        _state["folder"] = None
        return None
    if jax.config.jax_compilation_cache_dir is None:
        jax.config.update("jax_compilation_cache_dir", str(path / "xla"))
    # Every program, however quick to compile: a mixed batch compiles hundreds.
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)
    _state["folder"] = path
    return path


def cache_folder() -> pathlib.Path | None:
    """The folder `enable_cache` set, or None (no cache)."""
    return _state["folder"]


@functools.lru_cache(maxsize=1)
def _source_hash() -> str:
    """A hash of every source file of the package (a change is a new program)."""
    digest = hashlib.sha256()
    root = pathlib.Path(__file__).resolve().parents[1]  # the package
    for path in sorted(root.rglob("*.py")):
        digest.update(path.relative_to(root).as_posix().encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()


def _fingerprint() -> str:
    import jaxlib

    return "|".join([jax.__version__, jaxlib.__version__, str(jax.config.jax_enable_x64),
                     jax.default_backend(), _source_hash()])


def _key(name: str, args) -> str:
    leaves, tree = jax.tree_util.tree_flatten(args)
    shapes = [(getattr(a, "shape", ()), str(getattr(a, "dtype", type(a).__name__)))
              for a in leaves]
    text = "|".join([name, _fingerprint(), str(tree), str(shapes)])
    return hashlib.sha256(text.encode()).hexdigest()


def _plain_arguments(args) -> bool:
    """Whether the arguments can go through an exported program: concrete
    arrays, none sharded over several devices."""
    for leaf in jax.tree_util.tree_leaves(args):
        if isinstance(leaf, jax.core.Tracer):
            return False
        sharding = getattr(leaf, "sharding", None)
        if sharding is not None and len(sharding.device_set) > 1:
            return False
    return True


def _write_atomically(path: pathlib.Path, data: bytes) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


class CachedProgram:
    """A jitted function whose traced program is kept on disk (`cached`)."""

    def __init__(self, fn, name: str):
        self.fn, self.name = fn, name
        self.jitted = jax.jit(fn)
        self._calls = {}  # key -> jax.jit of an Exported's call
        functools.update_wrapper(self, fn)

    def __call__(self, *args):
        folder = cache_folder()
        if folder is None or not _plain_arguments(args):
            return self.jitted(*args)
        key = _key(self.name, args)
        call = self._calls.get(key)
        if call is None:
            call = self._calls[key] = jax.jit(self._exported(folder, key, args).call)
        return call(*args)

    def _exported(self, folder: pathlib.Path, key: str, args):
        path = folder / "exported" / f"{self.name}-{key[:32]}.bin"
        with contextlib.suppress(Exception):  # missing, or unreadable: export again
            return jax.export.deserialize(bytearray(path.read_bytes()))
        exported = jax.export.export(self.jitted)(*args)
        with contextlib.suppress(OSError):
            _write_atomically(path, bytes(exported.serialize()))
        return exported

    def cache_size(self) -> int:
        """Programs this process holds: exported ones and plain jitted ones."""
        return len(self._calls) + self.jitted._cache_size()

    def clear(self) -> None:
        self._calls.clear()
        self.jitted.clear_cache()


def cached(name: str):
    """Decorator: `fn` jitted, its traced program kept on disk per argument
    shape while the cache is on (`CachedProgram`); plain jit otherwise, and
    for traced or multi-device arguments."""
    def wrap(fn):
        return CachedProgram(fn, name)
    return wrap
