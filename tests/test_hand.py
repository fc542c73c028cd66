"""MJCF hands through MJX against MuJoCo's C engine (mj_kinematics, mj_jac) in float64."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from jaxgrasp.robot import hand as hand_lib
from jaxgrasp.robot import ik

KINEMATICS_TOL = 1e-9  # MJX vs MuJoCo C, float64


@pytest.fixture(scope="module", params=["kanazawa_standin", "shadow"])
def hand(request):
    return hand_lib.load_hand(request.param)


def random_postures(hand, n, seed=0):
    rng = np.random.default_rng(seed)
    lo, hi = np.asarray(hand.q_lower), np.asarray(hand.q_upper)
    return rng.uniform(np.maximum(lo, -np.pi), np.minimum(hi, np.pi), size=(n, hand.num_joints))


def c_kinematics(hand, q):
    data = mujoco.MjData(hand.mj)
    data.qpos[:] = q
    mujoco.mj_kinematics(hand.mj, data)
    mujoco.mj_comPos(hand.mj, data)
    return data


def c_point(hand, data, i, local):
    b = hand.tip_body[i]
    return data.xpos[b] + data.xmat[b].reshape(3, 3) @ local


def c_jacobians(hand, q, local_points):
    data = c_kinematics(hand, q)
    jacp = np.zeros((hand.num_fingers, 3, hand.num_joints))
    jacr = np.zeros_like(jacp)
    for i, b in enumerate(hand.tip_body):
        mujoco.mj_jac(hand.mj, data, jacp[i], jacr[i], c_point(hand, data, i, local_points[i]), b)
    return jacp, jacr


def test_tip_centers_and_bodies_match_c_engine(hand):
    qs = random_postures(hand, 6)
    centers = jax.jit(jax.vmap(lambda q: hand_lib.tip_centers(hand, q)))(qs)
    data_mjx = jax.jit(jax.vmap(lambda q: hand_lib.kinematics(hand, q)))(qs)
    for q, mine, xpos, xmat in zip(qs, centers, data_mjx.xpos, data_mjx.xmat):
        data = c_kinematics(hand, q)
        expected = np.stack([c_point(hand, data, i, np.asarray(hand.tip_center[i]))
                             for i in range(hand.num_fingers)])
        np.testing.assert_allclose(mine, expected, atol=KINEMATICS_TOL, rtol=0)
        np.testing.assert_allclose(xpos, data.xpos, atol=KINEMATICS_TOL, rtol=0)
        np.testing.assert_allclose(xmat.reshape(-1, 9), data.xmat, atol=KINEMATICS_TOL, rtol=0)


def test_point_jacobians_match_mj_jac(hand):
    rng = np.random.default_rng(1)
    qs = random_postures(hand, 4, seed=2)
    local = rng.normal(scale=0.01, size=(hand.num_fingers, 3))
    jacp, jacr = jax.jit(jax.vmap(lambda q: hand_lib.point_jacobians(hand, q, local)))(qs)
    for q, p, r in zip(qs, jacp, jacr):
        ep, er = c_jacobians(hand, q, local)
        np.testing.assert_allclose(p, ep, atol=KINEMATICS_TOL, rtol=0)
        np.testing.assert_allclose(r, er, atol=KINEMATICS_TOL, rtol=0)


def test_jacobian_dq_matches_central_differences_of_c_engine(hand):
    q = random_postures(hand, 1, seed=3)[0]
    local = np.random.default_rng(4).normal(scale=0.01, size=(hand.num_fingers, 3))
    mine = np.asarray(jax.jit(hand_lib.point_jacobian_dq)(hand, jnp.asarray(q), local))
    np.testing.assert_allclose(mine, c_jacobian_dq(hand, q, local), atol=1e-7, rtol=0)


def c_jacobian_dq(hand, q, local, h=1e-6):
    """(nf, 3, nq, nq) central differences of the C engine's mj_jac rows in q."""
    columns = []
    for k in range(hand.num_joints):
        dq = np.zeros(hand.num_joints)
        dq[k] = h
        columns.append((c_jacobians(hand, q + dq, local)[0]
                        - c_jacobians(hand, q - dq, local)[0]) / (2 * h))
    return np.stack(columns, axis=-1)


