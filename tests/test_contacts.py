"""Contacts from a hand posture on an object: Table II end to end from the stand-in MJCF,
poses, fingertip gaps, and batched candidates, checked against MuJoCo C and HiGHS."""

import json

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from jaxgrasp.core.types import ContactModel, Formulation, Status
from jaxgrasp.paper import table2
from jaxgrasp.planning import candidates
from jaxgrasp.robot import objects
from jaxgrasp.robot import contacts as contacts_lib
from jaxgrasp.robot import hand as hand_lib
from jaxgrasp.solve import solve


@pytest.fixture(scope="module")
def standin():
    return hand_lib.load_hand("kanazawa_standin")


@pytest.fixture(scope="module")
def cylinder():
    return objects.parse_object_spec(table2.OBJECT_SPEC)


FINGERS = (0, 1, 2)  # thumb, index, middle on C1, C2, C3


def c_engine_contact_rows(hand, q, points):
    """mj_jac rows at world points fixed in the fingertip bodies, and their
    central-difference derivative in q (points carried with the bodies)."""
    m = hand.mj
    d = mujoco.MjData(m)

    def rows(qq, local):
        d.qpos[:] = qq
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        jp, jr = np.zeros((len(FINGERS), 3, m.nv)), np.zeros((len(FINGERS), 3, m.nv))
        for c, f in enumerate(FINGERS):
            b = hand.tip_body[f]
            world = d.xpos[b] + d.xmat[b].reshape(3, 3) @ local[c]
            mujoco.mj_jac(m, d, jp[c], jr[c], world, b)
        return jp, jr

    d.qpos[:] = q
    mujoco.mj_kinematics(m, d)
    local = np.stack([d.xmat[hand.tip_body[f]].reshape(3, 3).T @ (points[c] - d.xpos[hand.tip_body[f]])
                      for c, f in enumerate(FINGERS)])
    jp, jr = rows(q, local)
    h = 1e-6
    djp = np.zeros(jp.shape + (m.nv,))
    for k in range(m.nv):
        e = np.zeros(m.nv)
        e[k] = h
        djp[..., k] = (rows(q + e, local)[0] - rows(q - e, local)[0]) / (2 * h)
    return jp, jr, djp


def test_table2_contacts_from_standin_mjcf(standin, cylinder):
    q = standin.mj.key("table2").qpos
    posture = contacts_lib.posture_contacts(standin, jnp.asarray(q), cylinder, FINGERS, "soft")
    c = posture.contacts
    expected = table2.contact_positions()
    np.testing.assert_allclose(c.position, expected, atol=1e-9)
    np.testing.assert_allclose(c.normal, -expected / table2.RADIUS, atol=1e-9)
    np.testing.assert_allclose(c.curvature, 1 / table2.RADIUS, rtol=1e-9)
    np.testing.assert_allclose(posture.signed_distance, 0.0, atol=1e-9)
    np.testing.assert_allclose(posture.tip_point, expected, atol=1e-9)
    jp, jr, djp = c_engine_contact_rows(standin, q, expected)
    np.testing.assert_allclose(c.jacobian[:, :3], jp, atol=1e-9)
    np.testing.assert_allclose(c.jacobian[:, 3], np.einsum("ca,cak->ck", np.asarray(c.normal), jr),
                               atol=1e-9)
    np.testing.assert_allclose(c.jacobian_dq, djp, atol=1e-7)
    np.testing.assert_array_equal(c.joint_mask, np.asarray(standin.finger_joints)[:3])


def test_table2_end_to_end_both_models(standin):
    """FPC proposed internal forces are hand-independent: the paper's to 0.5 %."""
    for model, formulation in table2.COLUMNS:
        solution = solve(table2.table2_problem(model, formulation, hand=standin))
        assert Status(int(solution.status)) in (Status.GRASPABLE, Status.CANNOT_GRASP)
        assert 0 < float(solution.rho) < 5
        if (model, formulation) == ("fpc", "uncertain"):
            paper = np.array(table2.PAPER[(model, formulation)]["wrenches"])
            ours = np.asarray(solution.readout.internal_wrenches)
            np.testing.assert_allclose(ours, paper, atol=5e-3 * np.abs(paper).max())


