"""jaxgrasp.robot.objects against independent references: trimesh's proximity
queries and meshes, closed forms, finite differences and MuJoCo's compiler."""

import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
import scipy.spatial
import trimesh

from jaxgrasp.robot import objects
from jaxgrasp.robot.objects import ObjectError

EGG_PATH = objects.SHIPPED_OBJECTS_DIR / "egg.stl"
# Agreement with trimesh's exact point-triangle distances [m].
DISTANCE_TOL = 1e-9
# Agreement with closed forms and between our own quantities (float64) [m].
EXACT_TOL = 1e-12
# The mesh curvature estimate's stated accuracy (module docstring).
CURVATURE_RTOL = 0.015
# Point and sample counts, shared so that each jitted function below compiles
# once per object shape (compilation dominates this file's run time).
QUERY_POINTS, NEAR_SURFACE_POINTS = 1024, 200
SAMPLES = 20000


@jax.jit
def surface_queries(obj, points):
    """closest_point, and the gradient of signed_distance, at each point."""
    gradient = jax.grad(objects.signed_distance, argnums=1)
    return (jax.vmap(objects.closest_point, (None, 0))(obj, points),
            jax.vmap(gradient, (None, 0))(obj, points))


def closest_points(obj, points):
    return surface_queries(obj, points)[0]


curvature_radii = jax.jit(jax.vmap(objects.curvature_radius, (None, 0)))
sample_surface = jax.jit(objects.sample_surface, static_argnums=2)


def egg_trimesh():
    return trimesh.load(EGG_PATH, force="mesh")


def rotation_z_to(axis):
    """4x4 rotation taking +z to the unit vector of axis 0, 1, 2 (x, y, z)."""
    matrix = np.eye(4)
    if axis == 0:  # about y by +90 deg: z -> x
        matrix[:3, :3] = [[0, 0, 1], [0, 1, 0], [-1, 0, 0]]
    elif axis == 1:  # about x by -90 deg: z -> y
        matrix[:3, :3] = [[1, 0, 0], [0, 0, 1], [0, -1, 0]]
    return matrix


def trimesh_reference(mesh, points):
    """trimesh's (signed distance, closest point) in OUR convention (negative
    inside). Queried in millimetres: trimesh's closest_point treats two
    candidate faces whose SQUARED distances differ by less than tol.merge
    (1e-8) as a tie and may then pick the farther one, which in metres errs
    by up to ~1e-5 m on the egg."""
    millimetres = mesh.copy()
    millimetres.apply_scale(1000.0)
    signed = -trimesh.proximity.signed_distance(millimetres, points * 1000.0) / 1000.0
    closest = trimesh.proximity.closest_point(millimetres, points * 1000.0)[0] / 1000.0
    return signed, closest


def box_points_and_near_surface(mesh, rng, count=QUERY_POINTS - NEAR_SURFACE_POINTS,
                                near=NEAR_SURFACE_POINTS):
    """Points spread over 1.3x the bounding box, and points 10 um-3 mm off
    the surface on either side (the sign's hard cases)."""
    spread = rng.uniform(-1.3, 1.3, (count, 3)) * mesh.extents / 2 + mesh.bounds.mean(axis=0)
    on_surface, faces = trimesh.sample.sample_surface(mesh, near, seed=int(rng.integers(1 << 30)))
    offset = rng.choice([-1.0, 1.0], (near, 1)) * rng.uniform(1e-5, 3e-3, (near, 1))
    return np.concatenate([spread, on_surface + offset * mesh.face_normals[faces]])


# ---------------------------------------------------------------------------
# Meshes: distance, closest point and normal against trimesh


MESHES = {
    "egg": egg_trimesh,
    "box": lambda: trimesh.creation.box(extents=(0.05, 0.03, 0.02)),
    # non-convex: concave and saddle regions test the pseudo-normal sign
    "torus": lambda: trimesh.creation.torus(0.03, 0.012, major_sections=32, minor_sections=16),
}


