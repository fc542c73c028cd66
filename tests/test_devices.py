"""The batch axis sharded over 4 (forced) CPU devices gives the 1-device results:
PDHG on Fig. 6 LPs, and IK + contacts of sampled candidates. The 4-device run
is a subprocess (XLA's device count is fixed when a process starts); the
1-device run is this test process, meanwhile."""

import os
import pathlib
import subprocess
import sys

import jax
import numpy as np

from jaxgrasp.lp import PDHG
from jaxgrasp.paper import fig6, table2
from jaxgrasp.planning import candidates
from jaxgrasp.robot import objects
from jaxgrasp.runtime import devices, lanes
from jaxgrasp.solve import solve


def sharded_results(expected: int) -> dict:
    """The results to compare, computed on the `expected` local devices."""
    assert len(jax.local_devices()) == expected, jax.local_devices()
    mesh = devices.batch_mesh()
    assert devices.multiple(mesh) == expected
    # 6 LPs: not a multiple of 4, so the sharded run pads.
    p = np.array([0.0, 1.0, 2.0, 3.0, 0.5, 2.5]) * 1e-3
    cm = np.array([0.0, 5.0, 10.0, 20.0, 2.0, 8.0]) * 1e-3
    lp = solve(fig6.problems("fpc", p, cm), solver=PDHG())
    hand = table2.standin_hand()
    obj = objects.parse_object_spec(table2.OBJECT_SPEC)
    plan = candidates.plan(hand, obj, (0, 1, 2), 6, seed=1)
    # Padded as `evaluate` pads (lanes.batch_size): the same compiled IK serves both.
    size = lanes.batch_size(6, devices.multiple(mesh))
    batch, _ = devices.pad_batch(tuple(np.asarray(a) for a in (plan.points, plan.normals,
                                                               plan.starts)), size)
    shared = devices.replicate((hand, obj, plan.object_pose), mesh)
    ik, _ = candidates.ik_and_contacts(shared[0], shared[1], *devices.shard(batch, mesh),
                                       shared[2], plan.fingers, "fpc", 60)
    assert len(ik.q.sharding.device_set) == expected
    result = candidates.evaluate(hand, obj, plan, {"model": "fpc"})
    return dict(rho=np.asarray(lp.rho), status=np.asarray(lp.status), x=np.asarray(lp.lp.x),
                q=result.q, cand_rho=np.asarray(result.solution.rho),
                cand_status=np.asarray(result.solution.status))


SCRIPT = """
import sys
sys.path.insert(0, sys.argv[3])
import jax
jax.config.update("jax_enable_x64", True)
import numpy as np
from test_devices import sharded_results
np.savez(sys.argv[1], **sharded_results(int(sys.argv[2])))
"""


def test_four_devices_equal_one(tmp_path):
    env = dict(os.environ)
    flags = env.get("XLA_FLAGS", "").replace("--xla_force_host_platform_device_count=4", "")
    env["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count=4".strip()
    env["JAX_PLATFORMS"] = "cpu"
    # The suite's persistent compilation cache (conftest sets it through
    # jax.config, which a subprocess does not inherit).
    if jax.config.jax_compilation_cache_dir:
        env["JAX_COMPILATION_CACHE_DIR"] = jax.config.jax_compilation_cache_dir
        env["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = str(
            jax.config.jax_persistent_cache_min_compile_time_secs)
    script = tmp_path / "run.py"
    script.write_text(SCRIPT)
    proc = subprocess.Popen([sys.executable, str(script), str(tmp_path / "4.npz"), "4",
                             str(pathlib.Path(__file__).parent)],
                            env=env, stderr=subprocess.PIPE, text=True)
    try:
        one = sharded_results(1)
    finally:
        _, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err[-3000:]
    four = np.load(tmp_path / "4.npz")
    np.testing.assert_array_equal(one["status"], four["status"])
    np.testing.assert_array_equal(one["cand_status"], four["cand_status"])
    assert np.isfinite(one["rho"]).sum() >= 4
    np.testing.assert_allclose(four["rho"], one["rho"], rtol=1e-9, equal_nan=True)
    np.testing.assert_allclose(four["x"], one["x"], rtol=1e-7, atol=1e-9, equal_nan=True)
    np.testing.assert_allclose(four["q"], one["q"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(four["cand_rho"], one["cand_rho"], rtol=1e-12, equal_nan=True)