def test_table2_problem_of_the_standin_is_its_cached_program(standin):
    """Without a hand, table2_problem runs a program of the program cache
    (table2._standin_program); it equals the problem built from the hand
    directly, leaf for leaf."""
    for model, formulation in table2.COLUMNS:
        cached = table2.table2_problem(model, formulation)
        direct = table2.table2_problem(model, formulation, hand=standin)
        assert jax.tree_util.tree_structure(cached) == jax.tree_util.tree_structure(direct)
        for a, b in zip(jax.tree_util.tree_leaves(cached), jax.tree_util.tree_leaves(direct)):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-12, atol=1e-15)
    program = table2._standin_program(ContactModel.FPC, Formulation.UNCERTAIN)
    assert program.name.endswith(standin.fingerprint[:16])


def test_grasp_data_is_the_papers_rews_and_unknown_settings_are_refused(standin):
    """grasp_data gives Sec. V-A's five distinct REWS vertices (the zero wrench and
    W[0, -1, 0, +-P_CM, 0, +-P_CM]) and the scalar fields; grasp_problem names an
    unknown setting instead of building anything."""
    data = contacts_lib.grasp_data(model="fpc", load=2.0, cm_deviation=(0.01, 0.0, 0.01),
                                   mu_s=0.4, mu_m=0.2)
    expected = [[0, 0, 0, 0, 0, 0]] + [[0, -2.0, 0, 2.0 * sz * 0.01, 0, -2.0 * sx * 0.01]
                                       for sx in (1, -1) for sz in (1, -1)]
    assert sorted(map(tuple, np.round(data["rews"], 12))) == sorted(
        map(tuple, np.round(np.array(expected, float), 12)))
    assert data["mu_s"] == 0.4 and data["mu_m"] == 0.0  # mu_m: soft finger only
    assert contacts_lib.grasp_data(model="soft", mu_m=0.2)["mu_m"] == 0.2
    contacts = table2.table2_problem("fpc", "uncertain", hand=standin).contacts
    with pytest.raises(TypeError, match="unknown setting 'p_max'"):
        contacts_lib.grasp_problem(contacts, standin, p_max=0.003)


def test_contact_derivatives_in_the_posture_match_finite_differences(standin, cylinder):
    """d/dq of the contacts (the point moves on the fingertip and the surface): what
    the posture search differentiates. Central differences, float64."""
    q = np.asarray(standin.mj.key("table2").qpos) + 0.02
    d = np.random.default_rng(3).normal(size=q.size)
    d /= np.linalg.norm(d)

    def parts(x):
        touch = contacts_lib.posture_contacts(standin, x, cylinder, FINGERS, "soft")
        c = touch.contacts
        return c.position, c.normal, c.jacobian, c.jacobian_dq, touch.signed_distance

    _, tangents = jax.jvp(parts, (jnp.asarray(q),), (jnp.asarray(d),))
    h = 1e-6
    plus, minus = parts(jnp.asarray(q + h * d)), parts(jnp.asarray(q - h * d))
    for ad, p, m in zip(tangents, plus, minus):
        fd = (np.asarray(p) - np.asarray(m)) / (2 * h)
        np.testing.assert_allclose(np.asarray(ad), fd, atol=1e-7 * max(1.0, np.abs(fd).max()))


def rotation(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    quat = np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * axis])
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, quat)
    return quat, mat.reshape(3, 3)


def test_poses_moving_hand_and_object_together_change_nothing(standin, cylinder):
    q = jnp.asarray(standin.mj.key("table2").qpos)
    base = contacts_lib.posture_contacts(standin, q, cylinder, FINGERS, "soft")
    quat, _ = rotation([0.3, -1.0, 0.5], 0.7)
    pose = contacts_lib.Pose(np.array([0.1, -0.2, 0.3]), quat)
    moved = contacts_lib.posture_contacts(standin, q, cylinder, FINGERS, "soft",
                                          hand_pose=pose, object_pose=pose)
    for a, b in zip(jax.tree_util.tree_leaves(base), jax.tree_util.tree_leaves(moved)):
        np.testing.assert_allclose(a, b, atol=1e-9)