@pytest.mark.parametrize("name", sorted(MESHES))
def test_mesh_queries_match_trimesh(name):
    mesh = MESHES[name]()
    obj = objects.from_trimesh(mesh, source=name)
    points = box_points_and_near_surface(mesh, np.random.default_rng(1))
    query = closest_points(obj, points)
    signed, closest = trimesh_reference(mesh, points)
    np.testing.assert_allclose(query.distance, signed, rtol=0, atol=DISTANCE_TOL)
    np.testing.assert_allclose(query.point, closest, rtol=0, atol=DISTANCE_TOL)
    outward = np.sign(signed)[:, None] * (points - closest)
    outward /= np.linalg.norm(outward, axis=1, keepdims=True)
    np.testing.assert_allclose(query.normal, outward, rtol=0, atol=1e-6)


def test_mesh_formats_and_specs_load_the_same_egg(tmp_path, monkeypatch):
    mesh = egg_trimesh()
    mesh.export(tmp_path / "egg.obj", digits=17)  # OBJ is text: keep every digit
    mesh.export(tmp_path / "egg.ply")
    points = np.random.default_rng(2).uniform(-0.04, 0.04, (QUERY_POINTS, 3))
    expected = closest_points(objects.load_mesh(EGG_PATH), points).distance
    # Relative paths: from the working directory, else the shipped objects folder.
    monkeypatch.chdir(tmp_path)
    specs = ["egg", str(EGG_PATH), "egg.stl", "mesh:path=egg.stl", "egg.obj", "egg.ply"]
    for spec in specs:
        obj = objects.parse_object_spec(spec)
        assert obj.kind is objects.ObjectKind.MESH and obj.mesh.num_faces == len(mesh.faces), spec
        np.testing.assert_allclose(closest_points(obj, points).distance, expected,
                                   atol=DISTANCE_TOL)
    assert "egg" in objects.shipped_objects()


def test_shipped_egg_is_a_hand_sized_closed_mesh_at_its_centre_of_mass():
    mesh = egg_trimesh()
    assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0
    assert 500 <= len(mesh.faces) <= 2000
    assert 0.04 <= mesh.extents.max() <= 0.08
    np.testing.assert_allclose(mesh.center_mass, 0.0, atol=1e-6)
    sizes = [p.stat().st_size for p in objects.SHIPPED_OBJECTS_DIR.iterdir()]
    assert sum(sizes) < 300_000


# ---------------------------------------------------------------------------
# Primitives: closed forms and trimesh counterparts


def closed_form_distance(kind, dims, axis, points):
    """Signed distance of the primitives (numpy), negative inside."""
    points = np.asarray(points)
    if kind == "sphere":
        return np.linalg.norm(points, axis=1) - dims[0]
    if kind == "capsule":
        along = np.clip(points[:, axis], -dims[1] / 2, dims[1] / 2)
        return np.linalg.norm(points - along[:, None] * np.eye(3)[axis], axis=1) - dims[0]
    if kind == "box":
        excess = np.abs(points) - np.asarray(dims) / 2
    else:  # cylinder: a 2-D box in (radial, axial)
        radial = np.linalg.norm(np.delete(points, axis, axis=1), axis=1)
        excess = np.stack([radial - dims[0], np.abs(points[:, axis]) - dims[1] / 2], axis=1)
    return (np.linalg.norm(np.maximum(excess, 0.0), axis=1)
            + np.minimum(np.max(excess, axis=1), 0.0))


PRIMITIVES = [
    ("sphere", (0.03,), 1),
    ("box", (0.05, 0.03, 0.02), 1),
    ("cylinder", (0.038, 0.025), 1),  # the paper's Table II object
    ("cylinder", (0.02, 0.06), 0),
    ("capsule", (0.02, 0.08), 1),
    ("capsule", (0.015, 0.03), 2),
]


