"""Grasp matrix, pseudo-inverse and null space (4), (7)."""

import jax.numpy as jnp
import numpy as np
import pytest

from jaxgrasp import grasp
from jaxgrasp.types import ContactModel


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


@pytest.mark.parametrize("model,nc", [("fpc", 3), ("fpc", 4), ("soft", 3), ("soft", 5)])
def test_null_space_and_pseudo_inverse(model, nc, make_problem):
    problem = make_problem(2, model=model, num_contacts=nc)
    model = ContactModel(model)
    G = grasp.grasp_matrix(problem.contacts.position, problem.contacts.normal, model)
    E, full_rank = grasp.null_space(G)
    assert bool(full_rank)
    assert E.shape == (nc * model.wrench_dim, nc * model.wrench_dim - 6)
    np.testing.assert_allclose(G @ E, 0.0, atol=1e-12)
    np.testing.assert_allclose(E.T @ E, np.eye(E.shape[1]), atol=1e-12)
    np.testing.assert_allclose(np.asarray(grasp.pseudo_inverse(G)), np.linalg.pinv(np.asarray(G)),
                               atol=1e-10)


def test_collinear_contacts_are_rank_deficient():
    # Three point contacts on one line cannot resist a moment about that line.
    position = jnp.array([[-0.04, 0.0, 0.0], [0.0, 0.0, 0.0], [0.04, 0.0, 0.0]])
    normal = jnp.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
    _, full_rank = grasp.null_space(grasp.grasp_matrix(position, normal, ContactModel.FPC))
    assert not bool(full_rank)
