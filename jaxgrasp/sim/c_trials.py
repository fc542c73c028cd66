"""Simulated trials in MuJoCo's C engine on every core: `mujoco.rollout` steps
many trials at once on a thread pool, one model per trial (its object's weight
and CM, `simulate.trial_model`) and the controller of (30) as an open-loop
control sequence (the set points of `simulate.set_points` are known in advance).

Per trial, as the one-trial loop `simulate.simulate_c_serial` computes them:
  * the object's height at every step, from its free joint's position as the
    step's forward pass saw it (MuJoCo's data after mj_step hold the positions
    from before the step's integration);
  * its final y axis, likewise from its free joint's quaternion;
  * the fingertip normal forces at the end of the settle phase: the state
    before the lift's first step, re-evaluated with `mj_forward` under that
    step's controls (the constraint solver converges from any warm start, so
    these equal the stepped ones to the solver's tolerance);
  * divergence: the models run with MuJoCo's automatic reset disabled, so a
    diverged trial keeps its non-finite state and is reported "unstable".
"""

from __future__ import annotations

import os

import mujoco
import numpy as np

# Trials rolled out per call (bounds the state buffer: T steps x nstate floats each).
TRIALS_PER_CALL = 256
TRIALS_PER_THREAD = 32


def threads_available() -> int:
    """The cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def controls(scene, schedule, starts, q_desired) -> np.ndarray:
    """(B, T, nu) the controller's set points of every step (simulate.set_points)."""
    from jaxgrasp.sim import simulate

    n, _ = simulate.trial_steps(schedule)
    t = schedule.timestep * np.arange(n)
    out = np.zeros((len(starts), n, scene.model.nu))
    joints, lift = simulate.set_points(schedule, t[None, :, None], starts[:, None, :],
                                       np.asarray(q_desired)[:, None, :])
    out[:, :, scene.actuators] = joints
    out[:, :, scene.lift_actuator] = lift[..., 0]
    return out


def _models(scene, inputs, index, scratch):
    from jaxgrasp.sim import simulate

    out = []
    for i in index:
        m = simulate.trial_model(scene, inputs.weight[i], inputs.cm_offset[i], scratch)
        m.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_AUTORESET
        out.append(m)
    return out


def _initial_states(scene, models, inputs, index, starts, data) -> np.ndarray:
    from jaxgrasp.sim import simulate

    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    out = []
    for m, i in zip(models, index):
        mujoco.mj_resetData(m, data)
        simulate.place_trial(scene, data, starts[i], inputs.object_offset[i])
        state = np.empty(mujoco.mj_stateSize(m, spec))
        mujoco.mj_getState(m, data, state, spec)
        out.append(state)
    return np.array(out)


def run(scene, inputs, schedule, starts, threads: int | None = None, progress=None):
    """(heights (B, T), final object y axes (B, 3), fingertip forces (B, tips)) of
    the trials from the open start postures `starts`, on `threads` threads
    (default: every core this process may use). The trials go in chunks
    (`TRIALS_PER_THREAD` a thread, at most TRIALS_PER_CALL); while one chunk
    rolls out (MuJoCo's threads, without the GIL), the host builds the next
    chunk's models and reads the last one's results."""
    import concurrent.futures

    from mujoco import rollout

    from jaxgrasp.sim import simulate

    threads = threads_available() if threads is None else int(threads)
    if threads < 1:
        raise ValueError(f"threads: expected a positive integer, got {threads}")
    n, n_lift = simulate.trial_steps(schedule)
    datas = [mujoco.MjData(scene.model) for _ in range(threads)]
    # Every trial's model has the scene's sizes: one scratch MjData serves them all.
    scratch = mujoco.MjData(scene.model)
    size = min(TRIALS_PER_CALL, TRIALS_PER_THREAD * threads)
    chunks = [np.arange(first, min(first + size, len(inputs)))
              for first in range(0, len(inputs), size)]

    def prepare(index):
        models = _models(scene, inputs, index, scratch)
        initial = _initial_states(scene, models, inputs, index, starts, scratch)
        return models, initial, controls(scene, schedule, starts[index], inputs.q_desired[index])

    def roll(prepared):
        models, initial, control = prepared
        return rollout.rollout(models, datas, initial, control, nstep=n,
                               control_spec=mujoco.mjtState.mjSTATE_CTRL)[0]

    parts = []
    with concurrent.futures.ThreadPoolExecutor(max_workers=1) as pool:
        ready = prepare(chunks[0]) if chunks else None
        for k, index in enumerate(chunks):
            running, prepared = pool.submit(roll, ready), ready
            if k + 1 < len(chunks):
                ready = prepare(chunks[k + 1])
            parts.append(_results(scene, prepared, running.result(), n, n_lift, scratch))
            if progress:
                progress(index.size)
    if not parts:
        return np.zeros((0, n)), np.zeros((0, 3)), np.zeros((0, len(scene.fingertip_bodies)))
    return tuple(np.concatenate(p) for p in zip(*parts))


def _results(scene, prepared, state, n, n_lift, scratch):
    """(heights, final y axes, fingertip forces) of a rolled-out chunk."""
    models, initial, control = prepared
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    # qpos starts after the time (1 number) in the full physics state.
    y_at = 1 + scene.object_qpos + 1
    quat_at = 1 + scene.object_qpos + 3
    # The positions of a step are those its forward pass saw (before its
    # integration, as MuJoCo's data hold them after mj_step): state k - 1.
    height = np.empty((len(models), n))
    height[:, 0] = 0.0
    height[:, 1:] = state[:, :-1, y_at] - initial[:, y_at, None]
    axes, forces = [], []
    for j, m in enumerate(models):
        rotation = np.zeros(9)
        quat = state[j, -2, quat_at:quat_at + 4] if n > 1 else initial[j, quat_at:quat_at + 4]
        if np.all(np.isfinite(quat)):
            mujoco.mju_quat2Mat(rotation, quat / np.linalg.norm(quat))
        else:
            rotation[:] = np.nan
        axes.append(rotation.reshape(3, 3)[:, 1])
        before = state[j, n_lift - 2] if n_lift >= 2 else initial[j]
        forces.append(_forces_at(scene, m, before, control[j, n_lift - 1], spec, scratch))
    return height, np.array(axes), np.array(forces)


def _forces_at(scene, m, state, ctrl, spec, data) -> np.ndarray:
    """The fingertip normal forces of the step taken from `state` under `ctrl`
    (`data`: scratch of the model's sizes)."""
    from jaxgrasp.sim import simulate

    if not np.all(np.isfinite(state)):
        return np.full(len(scene.fingertip_bodies), np.nan)
    mujoco.mj_resetData(m, data)
    mujoco.mj_setState(m, data, state, spec)
    data.ctrl[:] = ctrl
    mujoco.mj_forward(m, data)
    return simulate.fingertip_forces_c(scene, m, data)