def make_primitive(kind, dims, axis):
    axis_kw = {"axis": "xyz"[axis]} if kind in ("cylinder", "capsule") else {}
    return objects.PRIMITIVES[kind](*dims, **axis_kw)


# One object of each kind (the axis variants above cost compilations, not coverage).
ONE_OF_EACH_KIND = {
    "sphere": lambda: objects.sphere(0.03),
    "box": lambda: objects.box(0.05, 0.03, 0.02),
    "cylinder": lambda: objects.cylinder(0.038, 0.025),
    "capsule-z": lambda: objects.capsule(0.015, 0.03, axis="z"),
    "egg": lambda: objects.load_mesh(EGG_PATH),
}


@pytest.mark.parametrize("kind, dims, axis", PRIMITIVES)
def test_primitive_queries_match_closed_forms(kind, dims, axis):
    obj = make_primitive(kind, dims, axis)
    reach = 1.5 * (max(dims) + dims[0])
    points = np.random.default_rng(3).uniform(-reach, reach, (QUERY_POINTS, 3))
    query = closest_points(obj, points)
    np.testing.assert_allclose(query.distance, closed_form_distance(kind, dims, axis, points),
                               rtol=0, atol=EXACT_TOL)
    # the closest point is on the surface, at |distance| from the point
    np.testing.assert_allclose(closed_form_distance(kind, dims, axis, query.point), 0.0,
                               atol=EXACT_TOL)
    np.testing.assert_allclose(np.linalg.norm(points - query.point, axis=1),
                               np.abs(query.distance), atol=EXACT_TOL)
    # unit, outward normals; convex and centred: normal . surface point > 0
    np.testing.assert_allclose(np.linalg.norm(query.normal, axis=1), 1.0, atol=EXACT_TOL)
    assert np.all(np.sum(np.asarray(query.normal) * np.asarray(query.point), axis=1) > 0)


def tessellated(kind, dims, axis):
    """A trimesh counterpart with vertices on the surface, and the largest
    distance between its surface and the primitive's (which bounds the
    difference of their distance fields)."""
    if kind == "box":
        return trimesh.creation.box(extents=dims), 0.0
    if kind == "sphere":
        mesh = trimesh.creation.icosphere(subdivisions=4, radius=dims[0])
        # deepest point of the inscribed mesh: its distance from the centre
        inradius = trimesh.proximity.closest_point(mesh, np.zeros((1, 3)))[1][0]
        return mesh, dims[0] - inradius
    if kind == "cylinder":
        sections = 256
        mesh = trimesh.creation.cylinder(radius=dims[0], height=dims[1], sections=sections,
                                         transform=rotation_z_to(axis))
        return mesh, dims[0] * (1 - math.cos(math.pi / sections))
    meridian, azimuth = 32, 64  # (much finer ones from trimesh 5.2 lose their poles)
    mesh = trimesh.creation.capsule(height=dims[1], radius=dims[0], count=[meridian, azimuth],
                                    transform=rotation_z_to(axis))
    # planar quads between meridian steps pi/meridian and azimuth steps 2 pi/azimuth
    return mesh, dims[0] * (2 - math.cos(math.pi / (2 * meridian)) - math.cos(math.pi / azimuth))


@pytest.mark.parametrize("kind, dims, axis", PRIMITIVES)
def test_primitive_distances_match_their_trimesh_meshes(kind, dims, axis):
    mesh, deviation = tessellated(kind, dims, axis)
    assert mesh.is_watertight
    points = box_points_and_near_surface(mesh, np.random.default_rng(4))
    signed, _ = trimesh_reference(mesh, points)
    distance = closest_points(make_primitive(kind, dims, axis), points).distance
    assert np.max(np.abs(np.asarray(distance) - signed)) <= deviation + DISTANCE_TOL