def test_object_pose_and_gaps(standin, cylinder):
    """Moving the object away by 2 mm along C1's normal opens C1's gap by 2 mm and
    moves the contact point with it; rotating it about its axis changes nothing."""
    q = jnp.asarray(standin.mj.key("table2").qpos)
    shift = contacts_lib.Pose(np.array([0.002, 0.0, 0.0]), np.array([1.0, 0, 0, 0]))
    moved = contacts_lib.posture_contacts(standin, q, cylinder, FINGERS, "fpc", object_pose=shift)
    gap = np.asarray(moved.signed_distance)
    assert gap[0] == pytest.approx(0.002, abs=1e-9)
    expected_c1 = np.array([-table2.RADIUS, 0, 0])  # object frame: same surface point
    np.testing.assert_allclose(moved.contacts.position[0], expected_c1, atol=1e-9)
    assert gap[1] < 0 and gap[2] < 0  # the far fingertips now penetrate
    quat, _ = rotation([0, 1, 0], 0.4)
    spun = contacts_lib.posture_contacts(standin, q, cylinder, FINGERS, "fpc",
                                         object_pose=contacts_lib.Pose(np.zeros(3), quat))
    np.testing.assert_allclose(spun.signed_distance, 0.0, atol=1e-9)


@pytest.fixture(scope="module")
def cylinder_candidates(standin, cylinder):
    return candidates.generate(standin, cylinder, FINGERS, 48, {"model": "fpc"}, seed=3)


def test_candidates_meet_targets_and_match_highs(standin, cylinder, cylinder_candidates):
    result = cylinder_candidates
    status = np.asarray(result.solution.status)
    reachable = result.reachable
    assert reachable.sum() >= 10, "too few reachable candidates to test"
    assert np.all(status[~reachable] == Status.UNREACHABLE)
    assert np.all(np.isnan(np.asarray(result.solution.rho)[~reachable]))
    # Reached candidates: fingertips touch the sampled points (1e-6 m), and rho*
    # equals a fresh HiGHS solve of the single problem built from the posture.
    for i in np.flatnonzero(reachable)[:4]:
        posture = contacts_lib.posture_contacts(standin, jnp.asarray(result.q[i]), cylinder,
                                                FINGERS, "fpc")
        np.testing.assert_allclose(posture.contacts.position, result.points[i], atol=1e-6)
        np.testing.assert_allclose(posture.signed_distance, 0.0, atol=1e-6)
        single = solve(contacts_lib.grasp_problem(posture.contacts, standin))
        assert int(single.status) == status[i]
        if np.isfinite(single.rho):
            assert float(result.solution.rho[i]) == pytest.approx(float(single.rho), rel=1e-6)
    records = result.records(standin)
    assert [r["status"] for r in records] == [Status(int(s)).label for s in status]
    assert all((r["rho"] is None) == (r["status"] not in ("graspable", "cannot_grasp"))
               for r in records)


def test_reachability_filter_keeps_facing_points_within_reach(standin, cylinder):
    eye = (np.eye(3), np.zeros(3))
    workspace = candidates.workspace_samples(standin, *eye)
    pts, nrm, ok = candidates.reachable_pool(standin, cylinder, FINGERS, jax.random.PRNGKey(0), 200,
                                             workspace)
    ok = np.asarray(ok)
    assert ok.any(axis=1).all()
    bases = np.asarray(candidates.finger_bases(standin, np.eye(3), np.zeros(3)))
    facing = np.einsum("cpa,cpa->cp", np.asarray(nrm), bases[:3, None] - np.asarray(pts)) > 0
    assert not np.any(ok & ~facing)
    # The thumb (at -x) keeps no points on the far (+x) half of the cylinder.
    assert not np.any(ok[0] & (np.asarray(pts)[0, :, 0] > 0.02))


