"""Grasp matrix, pseudo-inverse and null space (4), (7)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxgrasp.core import grasp
from jaxgrasp.core.types import ContactModel


@pytest.mark.parametrize("model", ["fpc", "soft"])
def test_grasp_matrix_maps_wrenches_to_net_wrench(model, make_problem):
    problem = make_problem(0, model=model, num_contacts=4)
    c = problem.contacts
    model = ContactModel(model)
    G = np.asarray(grasp.grasp_matrix(c.position, c.normal, model))
    rng = np.random.default_rng(1)
    w = rng.normal(size=(4, model.wrench_dim))
    force = w[:, :3].sum(axis=0)
    moment = np.cross(np.asarray(c.position), w[:, :3]).sum(axis=0)
    if model is ContactModel.SOFT:
        moment = moment + (np.asarray(c.normal) * w[:, 3:]).sum(axis=0)
    np.testing.assert_allclose(G @ w.reshape(-1), np.concatenate([force, moment]), atol=1e-14)


@pytest.mark.parametrize("model", ["fpc", "soft"])
def test_grasp_matrix_numpy_is_the_jax_one(model, make_problem):
    c = make_problem(3, model=model, num_contacts=5).contacts
    model = ContactModel(model)
    np.testing.assert_array_equal(grasp.grasp_matrix_numpy(c.position, c.normal, model),
                                  np.asarray(grasp.grasp_matrix(c.position, c.normal, model)))


@pytest.mark.parametrize("model,nc", [("fpc", 3), ("fpc", 4), ("soft", 3), ("soft", 5)])
def test_null_space_and_pseudo_inverse(model, nc, make_problem):
    problem = make_problem(2, model=model, num_contacts=nc)
    model = ContactModel(model)
    G = grasp.grasp_matrix(problem.contacts.position, problem.contacts.normal, model)
    factors = grasp.factor(G)
    E, full_rank = factors.null_basis, factors.full_rank
    assert bool(full_rank)
    assert E.shape == (nc * model.wrench_dim, nc * model.wrench_dim - 6)
    np.testing.assert_allclose(G @ E, 0.0, atol=1e-12)
    np.testing.assert_allclose(E.T @ E, np.eye(E.shape[1]), atol=1e-12)
    np.testing.assert_allclose(np.asarray(factors.pinv), np.linalg.pinv(np.asarray(G)),
                               atol=1e-10)


def test_collinear_contacts_are_rank_deficient():
    # Three point contacts on one line cannot resist a moment about that line.
    position = jnp.array([[-0.04, 0.0, 0.0], [0.0, 0.0, 0.0], [0.04, 0.0, 0.0]])
    normal = jnp.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
    full_rank = grasp.factor(grasp.grasp_matrix(position, normal, ContactModel.FPC)).full_rank
    assert not bool(full_rank)


@pytest.mark.parametrize("model,nc", [("fpc", 3), ("fpc", 4), ("soft", 3), ("soft", 5)])
def test_factor_matches_svd_pseudo_inverse(model, nc, make_problem):
    problem = make_problem(3, model=model, num_contacts=nc)
    G = grasp.grasp_matrix(problem.contacts.position, problem.contacts.normal, ContactModel(model))
    factors = grasp.factor(G)
    E = np.asarray(factors.null_basis)
    assert bool(factors.full_rank)
    np.testing.assert_allclose(factors.pinv, np.linalg.pinv(np.asarray(G)), rtol=1e-9, atol=1e-11)
    np.testing.assert_allclose(np.asarray(G) @ E, 0.0, atol=1e-12)
    np.testing.assert_allclose(E.T @ E, np.eye(E.shape[1]), atol=1e-12)
    # The same null space as the SVD's: the projectors agree.
    vt = np.linalg.svd(np.asarray(G))[2]
    np.testing.assert_allclose(E @ E.T, vt[6:].T @ vt[6:], atol=1e-12)


@pytest.mark.parametrize("ratio", [1e-3, 3e-9, 3e-10, 1e-13, 0.0])
def test_factor_rank_flag_follows_singular_values(ratio):
    rng = np.random.default_rng(7)
    U = np.linalg.qr(rng.normal(size=(6, 6)))[0]
    V = np.linalg.qr(rng.normal(size=(9, 9)))[0]
    s = np.array([2.0, 1.5, 1.0, 0.7, 0.3, 2.0 * ratio])
    G = U @ np.diag(s) @ V[:6]
    factors = grasp.factor(jnp.asarray(G))
    assert bool(factors.full_rank) == (ratio > grasp.RANK_RTOL)
    assert np.all(np.isfinite(factors.pinv)) and np.all(np.isfinite(factors.null_basis))


@pytest.mark.parametrize("model", ["fpc", "soft"])
def test_factor_derivatives_match_finite_differences(model, make_problem):
    problem = make_problem(4, model=model, num_contacts=4)
    model = ContactModel(model)
    G = grasp.grasp_matrix(problem.contacts.position, problem.contacts.normal, model)
    rng = np.random.default_rng(0)
    W, V, dG = rng.normal(size=G.shape[::-1]), rng.normal(size=(G.shape[1],) * 2), rng.normal(size=G.shape)

    def f(g):  # through G+ and through the span of E (its projector)
        factors = grasp.factor(g)
        return jnp.sum(factors.pinv * W) + jnp.sum((factors.null_basis @ factors.null_basis.T) * V)

    h = 1e-6
    directional = float(jnp.sum(jax.grad(f)(G) * dG))
    central = float((f(G + h * dG) - f(G - h * dG)) / (2 * h))
    np.testing.assert_allclose(directional, central, rtol=1e-6)
    # The basis moves with null(G) and does not rotate within it: E^T dE = 0.
    E, dE = jax.jvp(lambda G: grasp.factor(G).null_basis, (G,), (jnp.asarray(dG),))
    np.testing.assert_allclose(E.T @ dE, 0.0, atol=1e-10)
