"""Grasp families (family.py): a padded grasp's LP is the grasp's own LP, row
for row; its solution is the unpadded one to 1e-12; one compiled program per
family serves grasps of every formulation, n_mu option, facet, joint and
REWS-vertex count."""

import importlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxgrasp import family
from jaxgrasp.core.types import Formulation, NmuFriction
from jaxgrasp.lp import HiGHS, IPM
from jaxgrasp.solve import solve

from conftest import random_problem

solve_lib = importlib.import_module("jaxgrasp.solve")  # the module (jaxgrasp.solve is the function)
COMPILE_EVENT = "/jax/core/compile/backend_compile_duration"

# Kinds of grasps, each with its own unpadded LP shape: (model, facets,
# joints per finger, REWS vertices kept, formulation, n_mu option, stiffness).
KINDS = [
    ("fpc", 4, 3, 2, "conventional", "original", False),
    ("fpc", 8, 4, 5, "uncertain", "equivalent", True),
    ("fpc", 6, 3, 9, "uncertain", "original", False),
    ("soft", 6, 3, 9, "uncertain", "original", False),
    ("soft", 8, 4, 3, "conventional", "equivalent", True),
    ("soft", 4, 3, 6, "uncertain", "equivalent", True),
]


def kind_problem(kind, seed):
    """A random three-contact grasp of one kind (`KINDS`): random P_max, load,
    CM box and friction, so that the kinds hold graspable, over-limit and
    friction-infeasible grasps."""
    model, facets, joints, vertices, formulation, nmu, stiff = kind
    r = np.random.default_rng(seed)
    radius = r.uniform(0.025, 0.08)
    p = random_problem(seed, model=model, num_contacts=3, formulation=formulation,
                       p_max=r.uniform(0.0, 0.01) * radius / 0.04, load=r.uniform(0.2, 4.0),
                       cm=(r.uniform(0.002, 0.03), r.uniform(0.002, 0.02), r.uniform(0.002, 0.03)),
                       radius=radius, joints_per_finger=joints, nmu_friction=nmu)
    rews = np.asarray(p.rews)
    keep = np.sort(r.choice(len(rews), size=min(vertices, len(rews)), replace=False))
    nq = p.contacts.num_joints
    return p.replace(facets=facets, rews=jnp.asarray(rews[keep]),
                     mu_s=jnp.asarray(r.uniform(0.15, 0.9)),
                     stiffness=jnp.asarray(r.uniform(1.0, 3.0, nq)) if stiff else None)


@pytest.fixture(scope="module")
def kinds():
    """Four grasps of each kind, each kind's stacked into one batch."""
    return [[kind_problem(kind, 100 * k + i) for i in range(4)] for k, kind in enumerate(KINDS)]


def test_family_and_buckets():
    assert [family.joint_bucket(n) for n in (1, 12, 32, 33)] == [32, 32, 32, 64]
    assert [family.vertex_bucket(n) for n in (1, 9, 10, 17)] == [9, 9, 16, 32]
    assert [family.facet_bucket(n) for n in (3, 8, 9)] == [8, 8, 16]
    a = kind_problem(KINDS[0], 1)
    b = kind_problem(KINDS[1], 2)
    assert family.family_of(a) == family.family_of(b)  # other facets, joints, vertices, LP
    assert family.family_of(a) != family.family_of(kind_problem(KINDS[3], 3))
    padded = family.pad(a, family.family_of(a))
    assert padded.formulation is Formulation.UNCERTAIN
    assert padded.nmu_friction is NmuFriction.EQUIVALENT
    assert bool(padded.switches.conventional) and bool(padded.switches.nmu_original)
    assert int(padded.switches.facets) == 4 and padded.facets == 8
    assert padded.rews.shape == (9, 6) and padded.tau_max.shape == (32,)
    np.testing.assert_array_equal(padded.rews[2:], np.repeat(np.asarray(a.rews)[-1:], 7, 0))
    with pytest.raises(ValueError, match="already a family member"):
        family.pad(padded, family.family_of(a))
    with pytest.raises(ValueError, match="does not fit"):
        family.pad(a, family.family_of(kind_problem(KINDS[3], 3)))


def test_padded_lp_is_the_grasps_own_lp_row_for_row(kinds):
    """On each grasp's active rows (`row_mask`) the padded LP equals its own LP
    (A, b; the REWS padding by a repeated vertex leaves the min-collapse
    exact); the other rows are 0 <= max|b|; the margins are the grasp's."""
    build = solve_lib._build_batch  # the programs `solve` and `solve_many` run (shared below)
    for problems in kinds:
        fam = family.family_of(problems[0])
        own = jax.tree_util.tree_map(np.asarray, build(family.stack(problems)))
        members = [family.pad(p, fam) for p in problems]
        padded = jax.tree_util.tree_map(np.asarray, build(family.stack(
            members + [members[0]] * (family.LANES - len(members)))))
        for k, p in enumerate(problems):
            mask = family.row_mask(p, fam)
            assert mask.sum() == own.lp.A.shape[1] == own.num_rows
            A, b = padded.lp.A[k], padded.lp.b[k]
            scale = 1.0 + np.max(np.abs(own.lp.A[k]))
            np.testing.assert_allclose(A[mask], own.lp.A[k], rtol=0, atol=1e-12 * scale)
            np.testing.assert_allclose(b[mask], own.lp.b[k], rtol=1e-12, atol=1e-15)
            np.testing.assert_array_equal(A[~mask], 0.0)
            np.testing.assert_allclose(b[~mask], np.max(np.abs(own.lp.b[k])), rtol=1e-12)
            nq = p.contacts.num_joints
            for name in ("theta_max", "mu_eq", "mu_m_eq", "wrench_max", "nmu_moment"):
                np.testing.assert_allclose(getattr(padded.margins, name)[k],
                                           getattr(own.margins, name)[k], rtol=1e-12, atol=1e-15)
            np.testing.assert_allclose(padded.margins.jacobian_max[k][:, :nq],
                                       own.margins.jacobian_max[k], rtol=1e-12, atol=1e-15)
            assert padded.valid[k] == own.valid[k]
            assert padded.friction_feasible[k] == own.friction_feasible[k]


