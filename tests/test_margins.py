"""The margins (9)-(28), recomputed independently in numpy."""

import jax.numpy as jnp
import numpy as np
import pytest

from jaxgrasp.core import margins as margins_lib
from jaxgrasp.core.grasp import grasp_matrix
from jaxgrasp.core.types import ContactModel


def test_normal_uncertainty_closed_form():
    p, rad = 0.003, 0.038
    theta, n_max = margins_lib.normal_uncertainty(jnp.array([1 / rad, 0.0]), p)
    assert float(theta[0]) == pytest.approx(2 * np.arcsin(p / (2 * rad)))
    # (10): the chord of angle theta on the unit circle is P / rad.
    assert float(n_max[0]) == pytest.approx(np.sqrt(2 - 2 * np.cos(float(theta[0]))))
    assert float(theta[1]) == 0.0 and float(n_max[1]) == 0.0  # flat face


@pytest.mark.parametrize("model", ["fpc", "soft"])
def test_margins_match_numpy_reference(model, make_problem):
    problem = make_problem(3, model=model, num_contacts=3, p_max=0.003)
    c = problem.contacts
    model_e = ContactModel(model)
    G = np.asarray(grasp_matrix(c.position, c.normal, model_e))
    Gp = np.linalg.pinv(G)
    m = margins_lib.compute_margins(problem, jnp.linalg.pinv(jnp.asarray(G)))
    r = model_e.wrench_dim
    p_obj, p_fin = float(problem.p_max_object), float(problem.p_max_finger)
    mu = float(problem.mu_s)
    for i in range(3):
        rad = 1.0 / float(c.curvature[i])
        theta = 2 * np.arcsin(p_obj / (2 * rad))
        mu_eq = np.tan(np.arctan(mu) - theta)
        assert float(m.mu_eq[i]) == pytest.approx(mu_eq)
        B = np.zeros((6, r))
        B[3:, :3] = np.eye(3)
        if model_e is ContactModel.SOFT:
            B[3:, 3] = np.asarray(c.normal[i])
        Xi_Gp = Gp[i * r:(i + 1) * r]
        assert float(m.wrench_max[i]) == pytest.approx(np.linalg.norm(Xi_Gp @ B, 2) * p_obj)
        J = np.asarray(c.jacobian[i, :3])
        dJ = np.asarray(c.jacobian_dq[i])
        for k in range(c.num_joints):
            expected = 0.0
            if c.joint_mask[i, k]:
                expected = np.linalg.norm(dJ[:, k, :] @ np.linalg.pinv(J), 2) * p_obj + p_fin
            assert float(m.jacobian_max[i, k]) == pytest.approx(expected, abs=1e-15)
        if model_e is ContactModel.SOFT:
            assert float(m.nmu_normal[i]) == pytest.approx(1 + mu_eq)
            assert float(m.nmu_moment[i]) == pytest.approx(abs(1 / rad - mu_eq / float(problem.mu_m)))
        else:
            assert float(m.nmu_normal[i]) == pytest.approx(np.sqrt(1 + mu_eq**2))


def test_nmu_original_option_uses_mu_s(make_problem):
    problem = make_problem(4, model="soft", nmu_friction="original")
    m = margins_lib.compute_margins(problem, jnp.eye(12, 6))
    np.testing.assert_allclose(m.nmu_normal, 1 + 0.5)
    curvature = np.asarray(problem.contacts.curvature)
    np.testing.assert_allclose(m.nmu_moment, np.abs(curvature - 0.5 / 0.02))


def test_conventional_margins_vanish(make_problem):
    problem = make_problem(5, formulation="conventional", p_max=0.003)
    m = margins_lib.compute_margins(problem, jnp.eye(9, 6))
    np.testing.assert_allclose(m.wrench_max, 0.0)
    np.testing.assert_allclose(m.jacobian_max, 0.0)
    np.testing.assert_allclose(m.mu_eq, float(problem.mu_s))


def test_chain_indices_pad_with_minus_one():
    from jaxgrasp.core.types import chain_indices
    support = np.array([[0, 1, 1, 0], [1, 0, 0, 1], [0, 0, 0, 0]], bool)
    np.testing.assert_array_equal(chain_indices(support), [[1, 2], [0, 3], [-1, -1]])
    np.testing.assert_array_equal(chain_indices(support, 3)[0], [1, 2, -1])
    with pytest.raises(ValueError, match="length"):
        chain_indices(support, 1)


@pytest.mark.parametrize("hand_name", ["kanazawa_standin", "shadow"])
def test_jacobian_margin_on_the_chain_matches_numpy_on_every_joint(hand_name):
    """(26) on each contact's chain (padded with -1 for the Shadow hand's
    shorter chains) against numpy over all nq joints, at a posture of the hand."""
    from jaxgrasp.robot import contacts as contacts_lib
    from jaxgrasp.robot import objects
    from jaxgrasp.robot.hand import load_hand
    hand = load_hand(hand_name)
    fingers = tuple(range(hand.num_fingers))
    q = np.asarray(hand.q_start) + 0.05
    obj = objects.parse_object_spec("cylinder:r=0.04,h=0.05")
    c = contacts_lib.posture_contacts(hand, jnp.asarray(q), obj, fingers, "fpc").contacts
    chain, mask = np.asarray(c.chain), np.asarray(c.joint_mask)
    lengths = [len(ch) for ch in hand.finger_chains]
    assert chain.shape == (len(fingers), max(lengths))
    for i in range(len(fingers)):
        assert set(chain[i][chain[i] >= 0]) == set(np.flatnonzero(mask[i]))
    if hand_name == "shadow":
        assert min(lengths) < max(lengths)  # some chains are padded
    p_obj, p_fin = 0.003, 0.001
    got = np.asarray(margins_lib.jacobian_uncertainty(c.jacobian, c.jacobian_dq, c.joint_mask,
                                                      c.chain, p_obj, p_fin))
    for i in range(len(fingers)):
        J, dJ = np.asarray(c.jacobian[i, :3]), np.asarray(c.jacobian_dq[i])
        for k in range(c.num_joints):
            expected = 0.0
            if mask[i, k]:
                expected = np.linalg.norm(dJ[:, k, :] @ np.linalg.pinv(J), 2) * p_obj + p_fin
            assert got[i, k] == pytest.approx(expected, rel=1e-12, abs=1e-15)