@pytest.mark.parametrize("name", sorted(ONE_OF_EACH_KIND))
def test_distance_gradient_is_the_normal(name):
    obj = ONE_OF_EACH_KIND[name]()
    key = jax.random.PRNGKey(5)
    surface, normals = (x[:QUERY_POINTS] for x in sample_surface(obj, key, SAMPLES))
    depth = jax.random.uniform(key, (QUERY_POINTS, 1), minval=1e-3, maxval=1e-2)
    if obj.kind in (objects.ObjectKind.SPHERE, objects.ObjectKind.MESH):
        depth = depth.at[::2].multiply(-0.2)  # also inside, near the surface: smooth there too
    points = np.asarray(surface + depth * normals)  # outside: the distance is smooth there
    query, gradient = surface_queries(obj, points)
    np.testing.assert_allclose(gradient, query.normal, atol=EXACT_TOL)
    step = 1e-7
    central = np.stack([
        (closest_points(obj, points + step * e).distance
         - closest_points(obj, points - step * e).distance) / (2 * step)
        for e in np.eye(3)], axis=1)
    np.testing.assert_allclose(central, query.normal, atol=1e-6)


def test_objects_are_pytrees_batched_over_points_and_objects():
    obj = objects.cylinder(0.038, 0.025)
    leaves, treedef = jax.tree_util.tree_flatten(obj)
    assert len(leaves) == 1 and leaves[0].shape == (2,)  # kind and axis are static
    radii = jnp.array([0.01, 0.02, 0.03])
    spheres = jax.vmap(lambda r: objects.sphere(0.01).replace(dims=r[None]))(radii)
    point = jnp.array([0.0, 0.05, 0.0])
    over_objects = jax.jit(jax.vmap(objects.signed_distance, (0, None)))
    np.testing.assert_allclose(over_objects(spheres, point), 0.05 - radii, atol=EXACT_TOL)
    jitted = jax.jit(objects.signed_distance)  # the object as a traced argument
    assert float(jitted(obj, point)) == pytest.approx(0.05 - 0.0125, abs=EXACT_TOL)
    keys = jax.random.split(jax.random.PRNGKey(8), 3)
    points, normals = jax.jit(jax.vmap(lambda key: objects.sample_surface(obj, key, 4)))(keys)
    assert points.shape == normals.shape == (3, 4, 3)
    assert not np.allclose(points[0], points[1])  # one sample set per key


# ---------------------------------------------------------------------------
# Curvature radius


def assert_curvature_radii(obj, cases, rtol=1e-12):
    """cases: (points (m, 3), expected radius [m]: a number, inf or 0) pairs,
    evaluated in one jitted call; inf and 0 must come out exactly."""
    points = np.concatenate([np.reshape(p, (-1, 3)) for p, _ in cases])
    expected = np.concatenate([np.full(len(np.reshape(p, (-1, 3))), e) for p, e in cases])
    np.testing.assert_allclose(curvature_radii(obj, points), expected, rtol=rtol, atol=0)


def ring_points(count, axis, offset=0.0):
    """count unit vectors perpendicular to axis (0, 1, 2), evenly spread."""
    angle = np.linspace(0, 2 * np.pi, count, endpoint=False) + offset
    plane = np.stack([np.cos(angle), np.sin(angle)], axis=1)
    return np.insert(plane, axis, 0.0, axis=1)


def box_face_and_edge_points(half):
    """Points inside each of the six faces and on edges and a corner of the
    box |x_i| <= half_i."""
    in_face_offset = np.array([0.004, 0.003, -0.002]) * np.min(half) / 0.01
    faces = np.array([np.where(np.arange(3) == axis, sign * half, in_face_offset)
                      for axis in range(3) for sign in (1.0, -1.0)])
    edges = half * np.array([[1, 1, 0.3], [1, -0.2, -1], [-0.5, -1, 1], [1, 1, 1]])
    return faces, edges


