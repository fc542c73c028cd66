"""The XLA flags jaxgrasp sets on import (jaxgrasp/runtime/xla_flags.py), and the
wrong LPs that XLA:CPU's YNNPACK fusion made without them."""

import os
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import random_problem
from jaxgrasp.core import program
from jaxgrasp.runtime import xla_flags
from jaxgrasp.solve import _build_one  # solve()'s compiled builder of one grasp

BATCH = 64  # the fusion went wrong at 64 grasps and more (16 were right; 32 not tried)


def _batch_with_constant_rews(seed=0):
    """BATCH grasps whose REWS is a constant broadcast over the batch inside jit,
    as `contacts.grasp_problem(..., batch=B)` makes it."""
    problems = [random_problem(seed + k, cm=(0.0, 0.0, 0.0)) for k in range(BATCH)]
    contacts = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *[p.contacts for p in problems])
    rews = np.asarray(problems[0].rews)  # load only: the zero wrench and the load
    template = problems[0]

    def lp_b(contacts):
        def tile(a):
            return jnp.broadcast_to(jnp.asarray(a), (BATCH,) + np.shape(a))
        problem = template.replace(
            contacts=contacts, rews=tile(rews), tau_max=tile(template.tau_max),
            mu_s=tile(template.mu_s), mu_m=tile(template.mu_m),
            p_max_object=tile(template.p_max_object), p_max_finger=tile(template.p_max_finger))
        return jax.vmap(program.build_program)(problem).lp.b

    def one_b(k):  # grasp k alone: no batch, nothing broadcast over one
        return _build_one(template.replace(contacts=problems[k].contacts)).lp.b

    return contacts, lp_b, one_b


def test_jitted_lp_of_a_batch_with_a_broadcast_rews_equals_each_grasps_lp():
    """b = -max_l alpha . w_ext,l ((7) collapsed over the REWS) of 64 grasps,
    built under jit from a REWS broadcast over the batch, equals b of each
    grasp built alone. Without the YNN flag XLA:CPU returned b = 0 for every
    row of the batch here (op by op, or for one grasp, b was right)."""
    contacts, lp_b, one_b = _batch_with_constant_rews()
    alone = np.stack([np.asarray(one_b(k)) for k in range(BATCH)])
    jitted = np.asarray(jax.jit(lp_b)(contacts))
    assert np.mean(alone < -1e-6) > 0.3  # the load's rows are not trivial
    np.testing.assert_allclose(jitted, alone, rtol=1e-12, atol=1e-12)


def test_flags_are_in_effect_in_this_process():
    value = os.environ.get("XLA_FLAGS", "")
    for flag in xla_flags.FLAGS:
        if xla_flags.jaxlib_knows(xla_flags.flag_name(flag)):
            assert flag in value.split()
    contacts, lp_b, _ = _batch_with_constant_rews()
    assert "__ynn_fusion" not in jax.jit(lp_b).lower(contacts).compile().as_text()


def test_merged_keeps_the_users_flags_and_adds_only_known_ones():
    def knows(name):
        return name != "xla_cpu_unknown"

    flags = ("--xla_cpu_a=1", "--xla_cpu_unknown=true", "--xla_cpu_b=")
    assert xla_flags.merged("", flags, knows) == "--xla_cpu_a=1 --xla_cpu_b="
    # The user's own value of a flag wins; their other flags are kept in order.
    assert (xla_flags.merged(" --xla_cpu_b=X --other=2 ", flags, knows)
            == "--xla_cpu_b=X --other=2 --xla_cpu_a=1")
    assert xla_flags.merged("--xla_cpu_a=0 --xla_cpu_b=", flags, knows) == (
        "--xla_cpu_a=0 --xla_cpu_b=")


def test_jaxlib_knows_reads_the_libraries(tmp_path):
    (tmp_path / "empty.so").write_bytes(b"")
    (tmp_path / "lib.so").write_bytes(b"\0\0 --xla_cpu_known_flag: help text \0")
    libraries = sorted(tmp_path.glob("*.so"))
    assert xla_flags.jaxlib_knows("xla_cpu_known_flag", libraries)
    assert not xla_flags.jaxlib_knows("xla_cpu_other_flag", libraries)
    # The installed jaxlib knows the flags that this process runs with.
    assert xla_flags.jaxlib_knows("xla_cpu_enable_concurrency_optimized_scheduler")


def test_apply_warns_when_jax_has_started_a_backend():
    jax.devices()  # started
    environ = {"XLA_FLAGS": "--user=1"}
    with pytest.warns(RuntimeWarning, match="not in effect"):
        value = xla_flags.apply(environ)
    assert environ["XLA_FLAGS"] == value and value.startswith("--user=1")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert xla_flags.apply(environ) == value  # nothing to add: no warning
