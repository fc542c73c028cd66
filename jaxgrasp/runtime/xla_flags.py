"""XLA flags that jaxgrasp needs for correct numbers, set before JAX starts a backend.

XLA reads the environment variable XLA_FLAGS once, when JAX creates its first
client, and aborts the process on a flag it does not know. So each flag here is
added only where the user has not set it, and only if the installed jaxlib
knows it (its name appears in jaxlib's libraries). `apply` runs when
`jaxgrasp` is imported; if JAX had already started a backend then, the flags
cannot take effect and `apply` warns.

The flags (seen with jax/jaxlib 0.10.2 on x86-64 Linux):

- `--xla_cpu_experimental_ynn_fusion_type=` (no fusion types): XLA:CPU fuses
  batched dots and reductions into YNNPACK kernels ("__ynn_fusion"). One such
  fusion, a reduce_max over the product of a batched matrix with a broadcast
  constant (the REWS vertices tiled over a batch, e.g. `contacts.grasp_problem`
  inside `jax.jit` for 64 or more grasps), returned wrong values: b of LP (29),
  b = -max_l alpha . w_ext,l of (7) collapsed over the vertices, came out 0
  for every row, so every rho* was 0. Unjitted, or for 16 grasps, or with this
  flag, b is right (tests/test_xla_flags.py). An empty list turns every YNN
  fusion type off; XLA's own fused loops do the work instead.
- `--xla_cpu_enable_concurrency_optimized_scheduler=false`: XLA:CPU's
  concurrency-optimised scheduler was seen to deadlock (all threads idle, the
  result never ready) on batched while-loops whose operands exceed about 1 MB,
  e.g. 16 soft-finger LPs of 3525 x 15, on a 2-core machine.
"""

from __future__ import annotations

import mmap
import os
import pathlib
import warnings

FLAGS = ("--xla_cpu_experimental_ynn_fusion_type=",
         "--xla_cpu_enable_concurrency_optimized_scheduler=false")


def flag_name(flag: str) -> str:
    """'--name=value' -> 'name'."""
    return flag.lstrip("-").split("=", 1)[0]


def _jaxlib_libraries() -> list[pathlib.Path]:
    try:
        import jaxlib
    except ImportError:
        return []
    return sorted(pathlib.Path(jaxlib.__file__).parent.glob("*.so"))


def jaxlib_knows(name: str, libraries=None) -> bool:
    """Whether the name of an XLA flag appears in jaxlib's shared libraries
    (XLA aborts on a flag it does not know, so only known flags are set)."""
    needle = name.encode()
    for path in _jaxlib_libraries() if libraries is None else libraries:
        with open(path, "rb") as f:
            if os.fstat(f.fileno()).st_size == 0:
                continue
            with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as data:
                if data.find(needle) >= 0:
                    return True
    return False


def merged(current: str, flags=FLAGS, knows=jaxlib_knows) -> str:
    """XLA_FLAGS with each of `flags` appended unless `current` already names
    that flag (the user's setting wins) or jaxlib does not know it."""
    present = {flag_name(f) for f in current.split()}
    added = [f for f in flags if flag_name(f) not in present and knows(flag_name(f))]
    return " ".join([current.strip()] + added).strip()


def _backend_started() -> bool:
    try:
        from jax._src import xla_bridge
        return bool(xla_bridge.backends_are_initialized())
    except Exception:  # noqa: BLE001 - a private API; assume not started
        return False


def apply(environ=None) -> str:
    """Set XLA_FLAGS in `environ` (default os.environ); returns the new value.
    Warns when JAX has already started a backend (the flags then do nothing)."""
    environ = os.environ if environ is None else environ
    current = environ.get("XLA_FLAGS", "")
    value = merged(current)
    if value != current:
        environ["XLA_FLAGS"] = value
        if _backend_started():
            warnings.warn(
                "jaxgrasp was imported after JAX had started a backend, so the XLA flags it "
                f"needs ({value}) are not in effect; on the CPU some batched LPs built under "
                "jax.jit can come out wrong (see jaxgrasp/runtime/xla_flags.py). Import jaxgrasp "
                "before running JAX code, or set XLA_FLAGS yourself.", RuntimeWarning,
                stacklevel=3)
    return value
