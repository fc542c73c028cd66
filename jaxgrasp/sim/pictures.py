"""Pictures of a simulated trial: the grasp after closing and the first failing
moment, rendered by MuJoCo's offscreen renderer where the machine has OpenGL
(set MUJOCO_GL, e.g. "egl", before mujoco is imported), drawn by matplotlib
otherwise, beside the object's height against the lift's set point.

`trial_figure` replays the trial in MuJoCo C (`simulate.replay_c`), so the
moments shown are those of the C engine's run of the same inputs.
"""

from __future__ import annotations

import functools
import os
import subprocess
import sys

import numpy as np

from jaxgrasp.sim import simulate

SIZE = (240, 320)  # (height, width) of a rendered frame [px]


_PROBE = ("import mujoco; m = mujoco.MjModel.from_xml_string('<mujoco><worldbody><geom "
          "size=\\'0.1\\'/></worldbody></mujoco>'); r = mujoco.Renderer(m, 8, 8); "
          "d = mujoco.MjData(m); mujoco.mj_forward(m, d); r.update_scene(d); r.render()")


@functools.cache
def renderer_available() -> bool:
    """Whether MuJoCo's offscreen renderer works in this process: its OpenGL
    backend (chosen from MUJOCO_GL when mujoco was imported) needs no display,
    or has one, and a probe render with it succeeds in a child process (a
    backend without a context aborts the process rather than raising)."""
    import mujoco.gl_context

    backend = mujoco.gl_context.GLContext.__module__.rsplit(".", 1)[-1]
    if backend == "glfw" and not os.environ.get("DISPLAY"):
        return False
    try:
        probe = subprocess.run([sys.executable, "-c", _PROBE], capture_output=True, timeout=120,
                               env={**os.environ, "MUJOCO_GL": backend})
    except (OSError, subprocess.TimeoutExpired):
        return False
    return probe.returncode == 0


def _render(model, data, object_body: int, size=SIZE):
    """An RGB frame of the scene looking at the object, or None without OpenGL."""
    import mujoco

    if not renderer_available():
        return None
    model.vis.headlight.ambient[:] = 0.45  # the trial's copy: brighter than MuJoCo's default
    model.vis.headlight.diffuse[:] = 0.6
    renderer = mujoco.Renderer(model, *size)
    try:
        camera = mujoco.MjvCamera()
        camera.lookat[:] = data.xpos[object_body]
        camera.distance, camera.azimuth, camera.elevation = 0.22, 120.0, -35.0
        renderer.update_scene(data, camera)
        return renderer.render().copy()
    finally:
        renderer.close()


def _draw(ax, scene: simulate.Scene, data, surface_points) -> None:
    """A side view (x, y; gravity along -y) of the object's surface points and
    the fingertip centres, where no frame can be rendered."""
    body = scene.object_body
    world = surface_points @ data.xmat[body].reshape(3, 3).T + data.xpos[body]
    ax.scatter(world[:, 0], world[:, 1], s=1, color="0.6")
    tips = simulate.tip_points(scene, data)
    ax.scatter(tips[:, 0], tips[:, 1], s=60, color="tab:red")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m] (up)")


def trial_figure(path, scene: simulate.Scene, inputs: simulate.TrialInputs, i: int,
                 schedule: simulate.Schedule, height: np.ndarray, surface_points,
                 group: str, title: str) -> str:
    """Write a figure of trial i (outcome `group`): the grasp at the end of the
    settle phase, the first failing moment (`simulate.first_failure`; the end
    of the trial where it succeeded, group A) and the height trace. Returns
    "mujoco" or "matplotlib", whichever drew the scene."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n, n_lift = simulate.trial_steps(schedule)
    failure = None if group == "A" else simulate.first_failure(height, schedule)
    # height[k] is the height after step k, so the failing moment is after failure + 1 steps.
    moments = [n_lift, max(failure + 1 if failure is not None else n, n_lift)]
    labels = ["grasp (lift starts)", "first failing moment" if failure is not None
              else "end of the trial"]
    fig, axes = plt.subplots(1, 3, figsize=(13, 4))
    drawn = "mujoco"
    for ax, label, (model, data) in zip(axes, labels,
                                        simulate.replay_c(scene, inputs, i, schedule, moments)):
        frame = _render(model, data, scene.object_body)
        if frame is None:
            drawn = "matplotlib"
            _draw(ax, scene, data, np.asarray(surface_points))
        else:
            ax.imshow(frame)
            ax.axis("off")
        ax.set_title(f"{label}, t = {data.time:.3f} s")
    t = schedule.timestep * np.arange(1, n + 1)
    _, lift = simulate.set_points(schedule, t - schedule.timestep, 0.0, 0.0)
    axes[2].plot(t, 1e3 * lift, color="0.5", label="lift set point")
    axes[2].plot(t, 1e3 * np.asarray(height), color="tab:blue", label="object height")
    if failure is not None:
        axes[2].axvline(t[failure], color="tab:red", ls="--",
                        label="first failing moment")
    axes[2].set_xlabel("time [s]")
    axes[2].set_ylabel("height [mm]")
    axes[2].legend(loc="upper left")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return drawn
