"""Point-cloud objects (jaxgrasp.robot.point_cloud) against closed forms: planes
and spheres seen whole or from one side, with and without noise; the
perception bound's coverage of the true contact error."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxgrasp.robot import objects
from jaxgrasp.robot.objects import ObjectError

RADIUS = 0.04
TIP = 0.008          # fingertip radius: contacts are queried from the tip centre
VIEWPOINT = np.array([0.0, 0.0, 0.4])


def sphere_points(count, seed=0):
    rng = np.random.default_rng(seed)
    directions = rng.normal(size=(count, 3))
    return directions / np.linalg.norm(directions, axis=1, keepdims=True)


def sphere_view(count, noise, seed=0, viewpoint=VIEWPOINT):
    """The part of a sphere a sensor at viewpoint sees, with isotropic noise."""
    normals = sphere_points(count, seed)
    points = RADIUS * normals
    seen = np.sum(normals * (viewpoint - points), axis=1) > 0
    noisy = points[seen] + np.random.default_rng(seed + 1).normal(0.0, noise, (seen.sum(), 3))
    return noisy


@jax.jit
def surface(obj, points):
    query = jax.vmap(objects.closest_point, (None, 0))(obj, points)
    radius = jax.vmap(objects.curvature_radius, (None, 0))(obj, points)
    bound = jax.vmap(objects.position_bound, (None, 0))(obj, points)
    return query, radius, bound


def test_a_plane_is_recovered_exactly():
    x, y = np.meshgrid(np.linspace(-0.03, 0.03, 41), np.linspace(-0.03, 0.03, 41))
    points = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)
    cloud = objects.from_point_cloud(points, viewpoint=[0, 0, 1])
    rng = np.random.default_rng(0)
    queries = np.column_stack([rng.uniform(-0.02, 0.02, (200, 2)), rng.uniform(-0.01, 0.01, 200)])
    found, radius, bound = surface(cloud, jnp.asarray(queries))
    np.testing.assert_allclose(np.asarray(found.distance), queries[:, 2], atol=1e-12)
    np.testing.assert_allclose(np.asarray(found.normal), np.tile([0, 0, 1.0], (200, 1)), atol=1e-12)
    np.testing.assert_allclose(np.asarray(found.point)[:, :2], queries[:, :2], atol=1e-12)
    assert np.all(np.isinf(np.asarray(radius)))
    assert np.all(np.asarray(bound) < 1e-9)  # no noise, no residual, no gap


def test_a_whole_sphere_matches_its_closed_form():
    cloud = objects.from_point_cloud(RADIUS * sphere_points(8000))
    directions = sphere_points(300, seed=5)
    queries = directions * (RADIUS + np.random.default_rng(2).uniform(-0.005, 0.01, (300, 1)))
    found, radius, _ = surface(cloud, jnp.asarray(queries))
    exact = np.linalg.norm(queries, axis=1) - RADIUS
    np.testing.assert_allclose(np.asarray(found.distance), exact, atol=2e-5)
    np.testing.assert_allclose(np.asarray(found.point), RADIUS * directions, atol=1e-4)
    cosine = np.sum(np.asarray(found.normal) * directions, axis=1)
    assert np.all(cosine > np.cos(np.radians(1.0)))
    np.testing.assert_allclose(np.asarray(radius), RADIUS, rtol=0.05)


@pytest.mark.parametrize("noise", [0.0005, 0.001, 0.002])
def test_the_perception_bound_covers_the_true_contact_error(noise):
    """Contacts planned on the cloud (the closest point to a fingertip centre)
    against those on the true sphere from the same fingertip centre."""
    cloud = objects.from_point_cloud(sphere_view(12000, noise), noise=noise, viewpoint=VIEWPOINT)
    directions = sphere_points(400, seed=11)
    seen = directions[:, 2] > 0.2  # well inside the seen cap
    centres = (RADIUS + TIP) * directions
    found, _, bound = surface(cloud, jnp.asarray(centres))
    true_contact = RADIUS * directions
    error = np.linalg.norm(np.asarray(found.point) - true_contact, axis=1)
    covered = error <= np.asarray(bound)
    assert covered[seen].mean() >= 0.95, (covered[seen].mean(), np.median(error[seen]))
    # The bound is not vacuous where the view is good: within 2 mm + 2 noise.
    assert np.median(np.asarray(bound)[seen]) < 2 * noise + 0.002
    # Far from the seen cap, contacts are as uncertain as they are far from it.
    unseen = directions[:, 2] < -0.5
    assert covered[unseen].mean() >= 0.95, covered[unseen].mean()
    assert np.all(np.asarray(bound)[unseen] > 0.01)


def test_the_cloud_distance_gradient_matches_finite_differences():
    cloud = objects.from_point_cloud(sphere_view(6000, 0.001), noise=0.001, viewpoint=VIEWPOINT)
    point = jnp.asarray([0.01, 0.005, RADIUS + 0.003])
    gradient = jax.grad(objects.signed_distance, argnums=1)(cloud, point)
    step = 1e-7
    central = np.array([(objects.signed_distance(cloud, point + step * e)
                         - objects.signed_distance(cloud, point - step * e)) / (2 * step)
                        for e in np.eye(3)])
    np.testing.assert_allclose(np.asarray(gradient), central, atol=1e-5)
    assert np.linalg.norm(np.asarray(gradient)) == pytest.approx(1.0, abs=0.05)


def test_candidates_sample_the_cloud_surface():
    cloud = objects.from_point_cloud(sphere_view(4000, 0.0), viewpoint=VIEWPOINT)
    points, normals = objects.sample_surface(cloud, jax.random.PRNGKey(0), 500)
    np.testing.assert_allclose(np.linalg.norm(np.asarray(points), axis=1), RADIUS, atol=1e-5)
    cosine = np.sum(np.asarray(normals) * np.asarray(points), axis=1) / RADIUS
    assert np.all(cosine > 0.999)
    with pytest.raises(ObjectError, match="point cloud has no surface mesh"):
        objects.to_mjcf(cloud)


@pytest.mark.parametrize("kwargs, field", [
    ({"points": np.zeros((30, 2))}, "object.points"),
    ({"points": np.full((30, 3), np.nan)}, "object.points"),
    ({"points": np.zeros((5, 3))}, "object.points"),
    ({"points": np.repeat(np.eye(3), 30, axis=0)}, "object.points"),  # duplicates
    ({"noise": -1.0}, "object.noise"),
    ({"neighbours": 8}, "object.neighbours"),
    ({"normals": np.zeros((100, 3))}, "object.normals"),
    ({"viewpoint": [0, 1]}, "object.viewpoint"),
])
def test_bad_clouds_name_the_field(kwargs, field):
    arguments = {"points": RADIUS * sphere_points(100), **kwargs}
    with pytest.raises(ObjectError) as error:
        objects.from_point_cloud(**arguments)
    assert error.value.field == field