@pytest.mark.parametrize("sampler", ["uniform", "categorical"])
def test_contact_sets_are_uniform_among_the_kept_points(standin, sampler):
    """Both samplers draw only kept pool points, each with the same probability
    (a chi-square check of the counts), and repeat with the key."""
    from scipy import stats

    rng = np.random.default_rng(0)
    pool = 40
    points = jnp.asarray(rng.normal(size=(3, pool, 3)) * 0.2)  # far apart: no overlaps
    normals = jnp.asarray(np.tile([0.0, 1.0, 0.0], (3, pool, 1)))
    ok = rng.uniform(size=(3, pool)) < 0.4
    key = jax.random.PRNGKey(1)
    sets = candidates.sample_contact_sets(standin, FINGERS, points, normals, jnp.asarray(ok), key,
                                          20000, sampler)
    again = candidates.sample_contact_sets(standin, FINGERS, points, normals, jnp.asarray(ok), key,
                                           20000, sampler)
    np.testing.assert_array_equal(np.asarray(sets.points), np.asarray(again.points))
    chosen = np.asarray(sets.points)[np.asarray(sets.sampled)]
    for c in range(3):
        index = np.argmin(np.linalg.norm(chosen[:, c, None] - np.asarray(points)[c][None], axis=-1),
                          axis=1)
        assert np.all(ok[c][index])  # never a point the filter dropped
        counts = np.bincount(index, minlength=pool)[ok[c]]
        assert stats.chisquare(counts).pvalue > 1e-3, (c, counts)
    with pytest.raises(ValueError, match="sampler: expected one of"):
        candidates.sample_contact_sets(standin, FINGERS, points, normals, jnp.asarray(ok), key, 4,
                                       "gumbel")


def test_nearest_points_on_the_device_equal_the_k_d_tree():
    import scipy.spatial

    rng = np.random.default_rng(2)
    points, targets = rng.normal(size=(5000, 3)), rng.normal(size=(4500, 3))
    index, distance = candidates.nearest_points(jnp.asarray(points), jnp.asarray(targets))
    reference_distance, reference_index = scipy.spatial.cKDTree(points).query(targets)
    np.testing.assert_allclose(np.asarray(distance), reference_distance, rtol=1e-12, atol=1e-14)
    assert np.mean(np.asarray(index) == reference_index) > 0.999  # ties aside


def test_candidates_command_writes_one_record_per_candidate(tmp_path, capsys, cylinder_candidates):
    from jaxgrasp.cli import main

    # In chunks of 16: the same as one in-memory call.
    assert main(["candidates", "--n", "48", "--seed", "3", "--chunk-size", "16",
                 "--out", str(tmp_path)]) == 0
    assert len(list((tmp_path / "chunks").glob("*.jsonl"))) == 3
    records = [json.loads(line) for line in (tmp_path / "candidates.jsonl").read_text().splitlines()]
    assert [r["index"] for r in records] == list(range(48))
    # Same sampling, IK and LPs as the library call with the same seed.
    expected = [Status(int(s)).label for s in np.asarray(cylinder_candidates.solution.status)]
    assert [r["status"] for r in records] == expected
    for r, rho in zip(records, np.asarray(cylinder_candidates.solution.rho)):
        assert (r["rho"] is None) == bool(np.isnan(rho))
        if r["rho"] is not None:
            assert r["rho"] == pytest.approx(float(rho), rel=1e-9)
    assert "48 candidates" in capsys.readouterr().out


def test_case_command_object_pose_opens_a_gap(capsys):
    from jaxgrasp.cli import main

    assert main(["case", "--keyframe", "table2", "--object-pose", "0.002,0,0"]) == 0
    captured = capsys.readouterr()
    assert "fingertip 'thumb' is +2.00 mm from the surface" in captured.err
    case = json.loads(captured.out)
    np.testing.assert_allclose(case["contacts"][0]["position"], [-table2.RADIUS, 0, 0], atol=1e-9)


def test_case_command_round_trip_matches_table2(tmp_path, capsys):
    from jaxgrasp.cli import main

    assert main(["case", "--keyframe", "table2", "--model", "soft"]) == 0
    path = tmp_path / "case.json"
    path.write_text(capsys.readouterr().out)
    assert main(["solve", str(path), "--json"]) == 0
    record = json.loads(capsys.readouterr().out)
    direct = solve(table2.table2_problem("soft", "uncertain"))
    assert record["rho"] == pytest.approx(float(direct.rho), rel=1e-9)
    np.testing.assert_allclose(record["internal_wrenches"], direct.readout.internal_wrenches,
                               atol=1e-9)


