"""Shared test set-up: float64 everywhere, and random grasp problems."""

import os
from pathlib import Path

# The suite compiles hundreds of programs and runs each a few times, so it
# has XLA:CPU's backend compile without LLVM's optimisations: on a 2-core
# CPU a first solve of 16 grasps compiled in 5.6 s in place of 10.4 s
# (HiGHS path), 5.1 in place of 7.8 (IPM) and 16.6 in place of 23.5 (PDHG),
# and ran at most 2x slower. The values agree with the optimised programs'
# to rounding (every tolerance of the suite holds at either level);
# JAXGRASP_TEST_XLA_OPTIMISE=1 keeps XLA's default level.
# (Merged as jaxgrasp merges its own flags: a flag the user set wins, and one
# that jaxlib does not know is left out, since XLA aborts on it; set before
# JAX starts a backend, and inherited by the suite's subprocesses.)
from jaxgrasp.runtime import xla_flags  # noqa: E402

if os.environ.get("JAXGRASP_TEST_XLA_OPTIMISE", "0") != "1":
    os.environ["XLA_FLAGS"] = xla_flags.merged(os.environ.get("XLA_FLAGS", ""),
                                               ("--xla_backend_optimization_level=0",))

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
# A persistent compilation cache shared by the suite's processes (the xdist
# workers and make test's separate accuracy runs) and by the test modules,
# which drop their in-memory executables (below): a program compiled once is
# loaded, not compiled again. JAXGRASP_TEST_JAX_CACHE="" turns it off.
_CACHE = os.environ.get("JAXGRASP_TEST_JAX_CACHE",
                        str(Path(__file__).resolve().parents[1] / ".pytest_cache" / "jax"))
# jaxgrasp's program cache (traced programs, programs.py) beside it; the
# variable makes every enable_cache() of the suite (the CLI's, the tour's, a
# subprocess's) use it, never the user's ~/.cache.
os.environ["JAXGRASP_CACHE"] = str(Path(_CACHE).parent / "jaxgrasp") if _CACHE else "off"
if _CACHE:
    jax.config.update("jax_compilation_cache_dir", _CACHE)
    from jaxgrasp.runtime import programs  # noqa: E402

    programs.enable_cache()

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from jaxgrasp.core import frames, rews  # noqa: E402
from jaxgrasp.core.types import (LP, ContactModel, Contacts, Formulation,  # noqa: E402
                                 GraspProblem, chain_indices)


def infeasible_lps():
    """(primal infeasible, unbounded) LPs, each of two variables."""
    # x1 <= -1 and -x1 <= -1 (x1 >= 1), |x2| <= 1: primal infeasible, dual feasible.
    A = jnp.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
    primal = LP(c=jnp.array([1.0, 0.0]), A=A, b=jnp.array([-1.0, -1.0, 1.0, 1.0]))
    # min -x1 - x2 s.t. x2 <= 1, -x1 <= 0: x1 unbounded above, so the objective is.
    dual = LP(c=jnp.array([-1.0, -1.0]), A=jnp.array([[0.0, 1.0], [-1.0, 0.0]]),
              b=jnp.array([1.0, 0.0]))
    return primal, dual