def test_jacobian_dq_closed_form_equals_forward_mode_ad(hand):
    """The closed form of `point_jacobian_dq` against jax.jacfwd through MJX."""
    local = jnp.asarray(np.random.default_rng(5).normal(scale=0.01, size=(hand.num_fingers, 3)))
    qs = jnp.asarray(random_postures(hand, 3, seed=6))
    ad = jax.jit(jax.vmap(jax.jacfwd(lambda x: hand_lib.point_jacobians(hand, x, local)[0])))(qs)
    mine = jax.jit(jax.vmap(lambda x: hand_lib.point_jacobian_dq(hand, x, local)))(qs)
    np.testing.assert_allclose(np.asarray(mine), np.asarray(ad), atol=1e-14, rtol=0)


# Slide and hinge joints mixed, two joints in one body (their order matters), a
# joint shared by both fingers: the branches of the closed form that the hands lack.
MIXED_HAND = """<mujoco><worldbody><body name="base">
  <joint name="s0" type="slide" axis="1 0 0"/><geom size="0.01"/>
  <body name="a1" pos="0 0.05 0"><joint name="h1" type="hinge" axis="0 0 1"/>
    <joint name="s2" type="slide" axis="0 1 0.3"/><geom size="0.01"/>
    <body name="a2" pos="0.04 0.03 0"><joint name="h3" type="hinge" axis="1 0.2 0"/>
      <geom name="fingertip_a" pos="0.02 0 0.01" size="0.008"/></body></body>
  <body name="b1" pos="0 -0.05 0"><joint name="h4" type="hinge" axis="0 1 0"/>
    <geom size="0.01"/><body name="b2" pos="0.05 0 0"><joint name="s5" type="slide" axis="0 0 1"/>
      <joint name="h6" type="hinge" axis="0 0.6 0.8"/>
      <geom name="fingertip_b" pos="0.02 0.01 0" size="0.008"/></body></body>
</body></worldbody></mujoco>"""


def test_jacobian_dq_of_slide_and_hinge_joints_matches_c_engine(tmp_path):
    path = tmp_path / "mixed.xml"
    path.write_text(MIXED_HAND)
    names = ["s0", "h1", "s2", "h3", "h4", "s5", "h6"]
    hand = hand_lib.load_hand(str(path), tau_max={n: 1.0 for n in names})
    assert hand.finger_chains == ((0, 1, 2, 3), (0, 4, 5, 6))
    q = np.array([0.01, 0.4, -0.02, 0.7, -0.3, 0.015, 1.1])
    local = np.random.default_rng(7).normal(scale=0.01, size=(2, 3))
    mine = np.asarray(jax.jit(hand_lib.point_jacobian_dq)(hand, jnp.asarray(q), jnp.asarray(local)))
    ad = jax.jit(jax.jacfwd(lambda x: hand_lib.point_jacobians(hand, x, jnp.asarray(local))[0]))(
        jnp.asarray(q))
    np.testing.assert_allclose(mine, np.asarray(ad), atol=1e-14, rtol=0)
    np.testing.assert_allclose(mine, c_jacobian_dq(hand, q, local), atol=1e-8, rtol=0)
    assert np.abs(mine).max() > 0.01  # the derivatives are not trivially zero


def test_standin_limits_and_fingers():
    hand = hand_lib.load_hand("kanazawa_standin")
    assert hand.num_joints == 12 and hand.finger_names == ("thumb", "index", "middle", "ring")
    per_finger = np.asarray(hand.tau_max).reshape(4, 3)
    np.testing.assert_allclose(per_finger, np.tile([0.805, 0.232, 0.232], (4, 1)))
    # Each finger's chain holds exactly its own three joints.
    np.testing.assert_array_equal(np.asarray(hand.finger_joints), np.kron(np.eye(4), np.ones(3)))
    # Stiffness K from the position actuators' kp, as MuJoCo applies it: the
    # actuator force is -kp (q - ctrl), so d force / d q at fixed ctrl is -kp.
    data = mujoco.MjData(hand.mj)
    mujoco.mj_forward(hand.mj, data)
    force0 = data.actuator_force.copy()
    data.qpos[:] += 1e-3
    mujoco.mj_forward(hand.mj, data)
    np.testing.assert_allclose(-(data.actuator_force - force0) / 1e-3, hand.stiffness, rtol=1e-9)