@pytest.mark.parametrize("argv,fragment", [
    (["--hand", "nope", "--keyframe", "table2"], "--hand: hand: 'nope' is neither"),
    (["--object", "cylinder:r=-1,h=0.02", "--keyframe", "table2"], "--object: object.r"),
    (["--fingers", "thumb,pinky", "--keyframe", "table2"], "--fingers: finger: unknown finger 'pinky'"),
    (["--q", "1,2"], "--q: expected 12 numbers, got 2"),
    (["--keyframe", "nope"],
     "--keyframe: 'kanazawa_standin' has no keyframe 'nope'; its keyframes are ['table2']"),
    (["--keyframe", "table2", "--mu-s", "-1"], "--mu-s: expected a positive number"),
    (["--keyframe", "table2", "--p-max-object", "-0.001"],
     "--p-max-object: expected a number >= 0"),
    (["--keyframe", "table2", "--p-max-finger", "inf"], "--p-max-finger: expected a number >= 0"),
    (["--keyframe", "table2", "--load", "nan"], "--load: expected a positive number"),
    (["--keyframe", "table2", "--facets", "2"], "--facets: expected an integer from 3 to 64"),
    (["--keyframe", "table2", "--facets", "65"], "--facets: expected an integer from 3 to 64"),
    (["--keyframe", "table2", "--cm-box", "nan,0,0"],
     "--cm-box: expected finite numbers, got 'nan,0,0'"),
    (["--keyframe", "table2", "--gravity", "inf,1,0"], "--gravity: expected finite numbers"),
    (["--keyframe", "table2", "--object-pose", "nan,0,0"], "--object-pose: expected finite"),
    (["--keyframe", "table2", "--object-pose", "1,2"], "--object-pose: expected x,y,z or"),
])
def test_case_command_rejects_bad_options(capsys, argv, fragment):
    from jaxgrasp.cli import main

    assert main(["case", *argv]) == 2
    captured = capsys.readouterr()
    assert fragment in captured.err and captured.out == ""


def test_case_command_takes_p_max_zero(capsys):
    """P_max = 0 (no contact uncertainty, Fig. 6's first curve) is a case: its
    rho* equals that of the Table II problem with both P_max set to 0."""
    from jaxgrasp.io.case import parse_case
    from jaxgrasp.cli import main

    assert main(["case", "--keyframe", "table2", "--p-max-object", "0",
                 "--p-max-finger", "0"]) == 0
    case = json.loads(capsys.readouterr().out)
    assert case["p_max_object"] == 0.0 and case["p_max_finger"] == 0.0
    problem = table2.table2_problem("fpc", "uncertain")
    direct = solve(problem.replace(p_max_object=jnp.asarray(0.0), p_max_finger=jnp.asarray(0.0)))
    ours = solve(parse_case(case))
    assert float(ours.rho) == pytest.approx(float(direct.rho), rel=1e-9)


def test_candidates_on_a_mesh_under_an_object_pose(standin):
    """The shipped puck mesh, turned 0.3 rad about y and lifted 2 mm: reached
    candidates touch their sampled (object-frame) points, and their problems
    solve as single HiGHS problems do."""
    puck = objects.parse_object_spec("puck")
    quat, _ = rotation([0, 1, 0], 0.3)
    pose = contacts_lib.Pose(np.array([0.0, 0.002, 0.0]), quat)
    result = candidates.generate(standin, puck, FINGERS, 32, {"model": "soft"}, seed=1,
                                 object_pose=pose)
    reached = np.flatnonzero(result.reachable)
    assert reached.size >= 5
    for i in reached[:3]:
        posture = contacts_lib.posture_contacts(standin, jnp.asarray(result.q[i]), puck, FINGERS,
                                                "soft", object_pose=pose)
        np.testing.assert_allclose(posture.contacts.position, result.points[i], atol=1e-6)
        np.testing.assert_allclose(posture.signed_distance, 0.0, atol=1e-6)
        single = solve(contacts_lib.grasp_problem(posture.contacts, standin, model="soft"))
        assert int(single.status) == int(result.solution.status[i])