def random_problem(seed, model="fpc", num_contacts=3, formulation="uncertain", p_max=0.002,
                   load=1.0, cm=(0.004, 0.0, 0.004), radius=0.04, joints_per_finger=3,
                   nmu_friction="equivalent", flat=False):
    """Contacts spread around a sphere's equator with random finger Jacobians.

    The Jacobians are random (not from a kinematic chain): the LP's algebra
    does not need kinematic consistency, and random data exercise every term.
    """
    rng = np.random.default_rng(seed)
    model = ContactModel(model)
    base = np.linspace(0.0, 2 * np.pi, num_contacts, endpoint=False)
    azimuth = base + rng.uniform(-0.25, 0.25, num_contacts)
    elevation = rng.uniform(-0.3, 0.3, num_contacts)
    outward = np.stack([np.cos(azimuth) * np.cos(elevation), np.sin(elevation),
                        np.sin(azimuth) * np.cos(elevation)], axis=1)
    position = radius * outward
    normal = -outward
    tangent = np.stack([np.asarray(frames.default_tangent(jnp.asarray(n))) for n in normal])
    nq = joints_per_finger * num_contacts
    r = model.wrench_dim
    jacobian = np.zeros((num_contacts, r, nq))
    jacobian_dq = np.zeros((num_contacts, 3, nq, nq))
    mask = np.zeros((num_contacts, nq))
    for c in range(num_contacts):
        cols = slice(joints_per_finger * c, joints_per_finger * (c + 1))
        jacobian[c, :, cols] = rng.normal(0.0, 0.04, (r, joints_per_finger))
        if model is ContactModel.SOFT:
            jacobian[c, 3, cols] = rng.normal(0.0, 1.0, joints_per_finger)
        block = rng.normal(0.0, 0.04, (3, joints_per_finger, joints_per_finger))
        jacobian_dq[c][:, cols, cols] = block
        mask[c, cols] = 1.0
    vertices = rews.unique_vertices(rews.load_vertices(load, [0.0, -1.0, 0.0], cm))
    tau = np.tile([0.805] + [0.232] * (joints_per_finger - 1), num_contacts)
    contacts = Contacts(
        position=jnp.asarray(position), normal=jnp.asarray(normal),
        tangent=jnp.asarray(tangent),
        curvature=jnp.full(num_contacts, 0.0 if flat else 1.0 / radius),
        jacobian=jnp.asarray(jacobian), jacobian_dq=jnp.asarray(jacobian_dq),
        joint_mask=jnp.asarray(mask), finger=jnp.arange(num_contacts),
        chain=jnp.asarray(chain_indices(mask)))
    return GraspProblem(
        contacts=contacts, rews=jnp.asarray(vertices), tau_max=jnp.asarray(tau),
        mu_s=jnp.asarray(0.5), mu_m=jnp.asarray(0.02 if model is ContactModel.SOFT else 0.0),
        p_max_object=jnp.asarray(p_max), p_max_finger=jnp.asarray(p_max), model=model,
        formulation=Formulation(formulation), nmu_friction=nmu_friction, facets=8)


@pytest.fixture
def make_problem():
    return random_problem


def random_grasp_batch(model, num_contacts, count, seed):
    """`count` random grasps of one shape, stacked: random P_max (scaled by
    the radius: 0-12 mm at 40 mm), loads (0.2-4 N), CM boxes (0-30 mm), friction (0.12-0.9),
    curvature radius (25-80 mm): a mix of graspable, over-limit and
    friction-infeasible grasps."""
    problems = []
    for i in range(count):
        r = np.random.default_rng(seed + i)
        radius = r.uniform(0.025, 0.08)
        p = random_problem(seed + i, model=model, num_contacts=num_contacts,
                           p_max=r.uniform(0.0, 0.012) * radius / 0.04, load=r.uniform(0.2, 4.0),
                           cm=(r.uniform(0, 0.03), 0.0, r.uniform(0, 0.03)), radius=radius)
        problems.append(p.replace(mu_s=jnp.asarray(r.uniform(0.12, 0.9))))
    return jax.tree_util.tree_map(lambda *x: jnp.stack(x), *problems)


@pytest.fixture(autouse=True, scope="module")
def _free_compiled_programs():
    """Drop JAX's compiled executables after each test module: a whole-suite run
    compiles hundreds of programs, and XLA:CPU's compiler was seen to abort late
    in such a process."""
    yield
    jax.clear_caches()


# make test runs the suite on every core (pytest-xdist, --dist loadfile): a
# test module is one unit of work (its module fixtures are computed once).
# The long modules start first, longest first (measured in a fresh clone), so
# that short ones fill the cores at the end; the two PDHG accuracy runs start
# at once, each solving the HiGHS references of its end of the 500-LP set
# for both (solver_accuracy.reference). (A schedule, never a dependency: each
# module also runs alone.)
LONGEST_FIRST = (
    "test_solver_accuracy_pdhg_float64.py", "test_solver_accuracy_pdhg_float32.py",
    "test_gradients.py", "test_search.py", "test_hand.py", "test_devices.py", "test_launch.py",
    "test_contacts.py", "test_lp_solvers.py", "test_program.py", "test_rank.py", "test_cli.py",
    "test_dense.py", "test_family.py", "test_solver_accuracy.py", "test_hostile_input.py",
    "test_quality.py", "test_outcome.py", "test_mesh_grid.py",
    "test_fused.py", "test_tour.py", "test_simulate.py", "test_install.py", "test_sweep.py",
    "test_capacity.py",
)


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(config, items):
    order = LONGEST_FIRST + (None,)

    def rank(item):
        module = item.nodeid.partition("::")[0].rsplit("/", 1)[-1]
        return order.index(module if module in order else None)

    items.sort(key=rank)  # stable: the collection order within a rank