def test_overrides_and_errors(tmp_path):
    hand = hand_lib.load_hand("kanazawa_standin", tau_max={"thumb_abd": 1.5},
                              stiffness={"index_flex1": 7.0})
    assert float(hand.tau_max[0]) == 1.5 and float(hand.stiffness[4]) == 7.0
    with pytest.raises(hand_lib.HandError, match="tau_max.nope"):
        hand_lib.load_hand("kanazawa_standin", tau_max={"nope": 1.0})
    with pytest.raises(hand_lib.HandError, match="neither a known hand"):
        hand_lib.load_hand(str(tmp_path / "missing.xml"))
    bare = tmp_path / "bare.xml"
    bare.write_text('<mujoco><worldbody><body><joint type="hinge"/><geom size="0.01"/>'
                    "</body></worldbody></mujoco>")
    with pytest.raises(hand_lib.HandError, match="no fingertips"):
        hand_lib.load_hand(str(bare))
    unactuated = tmp_path / "unactuated.xml"
    unactuated.write_text('<mujoco><worldbody><body><joint name="j" type="hinge"/>'
                          '<geom name="fingertip_a" size="0.01"/></body></worldbody></mujoco>')
    with pytest.raises(hand_lib.HandError, match=r"tau_max: joints \['j'\]"):
        hand_lib.load_hand(str(unactuated))
    assert float(hand_lib.load_hand(str(unactuated), tau_max={"j": 0.5}).tau_max[0]) == 0.5


def test_shadow_hand_from_installed_wheel():
    hand = hand_lib.load_hand("shadow")
    assert hand.finger_names == ("ff", "mf", "rf", "lf", "th") and hand.num_joints == 24
    # The fitted pad spheres have fingertip radii (5-12 mm) and fit the far
    # ends of the distal collision meshes (placed by the C engine).
    radius = np.asarray(hand.tip_radius)
    assert np.all((radius > 0.005) & (radius < 0.012))
    data = c_kinematics(hand, hand.q_default)
    for i, b in enumerate(hand.tip_body):
        g = next(g for g in range(hand.mj.ngeom) if hand.mj.geom_bodyid[g] == b
                 and hand.mj.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH
                 and hand.mj.geom_conaffinity[g] != 0)
        mesh = hand.mj.geom_dataid[g]
        start, count = hand.mj.mesh_vertadr[mesh], hand.mj.mesh_vertnum[mesh]
        world = data.geom_xpos[g] + hand.mj.mesh_vert[start:start + count] @ data.geom_xmat[g].reshape(3, 3).T
        axis = data.xmat[b].reshape(3, 3)[:, 2]
        along = world @ axis
        far_end = world[along > along.max() - 0.004]
        center = c_point(hand, data, i, np.asarray(hand.tip_center[i]))
        distance = np.linalg.norm(far_end - center, axis=1)
        assert np.median(distance) == pytest.approx(radius[i], rel=0.2)


def test_ik_meets_reachable_targets_and_flags_unreachable():
    hand = hand_lib.load_hand("kanazawa_standin")
    qs = random_postures(hand, 8, seed=5)
    lo, hi = np.asarray(hand.q_lower), np.asarray(hand.q_upper)
    qs = lo + (hi - lo) * (0.2 + 0.6 * (qs - lo) / (hi - lo))  # away from the limits
    targets = np.asarray(jax.jit(jax.vmap(lambda q: hand_lib.tip_centers(hand, q)))(qs))
    active = np.ones((8, hand.num_fingers), bool)
    active[::2, 3] = False  # ring finger free in half the cases
    start = np.tile(np.clip(hand.q_default, lo, hi) + 0.3 * (hi - lo) / 2, (8, 1))
    # A ninth case: the thumb's target 1 m away is reported unreachable.
    far = targets[:1].copy()
    far[0, 0, 0] += 1.0
    result = jax.jit(jax.vmap(lambda t, a, q0: ik.solve_ik(hand, t, a, q0, iterations=80)))(
        np.concatenate([targets, far]), np.concatenate([active, active[:1]]),
        np.concatenate([start, start[:1]]))
    tips = jax.jit(jax.vmap(lambda q: hand_lib.tip_centers(hand, q)))(result.q[:8])
    err = np.linalg.norm(np.asarray(tips) - targets, axis=-1) * active
    assert np.all(np.asarray(result.converged[:8])), np.asarray(result.error)
    assert err.max() <= 1e-6
    # Inactive fingers' joints stay where they started.
    np.testing.assert_array_equal(np.asarray(result.q)[:8:2, 9:], start[::2, 9:])
    assert not bool(result.converged[8]) and float(result.error[8, 0]) > 0.5