def test_primitive_curvature_radii():
    r, h = 0.038, 0.025
    ring = ring_points(12, axis=1)
    up = np.array([0.0, 1.0, 0.0])
    assert_curvature_radii(objects.cylinder(r, h), [  # axis y
        (r * ring + 0.3 * h * up, r),  # side
        (1.2 * r * ring - 0.1 * h * up, r),  # outside, closest to the side
        (0.5 * r * ring + 0.5 * h * up, np.inf),  # flat cap
        (r * ring - 0.5 * h * up, 0.0),  # rim
    ])
    assert_curvature_radii(objects.sphere(0.03), [(0.05 * ring, 0.03)])
    assert_curvature_radii(objects.capsule(0.02, 0.08), [(0.02 * ring, 0.02), (0.06 * up, 0.02)])
    half = np.array([0.025, 0.015, 0.01])
    faces, edges = box_face_and_edge_points(half)
    assert_curvature_radii(objects.box(*(2 * half)), [(faces, np.inf), (edges, 0.0)])


def test_mesh_curvature_on_a_fine_sphere_and_a_cylinder():
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.03)
    points, _ = trimesh.sample.sample_surface(sphere, 128, seed=6)
    assert_curvature_radii(objects.from_trimesh(sphere), [(points, 0.03)], rtol=CURVATURE_RTOL)

    r, h = 0.02, 0.05
    cyl = objects.from_trimesh(trimesh.creation.cylinder(radius=r, height=h, sections=64))
    vertices = np.asarray(cyl.mesh.vertices)
    top_rim = vertices[(np.linalg.norm(vertices[:, :2], axis=1) > r / 2) & (vertices[:, 2] > 0)]
    top_rim = top_rim[np.argsort(np.arctan2(top_rim[:, 1], top_rim[:, 0]))]
    chord_midpoints = 0.5 * (top_rim + np.roll(top_rim, 1, axis=0))  # on the rim edges
    ring = ring_points(16, axis=2, offset=0.01)
    assert_curvature_radii(cyl, [(r * ring + [0, 0, 0.1 * h], r),  # side
                                 (0.5 * r * ring + [0, 0, h / 2], np.inf),  # cap
                                 (top_rim, 0.0), (chord_midpoints, 0.0)], rtol=CURVATURE_RTOL)


def test_mesh_curvature_on_an_ellipsoid_and_a_box():
    axes = np.array([0.04, 0.025, 0.02])
    ellipsoid = trimesh.creation.icosphere(subdivisions=4, radius=1.0)
    ellipsoid.apply_scale(axes)
    # at the end of semi-axis a_i the principal radii are a_j^2 / a_i, j != i
    tips = [(1.1 * axes[i] * np.eye(3)[i], min(axes[j] ** 2 for j in range(3) if j != i) / axes[i])
            for i in range(3)]
    assert_curvature_radii(objects.from_trimesh(ellipsoid), tips, rtol=CURVATURE_RTOL)
    half = np.array([0.025, 0.015, 0.01])
    faces, edges = box_face_and_edge_points(half)
    assert_curvature_radii(objects.from_trimesh(trimesh.creation.box(extents=2 * half)),
                           [(faces, np.inf), (edges, 0.0)])


# ---------------------------------------------------------------------------
# Surface sampling


@pytest.mark.parametrize("name", sorted(ONE_OF_EACH_KIND))
def test_samples_lie_on_the_surface_with_its_normals(name):
    obj = ONE_OF_EACH_KIND[name]()
    points, normals = (x[:QUERY_POINTS] for x in sample_surface(obj, jax.random.PRNGKey(7),
                                                                 SAMPLES))
    query = closest_points(obj, points)
    np.testing.assert_allclose(query.distance, 0.0, atol=EXACT_TOL)
    np.testing.assert_allclose(normals, query.normal, atol=1e-9)


def assert_fraction(mask, expected, n):
    """A sample fraction within 5 binomial standard deviations."""
    assert abs(np.mean(mask) - expected) <= 5 * math.sqrt(expected * (1 - expected) / n)


