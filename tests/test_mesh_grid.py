"""The nearest-face grid (jaxgrasp.robot.mesh_grid) against the exact brute-force
query on meshes generated here (noisy subdivided spheres, a torus, a box), its
stated error bound, curvature on fine meshes, gradients and the disk cache."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import trimesh

from jaxgrasp.robot import mesh_grid, objects
from jaxgrasp.robot.objects import ObjectError
from jaxgrasp.runtime import array_cache

POINTS = 2048          # query points per mesh (one compiled shape per mesh size)
# Agreement of the distances where the grid finds the exact nearest face [m]
# (both are the same point-triangle distance, float64).
SAME_FACE_TOL = 1e-12
# Share of queries whose distance must equal the exact one (module docstring:
# "nearly every query").
EXACT_SHARE = 0.99


def noisy_sphere(subdivisions, radius=0.04, noise=2e-4, seed=0):
    """An icosphere with every vertex moved along its radius by N(0, noise) [m]."""
    mesh = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    rng = np.random.default_rng(seed)
    vertices = mesh.vertices * (1.0 + rng.normal(0.0, noise / radius, (len(mesh.vertices), 1)))
    return trimesh.Trimesh(vertices, mesh.faces, process=False)


def torus(major=0.035, minor=0.012, sections=(192, 64)):
    return trimesh.creation.torus(major_radius=major, minor_radius=minor,
                                  major_sections=sections[0], minor_sections=sections[1])


def fine_box(extents=(0.06, 0.04, 0.03), subdivisions=5):
    mesh = trimesh.creation.box(extents=extents)
    for _ in range(subdivisions):
        mesh = mesh.subdivide()
    return mesh


def query_points(obj, count=POINTS, seed=0, reach=0.012):
    """Surface samples moved along their normals by up to +-reach [m] (fingertip
    centres lie a tip radius, 8 mm for the stand-in, off the surface), and a
    tenth of the points anywhere in the grown bounding box."""
    key_surface, key_offset, key_box = jax.random.split(jax.random.PRNGKey(seed), 3)
    near = count - count // 10
    points, normals = objects.sample_surface(obj, key_surface, near)
    offsets = jax.random.uniform(key_offset, (near, 1), minval=-reach, maxval=reach)
    vertices = np.asarray(obj.mesh.vertices)
    low, high = vertices.min(0) - 0.01, vertices.max(0) + 0.01
    anywhere = jax.random.uniform(key_box, (count // 10, 3), minval=low, maxval=high)
    return jnp.concatenate([points + offsets * normals, anywhere])


@jax.jit
def queries(obj, points):
    """(SurfaceQuery, curvature radius) per point."""
    return (jax.vmap(objects.closest_point, (None, 0))(obj, points),
            jax.vmap(objects.curvature_radius, (None, 0))(obj, points))


def both(mesh):
    """The mesh through the grid and through the brute force."""
    return (objects.from_trimesh(mesh, query="grid"),
            objects.from_trimesh(mesh, query="exact"))


@pytest.fixture(autouse=True)
def no_disk_cache(monkeypatch, tmp_path):
    """Each test gets an empty cache folder of its own."""
    monkeypatch.setenv("JAXGRASP_CACHE", str(tmp_path / "cache"))


@pytest.mark.parametrize("make", [lambda: noisy_sphere(5), lambda: torus(), lambda: fine_box()],
                         ids=["noisy-sphere-20480", "torus-24576", "box-12288"])
def test_grid_queries_match_the_brute_force_within_the_bound(make):
    mesh = make()
    grid_obj, exact_obj = both(mesh)
    assert grid_obj.mesh.grid is not None and exact_obj.mesh.grid is None
    points = query_points(exact_obj)
    (found, radius), (exact, exact_radius) = queries(grid_obj, points), queries(exact_obj, points)
    error = np.abs(np.asarray(found.distance)) - np.abs(np.asarray(exact.distance))
    spacing = float(grid_obj.mesh.grid.spacing)
    # The bound of mesh_grid's docstring, for points within sqrt(3) h / 2 of the surface.
    near = np.abs(np.asarray(exact.distance)) <= math.sqrt(3) * spacing / 2
    assert near.sum() > POINTS // 20
    assert np.all(error >= -SAME_FACE_TOL)
    assert np.all(error[near] <= math.sqrt(3) * spacing)
    same = error <= SAME_FACE_TOL
    assert same.mean() >= EXACT_SHARE
    # Where the distance is the exact one, so is everything else.
    np.testing.assert_allclose(np.asarray(found.distance)[same], np.asarray(exact.distance)[same],
                               atol=SAME_FACE_TOL)
    np.testing.assert_allclose(np.asarray(found.point)[same], np.asarray(exact.point)[same],
                               atol=1e-10)
    # Curvature is per face: near the surface the grid finds the brute force's
    # face. (Farther off, a closest point on a vertex is shared by several
    # faces, and either's curvature is right.)
    agree = np.asarray(radius)[near] == np.asarray(exact_radius)[near]
    assert agree.mean() >= EXACT_SHARE
    # The point returned lies on the mesh (trimesh's independent distance, in
    # millimetres: test_objects.trimesh_reference says why).
    millimetres = mesh.copy()
    millimetres.apply_scale(1000.0)
    on_mesh = trimesh.proximity.signed_distance(millimetres, 1000.0 * np.asarray(found.point)[:256])
    assert np.max(np.abs(on_mesh)) / 1000.0 < 1e-9


def test_grid_distance_gradient_is_the_normal():
    grid_obj = objects.from_trimesh(noisy_sphere(4), query="grid")
    points = query_points(grid_obj, count=256, seed=3, reach=0.002)
    gradient = jax.vmap(jax.grad(objects.signed_distance, argnums=1), (None, 0))(grid_obj, points)
    normals = jax.vmap(objects.closest_point, (None, 0))(grid_obj, points).normal
    np.testing.assert_allclose(np.asarray(gradient), np.asarray(normals), atol=1e-9)
    step = 1e-7
    for axis in range(3):
        shift = step * np.eye(3)[axis]
        central = (jax.vmap(objects.signed_distance, (None, 0))(grid_obj, points + shift)
                   - jax.vmap(objects.signed_distance, (None, 0))(grid_obj, points - shift))
        np.testing.assert_allclose(np.asarray(central) / (2 * step),
                                   np.asarray(gradient)[:, axis], atol=1e-5)


def test_grid_curvature_on_a_fine_sphere_and_cylinder():
    """The stated accuracy of the per-face curvature fit (objects docstring)
    also through the grid, on a 5120-face sphere and a 1024-sided cylinder."""
    sphere = objects.from_trimesh(trimesh.creation.icosphere(subdivisions=4, radius=0.03),
                                  query="grid")
    points = query_points(sphere, count=512, seed=1, reach=0.001)
    radius = np.asarray(jax.vmap(objects.curvature_radius, (None, 0))(sphere, points))
    np.testing.assert_allclose(radius, 0.03, rtol=0.015)
    cylinder = trimesh.creation.cylinder(radius=0.02, height=0.05, sections=1024)
    obj = objects.from_trimesh(cylinder, query="grid")
    angle = np.linspace(0, 2 * np.pi, 200, endpoint=False)
    side = np.stack([0.0205 * np.cos(angle), 0.0205 * np.sin(angle),
                     np.linspace(-0.015, 0.015, 200)], axis=1)
    radius = np.asarray(jax.vmap(objects.curvature_radius, (None, 0))(obj, side))
    np.testing.assert_allclose(radius, 0.02, rtol=0.015)


def test_auto_query_picks_the_grid_for_large_meshes_only():
    small = objects.from_trimesh(trimesh.creation.icosphere(subdivisions=3, radius=0.03))
    large = objects.from_trimesh(trimesh.creation.icosphere(subdivisions=5, radius=0.03))
    assert small.mesh.num_faces < objects.GRID_MIN_FACES <= large.mesh.num_faces
    assert small.mesh.grid is None and large.mesh.grid is not None
    with pytest.raises(ObjectError, match="object.query: expected one of auto, exact, grid"):
        objects.from_trimesh(trimesh.creation.icosphere(subdivisions=2), query="fast")
    with pytest.raises(ObjectError, match="object.query"):
        objects.parse_object_spec("mesh:path=egg.stl,query=fast")


def test_the_precomputation_is_kept_on_disk_and_reused(monkeypatch, tmp_path):
    mesh = noisy_sphere(5, seed=4)
    first = objects.from_trimesh(mesh)
    stored = list((tmp_path / "cache" / "meshes").glob("*.npz"))
    assert len(stored) == 1
    calls = []
    monkeypatch.setattr(objects, "_mesh_arrays", lambda *a: calls.append(a))
    second = objects.from_trimesh(mesh)
    assert calls == []  # read from disk
    for a, b in zip(jax.tree_util.tree_leaves(first), jax.tree_util.tree_leaves(second)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # A corrupt file is recomputed and replaced.
    monkeypatch.undo()
    monkeypatch.setenv("JAXGRASP_CACHE", str(tmp_path / "cache"))
    stored[0].write_bytes(b"not a zip file")
    third = objects.from_trimesh(mesh)
    np.testing.assert_array_equal(np.asarray(third.mesh.grid.nearest),
                                  np.asarray(first.mesh.grid.nearest))
    assert np.load(stored[0])["grid_nearest"].shape == first.mesh.grid.nearest.shape


def test_cache_off_computes_every_time(monkeypatch, tmp_path):
    monkeypatch.setenv("JAXGRASP_CACHE", "off")
    assert array_cache.path_for("meshes", "x") is None
    objects.from_trimesh(noisy_sphere(5, seed=5))
    assert not (tmp_path / "cache").exists()


def test_band_points_hold_their_exact_nearest_face():
    """The rasterisation against the brute force at the grid points themselves."""
    mesh = torus(sections=(48, 24))
    exact = objects.from_trimesh(mesh, query="exact")
    arrays = mesh_grid.build(mesh.vertices, mesh.faces)
    grid = mesh_grid.from_arrays(arrays)
    shape = arrays["nearest"].shape
    rng = np.random.default_rng(0)
    cells = np.stack([rng.integers(0, n, 2048) for n in shape], axis=1)
    points = arrays["origin"] + cells * float(arrays["spacing"])
    distance = np.abs(np.asarray(jax.vmap(objects.signed_distance, (None, 0))(exact, points)))
    band = distance <= mesh_grid.BAND_CELLS * float(arrays["spacing"]) * (1 - 1e-6)
    assert band.sum() > 100
    stored = arrays["nearest"][tuple(cells[band].T)]
    to_stored = np.sqrt(jax.vmap(lambda p, f: objects.triangles.distances_sq(
        p, exact.mesh.triangles[f][None])[0])(jnp.asarray(points[band]), jnp.asarray(stored)))
    np.testing.assert_allclose(np.asarray(to_stored), distance[band], atol=1e-8)
    assert grid.nearest.shape == shape
