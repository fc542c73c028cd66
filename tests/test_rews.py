"""REWS vertices (3): closed form for a load along -y, and the numpy and JAX forms agree."""

import itertools

import jax.numpy as jnp
import numpy as np

from jaxgrasp.core import rews


def test_load_along_minus_y_gives_the_papers_five_vertices():
    # f = (0, -W, 0), r = (a, b, c): r x f = (c W, 0, -a W); b drops out.
    W, a, c = 2.5, 0.004, 0.002
    got = rews.unique_vertices(rews.load_vertices(W, (0.0, -3.0, 0.0), (a, 0.007, c), xp=np))
    expected = [np.zeros(6)] + [np.array([0.0, -W, 0.0, sc * c * W, 0.0, -sa * a * W])
                                for sa, sc in itertools.product((1, -1), repeat=2)]
    assert got.shape == (5, 6)
    for row in expected:
        assert np.min(np.abs(got - row).max(axis=1)) < 1e-15


def test_numpy_and_jax_forms_agree():
    args = (1.7, (0.3, -1.0, 0.2), (0.003, 0.001, 0.002))
    np_form = rews.load_vertices(*args, xp=np)
    jax_form = rews.load_vertices(*args)
    assert isinstance(np_form, np.ndarray) and isinstance(jax_form, jnp.ndarray)
    np.testing.assert_allclose(np_form, np.asarray(jax_form), rtol=0, atol=1e-15)
    # force rows: load along the unit gravity direction; moments r x f per corner
    g = np.array(args[1]) / np.linalg.norm(args[1])
    np.testing.assert_allclose(np_form[1:, :3], np.broadcast_to(1.7 * g, (8, 3)), atol=1e-15)
    corners = rews.CORNERS * np.array(args[2])
    np.testing.assert_allclose(np_form[1:, 3:], np.cross(corners, 1.7 * g), atol=1e-15)