def test_samples_are_uniform_by_area():
    n, key = SAMPLES, jax.random.PRNGKey(9)
    x, y, z = 0.05, 0.03, 0.02  # as ONE_OF_EACH_KIND
    points, normals = sample_surface(ONE_OF_EACH_KIND["box"](), key, n)
    areas = np.array([y * z, x * z, x * y])
    for axis in range(3):
        assert_fraction(np.abs(np.asarray(normals)[:, axis]) == 1.0, areas[axis] / areas.sum(), n)

    r, h = 0.038, 0.025
    points = np.asarray(sample_surface(ONE_OF_EACH_KIND["cylinder"](), key, n)[0])
    on_side = np.abs(np.abs(points[:, 1]) - h / 2) > 1e-12
    assert_fraction(on_side, 2 * np.pi * r * h / (2 * np.pi * r * h + 2 * np.pi * r ** 2), n)
    # uniform on the side (axial variance h^2/12: 4 sigma) and the caps (E rho^2 = r^2/2: 5 sigma)
    assert np.var(points[on_side, 1]) == pytest.approx(h ** 2 / 12, rel=0.05)
    cap_radial_sq = np.sum(points[~on_side][:, [0, 2]] ** 2, axis=1)
    assert np.mean(cap_radial_sq) == pytest.approx(r ** 2 / 2, rel=0.025)

    r, h = 0.015, 0.03  # axis z
    points = np.asarray(sample_surface(ONE_OF_EACH_KIND["capsule-z"](), key, n)[0])
    straight_area, ends_area = 2 * np.pi * r * h, 4 * np.pi * r ** 2
    assert_fraction(np.abs(points[:, 2]) < h / 2, straight_area / (straight_area + ends_area), n)

    normals = np.asarray(sample_surface(ONE_OF_EACH_KIND["sphere"](), key, n)[1])
    np.testing.assert_allclose(np.mean(normals ** 2, axis=0), 1 / 3, atol=5 * math.sqrt(0.09 / n))

    mesh = egg_trimesh()
    points = np.asarray(sample_surface(ONE_OF_EACH_KIND["egg"](), key, n)[0])
    area_centroid = mesh.area_faces @ mesh.triangles_center / mesh.area
    spread = np.std(points, axis=0)
    assert np.all(np.abs(points.mean(axis=0) - area_centroid) <= 5 * spread / math.sqrt(n))


# ---------------------------------------------------------------------------
# MJCF


def compile_mjcf(fragments):
    return mujoco.MjModel.from_xml_string(
        f"<mujoco><asset>{fragments.asset}</asset><worldbody>{fragments.body}</worldbody></mujoco>")


def geom_world_vertices(model, geom=0):
    """The geom's mesh vertices in the body frame (body at the origin)."""
    mesh = model.geom_dataid[geom]
    start, count = model.mesh_vertadr[mesh], model.mesh_vertnum[mesh]
    rotation = np.zeros(9)
    mujoco.mju_quat2Mat(rotation, model.geom_quat[geom])
    return model.mesh_vert[start:start + count] @ rotation.reshape(3, 3).T + model.geom_pos[geom]


def test_mjcf_cylinder_is_a_convex_prism_of_the_right_size_and_mass():
    r, h, density, sections = 0.038, 0.025, 800.0, 64
    model = compile_mjcf(objects.to_mjcf(objects.cylinder(r, h), density=density,
                                         sections=sections))
    assert model.geom_type[0] == mujoco.mjtGeom.mjGEOM_MESH
    vertices = geom_world_vertices(model)
    radial = np.linalg.norm(vertices[:, [0, 2]], axis=1)  # axis along y
    on_rim = radial > r / 2
    assert np.sum(on_rim) == 2 * sections
    np.testing.assert_allclose(radial[on_rim], r, rtol=1e-6)
    np.testing.assert_allclose(np.abs(vertices[:, 1]), h / 2, rtol=1e-6)
    prism_volume = 0.5 * sections * r ** 2 * math.sin(2 * math.pi / sections) * h
    assert model.body_mass[1] == pytest.approx(density * prism_volume, rel=1e-5)
    assert model.body_mass[1] == pytest.approx(density * math.pi * r ** 2 * h, rel=0.01)
    np.testing.assert_allclose(model.body_ipos[1], 0.0, atol=1e-8)  # frame at the CM


