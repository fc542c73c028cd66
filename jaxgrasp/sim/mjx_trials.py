"""Simulated trials in MuJoCo MJX: one trial as a JAX function (the scene's
model an argument, the trial's object edits computed on the device by
`object_edits.trial_fields`), vmapped over a chunk of trials and compiled once
per scene, implementation, precision and chunk size.

Implementations (`Backend`):
  * "jax": MJX's JAX implementation, float64 or float32 (float32 runs the
    trial with JAX's 64-bit mode off, whatever the caller's setting);
  * "warp": MuJoCo Warp through MJX (`mjx.put_model(..., impl="warp")`, needs
    the warp-lang package), single precision by construction.

Chunks: every chunk of a run has the same size (the last one padded with
copies of its first trial), so a run compiles one program; `chunk_size`
chooses it (`default_chunk_size`: from the device's memory on a GPU, 64 on a
CPU, never more than the trials rounded up to a power of two). The persistent
compilation cache (`jaxgrasp.enable_cache`) keeps it across processes.
"""

from __future__ import annotations

import contextlib
import dataclasses
import time
import warnings

import numpy as np

from jaxgrasp.runtime.devices import local_device
from jaxgrasp.sim import object_edits

IMPLS = ("jax", "warp")
PRECISIONS = ("float32", "float64")
# Contacts and constraint rows per trial that MuJoCo Warp allocates (its buffers
# are sized across all trials of a call).
WARP_CONTACTS_PER_TRIAL = 48
WARP_ROWS_PER_TRIAL = 256
CPU_CHUNK = 64
GPU_CHUNK_MAX = 8192


@dataclasses.dataclass(frozen=True)
class Backend:
    """An MJX implementation and precision (module docstring)."""

    impl: str = "jax"
    precision: str = "float32"

    def __post_init__(self):
        if self.impl not in IMPLS:
            raise ValueError(f"impl: expected one of {IMPLS}, got {self.impl!r}")
        if self.precision not in PRECISIONS:
            raise ValueError(f"precision: expected one of {PRECISIONS}, got {self.precision!r}")
        if self.impl == "warp" and self.precision != "float32":
            raise ValueError("precision: MuJoCo Warp is single precision; expected 'float32'")

    @property
    def label(self) -> str:
        return f"mjx-{self.impl} {self.precision}"


def warp_available() -> bool:
    """Whether MuJoCo Warp can run here (warp-lang importable)."""
    import importlib.util

    return importlib.util.find_spec("warp") is not None


def _precision(backend: Backend):
    """The context the backend's programs are traced and run in."""
    import jax

    if backend.precision == "float32":
        return jax.enable_x64(False)
    return contextlib.nullcontext()


