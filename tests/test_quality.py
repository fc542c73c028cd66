"""Classical grasp quality metrics (planning/quality.py) against Qhull, closed forms
and their own sample counts."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxgrasp.core import grasp
from jaxgrasp.planning import quality
from jaxgrasp.core.types import ContactModel


def random_grasp(rng, nc, spread=0.15, radius=0.04):
    """Contacts on a sphere of `radius`, normals inward tilted by N(0, spread)."""
    d = rng.normal(size=(nc, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    n = -d + rng.normal(0.0, spread, (nc, 3))
    return radius * d, n / np.linalg.norm(n, axis=1, keepdims=True)


def cross_polytope(scale=1.0):
    """(1, 12, 6) wrenches: +-scale e_i, whose hull has its facets at
    scale / sqrt(6) and volume scale^6 2^6 / 6!."""
    return scale * np.concatenate([np.eye(6), -np.eye(6)])[None]


def test_epsilon_and_volume_of_a_cross_polytope_are_its_closed_forms():
    W = cross_polytope(2.0)
    assert quality.epsilon_hull(W, "l1") == pytest.approx(2.0 / np.sqrt(6), rel=1e-12)
    assert float(quality.epsilon(jnp.asarray(W), "l1")[0]) == pytest.approx(2.0 / np.sqrt(6),
                                                                           rel=1e-9)
    assert quality.wrench_space_volume(W) == pytest.approx(2.0**6 * 64 / 720, rel=1e-9)
    # Two contacts with the same generators: the Minkowski sum K + K = 2 K.
    twice = np.concatenate([W, W])
    assert quality.wrench_space_volume(twice, "linf") == pytest.approx(4.0**6 * 64 / 720, rel=1e-9)
    assert float(quality.epsilon(jnp.asarray(twice), "linf")[0]) == pytest.approx(
        4.0 / np.sqrt(6), rel=1e-9)


@pytest.mark.parametrize("variant", quality.VARIANTS)
def test_jax_epsilon_equals_qhull_on_random_grasps(variant):
    """3 and 4 contacts, mu 0.6-1.2, six-sided pyramids: force-closure grasps
    and grasps without (epsilon 0), batched through vmap."""
    rng = np.random.default_rng(7)
    grasps = [random_grasp(rng, 3 + i % 2) for i in range(10)]
    mus = 0.6 + 0.6 * rng.random(len(grasps))
    positive = []
    for nc in (3, 4):
        picked = [(g, mu) for g, mu in zip(grasps, mus) if len(g[0]) == nc]
        W = jnp.stack([quality.contact_wrenches(p, n, mu, 6) for (p, n), mu in picked])
        got = np.asarray(jax.vmap(lambda w: quality.epsilon(w, variant)[0])(W))
        want = np.array([max(quality.epsilon_hull(w, variant), 0.0) for w in np.asarray(W)])
        np.testing.assert_allclose(got, want, rtol=1e-7, atol=1e-9)
        positive.append((want > 1e-9).sum())  # linf: the origin is on the hull without closure
    assert sum(positive) >= 4


def test_antipodal_grasps_point_contacts_have_no_torque_about_their_axis():
    """Two opposed point contacts cannot resist a torque about the line
    through them (epsilon 0); soft fingers can, through their torsion."""
    p = np.array([[0.03, 0.0, 0.0], [-0.03, 0.0, 0.0]])
    n = np.array([[-1.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    W = quality.contact_wrenches(p, n, 0.5, 8)
    assert quality.epsilon_hull(W) == 0.0 and float(quality.epsilon(W)[0]) == 0.0
    soft = quality.contact_wrenches(p, n, 0.5, 8, ContactModel.SOFT, mu_m=0.005)
    assert quality.epsilon_hull(soft) > 0.05
    assert float(quality.epsilon(soft)[0]) == pytest.approx(quality.epsilon_hull(soft), rel=1e-7)


def test_epsilon_does_not_depend_on_the_length_unit():
    """Torques are divided by the largest contact distance: the same grasp in
    millimetres has the same epsilon."""
    rng = np.random.default_rng(3)
    p, n = random_grasp(rng, 4, spread=0.05)
    base = float(quality.epsilon(quality.contact_wrenches(p, n, 0.8, 8))[0])
    assert base > 0
    scaled = quality.contact_wrenches(1000.0 * p, n, 0.8, 8)
    assert float(quality.epsilon(scaled)[0]) == pytest.approx(base, rel=1e-9)


def test_min_singular_value_is_numpys():
    rng = np.random.default_rng(1)
    p, n = random_grasp(rng, 3)
    for model in ContactModel:
        G = grasp.grasp_matrix(jnp.asarray(p), jnp.asarray(n), model)
        want = np.linalg.svd(grasp.grasp_matrix_numpy(p, n, model), compute_uv=False)[-1]
        assert float(quality.min_singular_value(G)) == pytest.approx(want, rel=1e-12)


def test_robust_epsilon_is_epsilon_without_uncertainty_and_converges_with_samples():
    rng = np.random.default_rng(11)
    p, n = random_grasp(rng, 4, spread=0.05)
    exact = float(quality.epsilon(quality.contact_wrenches(p, n, 0.8, 8), "l1", 512)[0])
    mean, q05, std = quality.robust_epsilon(jax.random.PRNGKey(0), p, n, 0.8, p_max=0.0,
                                            samples=4, directions=512)
    assert float(mean) == pytest.approx(exact, rel=1e-12) and float(q05) == pytest.approx(exact)
    assert float(std) < 1e-12
    # With uncertainty: independent estimates from 32 and 128 draws differ by
    # no more than their standard errors allow, and uncertainty lowers the
    # expected quality of this grasp.
    kwargs = dict(p_max=0.006, cm_box=(0.004, 0.004, 0.004), mu_range=0.2, directions=256)
    small = quality.robust_epsilon(jax.random.PRNGKey(1), p, n, 0.8, samples=32, **kwargs)
    large = quality.robust_epsilon(jax.random.PRNGKey(2), p, n, 0.8, samples=128, **kwargs)
    spread = float(large[2])
    assert spread > 1e-3 * exact
    assert abs(float(small[0]) - float(large[0])) < 4 * spread * np.sqrt(1 / 32 + 1 / 128)
    assert float(large[0]) < exact and float(large[1]) < float(large[0])


def test_linf_wrench_space_holds_the_l1_one():
    """Each contact may push between 0 and 1 in the L-infinity space, so it
    contains the L1 space (normal forces summing to 1): epsilon_linf >=
    epsilon_l1, on a force-closure grasp and on one without."""
    rng = np.random.default_rng(4)
    for spread in (0.05, 0.4):
        p, n = random_grasp(rng, 3, spread=spread)
        W = quality.contact_wrenches(p, n, 0.7, 6)
        l1, linf = (float(quality.epsilon(W, v)[0]) for v in quality.VARIANTS)
        assert linf >= l1 - 1e-12
        assert linf == pytest.approx(max(quality.epsilon_hull(W, "linf"), 0.0), rel=1e-7, abs=1e-9)