def test_mjcf_primitives_and_mesh():
    density = 1000.0
    sphere = compile_mjcf(objects.to_mjcf(objects.sphere(0.03)))
    assert sphere.geom_type[0] == mujoco.mjtGeom.mjGEOM_SPHERE
    assert sphere.body_mass[1] == pytest.approx(density * 4 / 3 * math.pi * 0.03 ** 3, rel=1e-9)

    box = compile_mjcf(objects.to_mjcf(objects.box(0.05, 0.03, 0.02)))
    np.testing.assert_allclose(box.geom_size[0], [0.025, 0.015, 0.01])
    assert box.body_mass[1] == pytest.approx(density * 0.05 * 0.03 * 0.02, rel=1e-9)

    r, h = 0.02, 0.08
    capsule = compile_mjcf(objects.to_mjcf(objects.capsule(r, h)))
    np.testing.assert_allclose(capsule.geom_size[0][:2], [r, h / 2])
    rotation = np.zeros(9)
    mujoco.mju_quat2Mat(rotation, capsule.geom_quat[0])
    np.testing.assert_allclose(np.abs(rotation.reshape(3, 3)[:, 2]), [0, 1, 0], atol=1e-12)
    assert capsule.body_mass[1] == pytest.approx(
        density * (math.pi * r ** 2 * h + 4 / 3 * math.pi * r ** 3), rel=1e-9)

    mesh = egg_trimesh()
    egg = compile_mjcf(objects.to_mjcf(objects.load_mesh(EGG_PATH)))
    assert egg.body_mass[1] == pytest.approx(density * mesh.volume, rel=1e-5)
    gaps = scipy.spatial.cKDTree(mesh.vertices).query(geom_world_vertices(egg))[0]
    assert np.max(gaps) < 1e-6


def test_mjcf_options():
    fragments = objects.to_mjcf(objects.sphere(0.03), name="ball", pos=(0.1, 0.2, 0.3),
                                quat=(0.0, 1.0, 0.0, 0.0), mass=0.25,
                                geom_attributes={"friction": "0.7 0.01 0.001"})
    model = compile_mjcf(fragments)
    assert model.body("ball").mass[0] == pytest.approx(0.25)
    np.testing.assert_allclose(model.body("ball").pos, [0.1, 0.2, 0.3])
    np.testing.assert_allclose(model.body("ball").quat, [0.0, 1.0, 0.0, 0.0])
    np.testing.assert_allclose(model.geom("ball_geom").friction, [0.7, 0.01, 0.001])
    assert model.njnt == 1 and model.jnt_type[0] == mujoco.mjtJoint.mjJNT_FREE
    assert compile_mjcf(objects.to_mjcf(objects.sphere(0.03), freejoint=False)).njnt == 0
    with pytest.raises(ObjectError, match=r"^object\.mass: expected a positive number, got -1"):
        objects.to_mjcf(objects.sphere(0.03), mass=-1)


# ---------------------------------------------------------------------------
# Errors


def open_box():
    mesh = trimesh.creation.box(extents=(0.04, 0.04, 0.04))
    return trimesh.Trimesh(mesh.vertices, mesh.faces[1:], process=False)


def collapsed_box():
    """A closed box with one vertex moved onto another: two faces of zero area."""
    mesh = trimesh.creation.box(extents=(0.04, 0.04, 0.04))
    vertices = mesh.vertices.copy()
    vertices[1] = vertices[0]
    return trimesh.Trimesh(vertices, mesh.faces, process=False)


def flat_pair():
    """Two triangles back to back: closed and consistently wound, no volume."""
    return trimesh.Trimesh([[0, 0, 0], [0.03, 0, 0], [0, 0.03, 0]], [[0, 1, 2], [0, 2, 1]],
                           process=False)