def _records(solutions):
    return [s.to_dict() for s in solutions]


def _assert_records_equal(got, want, tol):
    assert got["status"] == want["status"]
    assert got["lp"]["rows"] == want["lp"]["rows"]
    for name in ("rho", "violation"):
        if want[name] is None:
            assert got[name] is None
        else:
            assert got[name] == pytest.approx(want[name], rel=tol, abs=tol)
    for name in ("gamma", "internal_wrenches", "contact_wrenches", "joint_torques",
                 "vertex_joint_torques", "torque_ratio", "desired_posture_offset"):
        if want[name] is None:
            assert got[name] is None, name
        else:
            scale = 1.0 + np.max(np.abs(want[name]))  # relative to the array's size
            np.testing.assert_allclose(got[name], want[name], rtol=0, atol=tol * scale,
                                       err_msg=name)
    for name, values in want["margins"].items():
        np.testing.assert_allclose(got["margins"][name], values, rtol=1e-12, atol=1e-15)


def test_solve_many_equals_solve_of_each_kind(kinds):
    """Every padded result is the unpadded one, in a mixed list solved family
    by family; statuses of every kind occur. The LPs agree to rounding (the
    test above: XLA sums in another order for another shape); HiGHS's
    solutions to 1e-10 (an ill-conditioned soft LP turns rounding of the data
    into 3e-12 of rho*)."""
    problems = [p for group in kinds for p in group]
    order = np.random.default_rng(0).permutation(len(problems))
    mixed = [problems[i] for i in order]
    got = {}
    for indices, solutions in family.solve_many(mixed, HiGHS()):
        got.update(zip(indices, _records(solutions)))
    assert sorted(got) == list(range(len(mixed)))
    want = {}
    for group in kinds:
        batch = solve(family.stack(group), HiGHS())
        for k, p in enumerate(group):
            want[next(i for i, q in enumerate(mixed) if q is p)] = batch[k].to_dict()
    for i in range(len(mixed)):
        _assert_records_equal(got[i], want[i], 1e-10)
    statuses = {r["status"] for r in want.values()}
    assert {"graspable", "cannot_grasp", "friction_infeasible"} <= statuses


def test_one_program_per_family_for_any_mix(kinds):
    """A mixed list compiles one builder and one readout per family; a second
    mix of other joint, vertex and facet counts, formulations and n_mu
    options in the same families compiles nothing."""
    compiles = []
    jax.monitoring.register_event_duration_secs_listener(
        lambda event, seconds, **_: compiles.append(seconds) if event == COMPILE_EVENT else None)
    programs = (solve_lib._build_batch, solve_lib._read_batch)
    first = [kinds[k][i] for k in (0, 3) for i in range(2)]
    second = [kinds[k][i] for k in (1, 2, 4, 5) for i in range(2, 4)]
    families = {family.family_of(p) for p in first}
    assert families == {family.family_of(p) for p in second} and len(families) == 2
    for program in programs:
        program.clear()
    before = [p.cache_size() for p in programs]
    list(family.solve_many(first, HiGHS()))
    assert [p.cache_size() - b for p, b in zip(programs, before)] == [2, 2]
    count = len(compiles)
    list(family.solve_many(second, HiGHS()))
    assert [p.cache_size() - b for p, b in zip(programs, before)] == [2, 2]
    assert len(compiles) == count


def test_solve_many_with_the_ipm_and_sensitivities(kinds):
    """The IPM on padded LPs (zero rows, masked lanes) gives HiGHS's statuses
    and rho*; the sensitivities of the padded grasps are those of the grasps."""
    from jaxgrasp.sensitivity import sensitivity_at_batch

    group = kinds[1]  # FPC, uncertain, stiffness: graspable and cannot-grasp
    got = [s for _, sols in family.solve_many(group, IPM(), sensitivities=True) for s in sols]
    want = solve(family.stack(group), HiGHS())
    want_sens = sensitivity_at_batch(family.stack(group), want.lp.x, want.lp.y,
                                     jnp.asarray(want.status))
    for k, (solution, sens) in enumerate(got):
        _assert_records_equal(solution.to_dict(), want[k].to_dict(), 1e-9)
        if solution.statuses[0].label in ("graspable", "cannot_grasp"):
            for name in ("p_max_object", "mu_s", "tau_max", "position", "rews"):
                np.testing.assert_allclose(getattr(sens, name),
                                           np.asarray(getattr(want_sens, name))[k],
                                           rtol=1e-7, atol=1e-9, err_msg=name)
