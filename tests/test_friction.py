"""Cones (5), frames and the equivalent friction (19) against closed forms."""

import jax.numpy as jnp
import numpy as np
import pytest

from jaxgrasp.core import frames, friction


def frame(normal):
    n = jnp.asarray(normal, dtype=float)
    n = n / jnp.linalg.norm(n)
    t1 = frames.default_tangent(n)
    return n, t1, frames.second_tangent(n, t1)


@pytest.mark.parametrize("normal", [[1, 0, 0], [-0.866, 0.1, 0.5], [0, 1, 0], [0, -1, 1e-5]])
def test_default_frame_is_orthonormal_right_handed(normal):
    n, t1, t2 = frame(normal)
    R = np.stack([t1, t2, n], axis=1)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)


def test_table2_c3_frame_puts_t2_along_gravity():
    # C3 at r(cos 30, 0, sin 30): t1 = n x y, t2 = n x t1 = -y (docs/paper.md).
    n = -np.array([np.cos(np.pi / 6), 0.0, np.sin(np.pi / 6)])
    _, t1, t2 = frame(n)
    np.testing.assert_allclose(t1, [0.5, 0.0, -np.cos(np.pi / 6)], atol=1e-12)
    np.testing.assert_allclose(t2, [0.0, -1.0, 0.0], atol=1e-12)


@pytest.mark.parametrize("m", [4, 8, 13])
def test_pyramid_edges_lie_on_two_facets_and_cone(m):
    mu = 0.3
    n, t1, t2 = frame([0.2, -0.5, 0.8])
    rows = np.asarray(friction.fpc_cone_rows(n, t1, t2, mu, m))
    edges = np.asarray(friction.edge_directions(n, t1, t2, mu, m))
    np.testing.assert_allclose(rows @ np.asarray(n), 1.0)
    values = edges @ rows.T  # (edge, facet)
    assert np.all(values >= -1e-12)
    on_facet = np.abs(values) < 1e-12
    assert np.all(on_facet.sum(axis=1) == 2)  # each edge on exactly two facets
    # Edges sit on the circular cone |f_t| = mu f_n.
    tangential = edges - np.outer(edges @ np.asarray(n), n)
    np.testing.assert_allclose(np.linalg.norm(tangential, axis=1), mu)


def test_pyramid_is_inscribed_in_circular_cone():
    mu, m = 0.4, 8
    n, t1, t2 = frame([0, 0, 1])
    rows = np.asarray(friction.fpc_cone_rows(n, t1, t2, mu, m))
    angles = np.linspace(0, 2 * np.pi, 721)
    # Points on the circular cone's boundary are outside or on the pyramid...
    circle = np.stack([mu * np.cos(angles), mu * np.sin(angles), np.ones_like(angles)], 1)
    assert np.all((circle @ rows.T).min(axis=1) <= 1e-12)
    # ...and points with |f_t| = mu cos(pi/m) (the inscribed circle) are inside.
    inner = circle * np.array([np.cos(np.pi / m), np.cos(np.pi / m), 1.0])
    assert np.all((inner @ rows.T).min(axis=1) >= -1e-12)


def test_soft_rows_linear_model_boundary():
    mu, mu_m, m = 0.3, 0.1, 8
    n, t1, t2 = frame([1, 0, 0])
    rows = np.asarray(friction.soft_cone_rows(n, t1, t2, mu, mu_m, m))
    assert rows.shape == (2 * m, 4)
    # Pure torsion at the limit |phi| = mu_m f_n is on the boundary, beyond it outside.
    for phi in (mu_m, -mu_m):
        w = np.concatenate([np.asarray(n), [phi]])
        assert (rows @ w).min() == pytest.approx(0.0, abs=1e-12)
        w_out = np.concatenate([np.asarray(n), [1.01 * phi]])
        assert (rows @ w_out).min() < 0
    # Linear model: half the friction budget on f_t (along a facet normal), half on phi.
    d = np.asarray(friction.facet_directions(t1, t2, m))[0]
    w = np.concatenate([np.asarray(n) + 0.5 * mu * np.cos(np.pi / m) * d, [0.5 * mu_m]])
    assert (rows @ w).min() == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("theta", [0.2916, 0.5, 1.5, 1.8, 1.97, 2.5, 3.1])
def test_equivalent_friction_is_not_positive_once_the_normal_can_tilt_past_the_cone(theta):
    # atan(0.3) = 0.29146 rad: beyond it no cone is left. Past atan(0.3) + pi/2 = 1.862 rad
    # tan(atan(0.3) - theta) wraps round to positive values (1.97 rad: +9.2).
    assert np.arctan(0.3) - theta < 0
    mu_eq, _ = friction.equivalent_friction(0.3, 0.1, theta)
    assert float(mu_eq) <= 0.0


@pytest.mark.parametrize("theta", [0.0, 0.05, 0.2])
def test_equivalent_friction_closed_form(theta):
    mu_eq, mu_m_eq = friction.equivalent_friction(0.3, 0.1, theta)
    assert float(mu_eq) == pytest.approx(np.tan(np.arctan(0.3) - theta))
    assert float(mu_m_eq) == pytest.approx(0.1 * np.cos(theta))
    # The cone of half-angle atan(mu) - theta, tilted by theta, stays inside the original.
    assert np.degrees(np.arctan(float(mu_eq))) + np.degrees(theta) == pytest.approx(
        np.degrees(np.arctan(0.3)))