def inverted_box():
    mesh = trimesh.creation.box(extents=(0.04, 0.04, 0.04))
    mesh.invert()
    return mesh


@pytest.mark.parametrize("make, expected", [
    (open_box, "mesh 'bad' is not watertight (3 open edges); a closed surface is required"),
    (collapsed_box, "mesh 'bad' has 2 degenerate (zero-area) faces"),
    (flat_pair, "mesh 'bad' encloses zero volume"),
    (trimesh.Trimesh, "mesh 'bad' is empty"),
    (inverted_box, "mesh 'bad' has inward-facing faces"),
])
def test_bad_meshes_are_rejected(make, expected):
    with pytest.raises(ObjectError) as error:
        objects.from_trimesh(make(), source="bad")
    assert error.value.field == "object.mesh"
    assert str(error.value).startswith(f"object.mesh: {expected}")


def test_bad_mesh_files_are_rejected(tmp_path):
    open_box().export(tmp_path / "open.stl")
    with pytest.raises(ObjectError, match=r"^object\.mesh: mesh '.*open\.stl' is not watertight "
                                          r"\(3 open edges\)"):
        objects.parse_object_spec(str(tmp_path / "open.stl"))
    with pytest.raises(ObjectError, match=r"^object\.mesh: mesh file 'missing\.stl' not found"):
        objects.parse_object_spec("mesh:path=missing.stl")
    (tmp_path / "shape.off").write_text("OFF\n")
    with pytest.raises(ObjectError, match="unsupported format"):
        objects.load_mesh(tmp_path / "shape.off")


@pytest.mark.parametrize("spec, message", [
    ("cylinder:r=-1,h=0.02", "object.r: expected a positive number, got -1"),
    ("cylinder:r=0.02,h=nan", "object.h: expected a positive number, got nan"),
    ("sphere:r=abc", "object.r: expected a positive number, got abc"),
    ("cylinder:r=0.02", "object.h: missing; cylinder needs r, h"),
    ("box:x=0.01,y=0.02", "object.z: missing; box needs x, y, z"),
    ("sphere:r=0.02,q=1", "object.q: unknown parameter of sphere; expected r"),
    ("sphere:r=0.02,r=0.03", "object.r: given twice"),
    ("capsule:r=0.02,h=0.03,axis=w", "object.axis: expected one of x, y, z, got w"),
    ("cylinder:r0.02", "object: expected key=value parameters, got r0.02"),
    ("cylinder", "object: 'cylinder' needs parameters"),
    ("cone:r=0.02", "object: unknown object cone:r=0.02; expected cylinder:r=R,h=H"),
    ("pear", "object: unknown object pear; expected"),
    ("", "object: empty object spec"),
])
def test_bad_specs_name_the_field(spec, message):
    with pytest.raises(ObjectError) as error:
        objects.parse_object_spec(spec)
    assert isinstance(error.value, ValueError)
    assert str(error.value).startswith(message)
    assert error.value.field == message.split(":")[0]
    if spec == "pear":
        assert "egg" in str(error.value)  # the shipped names are listed


def test_specs_build_the_documented_primitives():
    cases = {
        "cylinder:r=0.038,h=0.025": ("cylinder", [0.038, 0.025], 1),
        "cylinder: r=0.02, h=0.05, axis=z": ("cylinder", [0.02, 0.05], 2),
        "box:x=0.05,y=0.03,z=0.02": ("box", [0.05, 0.03, 0.02], 1),
        "sphere:r=0.03": ("sphere", [0.03], 1),
        "capsule:r=0.02,h=0.08,axis=X": ("capsule", [0.02, 0.08], 0),
    }
    for spec, (kind, dims, axis) in cases.items():
        obj = objects.parse_object_spec(spec)
        assert (obj.kind.value, np.asarray(obj.dims).tolist(), obj.axis) == (kind, dims, axis)