def default_chunk_size(n: int, device=None) -> int:
    """Trials per compiled call: on a GPU as many as a quarter of its memory holds
    (an estimate of 2 MB a trial, at most GPU_CHUNK_MAX), on a CPU CPU_CHUNK; never
    more than n rounded up to a power of two (a small run compiles a small program)."""
    device = local_device() if device is None else device
    if device.platform == "cpu":
        cap = CPU_CHUNK
    else:
        stats = device.memory_stats() or {}
        limit = stats.get("bytes_limit", 16 << 30) - stats.get("bytes_in_use", 0)
        cap = int(min(GPU_CHUNK_MAX, max(64, limit // 4 // (2 << 20))))
        cap = 1 << (cap.bit_length() - 1)
    return int(min(cap, 1 << max(0, int(n - 1).bit_length())))


@dataclasses.dataclass
class Runner:
    """A scene's compiled trial program for one backend and chunk size."""

    backend: Backend
    chunk_size: int
    call: object
    model: object
    data: object
    compile_s: float | None = None


def _put(scene, backend: Backend):
    from mujoco import mjx

    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*coplanar face with more than")
        return mjx.put_model(scene.model, device=local_device(), impl=backend.impl)


def _trial(scene, schedule, base, impl, mx, d0, world, q_start, q_desired, offset, weight,
           cm_offset):
    """One trial, number `world` of its call: (height per step, final object y
    axis, fingertip normal forces at the lift)."""
    import jax
    import jax.numpy as jnp
    from mujoco import mjx

    from jaxgrasp.sim import simulate

    dtype = mx.body_mass.dtype
    fields = object_edits.trial_fields(base, weight, cm_offset, jnp)
    mx = mx.replace(**{k: v.astype(dtype) for k, v in fields.items()})
    body = scene.object_body
    data = mjx.make_data(mx) if impl == "jax" else d0
    qpos = data.qpos.at[scene.joint_qpos].set(q_start.astype(data.qpos.dtype))
    qpos = qpos.at[scene.object_qpos:scene.object_qpos + 3].add(offset.astype(qpos.dtype))
    data = mjx.forward(mx, data.replace(qpos=qpos))
    # mjx.step may return wider integer fields (x64): match them for the scan carry.
    shapes = jax.eval_shape(mjx.step, mx, data)
    data = jax.tree.map(lambda x, s: x.astype(s.dtype), data, shapes)
    y0 = data.xpos[body, 1]
    n, n_lift = simulate.trial_steps(schedule)
    tip_forces = _tip_forces(scene, impl, world)

    def step(carry, k):
        d, forces = carry
        ctrl, lift = simulate.set_points(schedule, k * schedule.timestep, q_start, q_desired, jnp)
        d = mjx.step(mx, d.replace(ctrl=d.ctrl.at[scene.actuators].set(ctrl.astype(d.ctrl.dtype))
                                   .at[scene.lift_actuator].set(lift.astype(d.ctrl.dtype))))
        forces = jnp.where(k + 1 == n_lift, tip_forces(d), forces)
        return (d, forces), d.xpos[body, 1] - y0

    forces0 = jnp.zeros(len(scene.fingertip_bodies), data.qpos.dtype)
    (data, forces), height = jax.lax.scan(step, (data, forces0), jnp.arange(n))
    return height, data.xmat[body][:, 1], forces


def _tip_forces(scene, impl, world):
    """The summed contact normal force between the object and each fingertip body."""
    import jax.numpy as jnp

    tips = jnp.asarray(scene.fingertip_body_ids)
    geom_body = jnp.asarray(scene.model.geom_bodyid)

    def forces(d):
        if impl == "jax":
            contact, efc_force = d._impl.contact, d._impl.efc_force
            geom, address = contact.geom, contact.efc_address
        else:
            # MuJoCo Warp keeps the contacts of all trials of a call in one list,
            # each with its trial (world) number and its rows in that trial's
            # constraint forces.
            own = d._impl
            geom, efc_force = own.contact__geom, own.efc__force
            address = jnp.where(own.contact__worldid == world, own.contact__efc_address[:, 0], -1)
            address = jnp.where(jnp.arange(address.shape[0]) < own.nacon[0], address, -1)
        g1, g2 = geom[:, 0], geom[:, 1]
        other = jnp.where(g1 == scene.object_geom, g2, g1)
        touches = ((g1 == scene.object_geom) | (g2 == scene.object_geom)) & (address >= 0)
        normal = jnp.where(touches, efc_force[jnp.maximum(address, 0)], 0.0)
        return jnp.sum(jnp.where(geom_body[other][None, :] == tips[:, None], normal[None, :], 0.0),
                       axis=1)

    return forces


_RUNNERS: dict = {}
# Compiled runners kept (the oldest is dropped first): a notebook that builds many
# scenes does not keep every compiled trial alive.
RUNNER_CACHE_SIZE = 8


def runner(scene, schedule, backend: Backend, chunk_size: int) -> Runner:
    """The jitted, vmapped trial of a scene (cached per scene, schedule, backend
    and chunk size); compiled on its first call."""
    import functools

    import jax

    key = (id(scene), schedule, backend, chunk_size)
    if key in _RUNNERS and _RUNNERS[key][0] is scene:
        return _RUNNERS[key][1]
    while len(_RUNNERS) >= RUNNER_CACHE_SIZE:
        _RUNNERS.pop(next(iter(_RUNNERS)))
    with _precision(backend):
        mx = _put(scene, backend)
        d0 = None
        if backend.impl == "warp":
            from mujoco import mjx

            d0 = mjx.make_data(scene.model, device=local_device(), impl="warp",
                               naconmax=WARP_CONTACTS_PER_TRIAL * chunk_size,
                               njmax=WARP_ROWS_PER_TRIAL)
    base = object_edits.ObjectBase.of(scene.model, scene.object_body, scene.load)
    trial = functools.partial(_trial, scene, schedule, base, backend.impl)
    call = jax.jit(jax.vmap(trial, in_axes=(None, None, 0, 0, 0, 0, 0, 0)))
    made = Runner(backend=backend, chunk_size=chunk_size, call=call, model=mx, data=d0)
    _RUNNERS[key] = (scene, made)
    return made


def _chunk_arrays(starts, inputs, index):
    return (starts[index], inputs.q_desired[index], inputs.object_offset[index],
            inputs.weight[index], inputs.cm_offset[index])


def run(scene, inputs, schedule, starts, backend: Backend = Backend(), chunk_size: int | None = None,
        progress=None, stage=None):
    """(heights (B, T), final object y axes (B, 3), fingertip forces (B, tips)) of
    the trials `inputs` from the open start postures `starts`. progress: called
    with the trials finished after each chunk; stage: called with a line when the
    program is compiled (with its time) and at the end."""
    import jax

    n = len(inputs)
    chunk = default_chunk_size(n) if chunk_size is None else int(chunk_size)
    if chunk < 1:
        raise ValueError(f"chunk_size: expected a positive integer, got {chunk_size}")
    made = runner(scene, schedule, backend, chunk)
    parts = []
    started = time.perf_counter()
    with _precision(backend):
        for first in range(0, n, chunk):
            index = np.arange(first, min(first + chunk, n))
            padded = np.concatenate([index, np.full(chunk - index.size, index[0])])
            args = (made.model, made.data, np.arange(chunk, dtype=np.int32),
                    *_chunk_arrays(starts, inputs, padded))
            if made.compile_s is None:
                if stage:
                    stage(f"compiling the trial program ({backend.label}, {chunk} trials a call)")
                tic = time.perf_counter()
                made.call = made.call.lower(*args).compile()
                made.compile_s = time.perf_counter() - tic
                if stage:
                    stage(f"compiled in {made.compile_s:.1f} s")
                started = time.perf_counter()
            out = jax.device_get(made.call(*args))
            parts.append([np.asarray(a, float)[:index.size] for a in out])
            if progress:
                progress(index.size)
    if stage:
        elapsed = time.perf_counter() - started
        stage(f"{n} trials in {elapsed:.1f} s ({n / max(elapsed, 1e-9):.1f} trials/s, "
              f"{backend.label})")
    heights, axes, forces = (np.concatenate(p) for p in zip(*parts))
    return heights, axes, forces
