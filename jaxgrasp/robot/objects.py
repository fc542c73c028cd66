"""Grasped objects: primitives and closed triangle meshes, queried in JAX.

An object is a `GraspObject` pytree: its kind (and, for cylinders and capsules,
its axis) is static, its dimensions and mesh arrays are leaves, so the queries
below jit once per kind and mesh size and `jax.vmap` over points (or over
objects of one kind). Every query takes one point (3,) and is vmapped outside.

Conventions (SI units: m, m^2, m^3, kg):
- Object frame: origin at the estimated centre of mass. Primitives are
  centred at their geometric centre (their centre of mass at uniform density)
  with their faces / axis along the frame axes. A mesh is used as given, in
  its own frame and in metres: put its origin at the centre of mass before
  loading (experiments/make_objects.py does so for the shipped meshes).
- Cylinder and capsule axes lie along the object frame's y axis by default
  (the paper's Table II: cylinder axis along y, gravity along -y); `axis`
  picks "x", "y" or "z".
- Dimensions (`GraspObject.dims`, and the spec keys of `parse_object_spec`):
  sphere (r,) radius; box (x, y, z) full edge lengths (the box spans
  [-x/2, x/2] x [-y/2, y/2] x [-z/2, z/2]); cylinder (r, h) radius and full
  length; capsule (r, h) radius and full length of the straight segment (the
  distance between the centres of the two hemispheres; overall length h + 2r),
  as trimesh's `creation.capsule(height=h)`.
- Signed distance is negative inside. Normals are outward unit vectors at the
  closest surface point: the direction (p - closest) / |p - closest| oriented
  outward (the gradient of the signed distance), or, for a point on the
  surface, the face normal there (for a mesh, within `SURFACE_TOL` times its
  bounding radius, the angle-weighted pseudo-normal of the face, edge or
  vertex the point lies on; for a primitive's edge, the normal of one of the
  faces meeting there).
- Curvature radius: the smallest absolute radius of curvature at the surface
  point closest to the query point (the sign of concave curvature is dropped):
  sphere r; capsule r everywhere; cylinder side r, flat caps inf; box faces
  inf. Sharp edges (box edges and corners, cylinder rims, mesh edges whose
  dihedral angle exceeds `SHARP_EDGE_ANGLE`) have radius 0: a contact there
  has no defined normal, and the grasp code rejects it (P_max / rad >= 2).
  A point counts as on a sharp edge within `EDGE_TOL` times the object's
  bounding radius.

Meshes: OBJ, STL or PLY files read with trimesh (vertices merged), which must
be closed, consistently oriented, outward-facing surfaces without zero-area
faces and with positive volume; anything else raises `ObjectError`.
- Distance: the point-triangle distance to the nearest face, found either
  by brute force over all triangles (query "exact": O(faces) per point, fine
  for up to a few thousand faces; vmapped over points, XLA holds about 25
  floats per point and face: chunk large batches with
  `jax.lax.map(..., batch_size=...)`), or through a pre-computed grid of
  nearest faces (query "grid", the default from GRID_MIN_FACES faces on:
  at most 392 point-triangle tests per point whatever the face count,
  within the error bound stated in `mesh_grid`). The closest point on a triangle is
  the projection onto its plane when that falls inside it, else the nearest
  of the three edge points (`triangles`).
- Sign: from the angle-weighted pseudo-normal (Baerentzen & Aanaes, IEEE TVCG
  2005) of the feature (face interior, edge or vertex) the closest point lies
  on: outside iff (p - closest) . pseudo_normal >= 0. This is exact for closed
  manifold meshes, concave regions included.
- Curvature: per face, precomputed with numpy at load time and looked up at
  the closest face (piecewise constant). The vertices of the faces within
  `CURVATURE_RINGS` face-rings of the face, collected across smooth edges only,
  are fitted in least squares with a quadric height field z = f(x, y) over
  the face's plane, centred at its centroid; the principal curvatures are the
  eigenvalues of the fitted shape operator (second over first fundamental
  form). Flat patches give inf. For a smooth surface sampled by the vertices
  the error is second order in the patch size over the radius: on a
  2562-vertex icosphere and a 64-sided cylinder it is below 1.5 %
  (tests/test_objects.py); coarse or badly shaped tessellations do worse.
"""

from __future__ import annotations

import enum
import inspect
import math
import sys
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import scipy.linalg
import scipy.sparse
import trimesh

from jaxgrasp import data
from jaxgrasp.core.errors import FieldError
from jaxgrasp.core.types import pytree_dataclass, static_field
from jaxgrasp.robot import mesh_grid, point_cloud, quadric, triangles
from jaxgrasp.runtime import array_cache

Array = Any

SHIPPED_OBJECTS_DIR = data.path("objects")
MESH_SUFFIXES = (".stl", ".obj", ".ply")
AXES = ("x", "y", "z")
DEFAULT_AXIS = "y"

# Mesh edges whose faces' normals differ by more than this [rad] are sharp
# edges: curvature radius 0 on them, and curvature patches do not cross them.
SHARP_EDGE_ANGLE = math.radians(30.0)
# A surface point within EDGE_TOL x bounding radius of a sharp edge is on it.
EDGE_TOL = 1e-6
# A mesh query point within SURFACE_TOL x bounding radius of the surface is on
# it: its normal is the pseudo-normal there, not the direction of rounding noise.
SURFACE_TOL = 1e-12
# Curvature radii above FLAT_RADIUS x bounding radius are reported as inf.
FLAT_RADIUS = 1e6
# Face-rings (across smooth edges) whose vertices a face's curvature fit uses.
CURVATURE_RINGS = 2
# Faces with area below AREA_TOL x bounding radius^2 count as zero-area, and
# volumes below VOLUME_TOL x bounding radius^3 as zero.
AREA_TOL = 1e-12
VOLUME_TOL = 1e-9
# Mesh queries: "exact" brute force, "grid" (mesh_grid), or "auto": the grid
# from GRID_MIN_FACES faces on; the pre-computation of meshes of
# CACHE_MIN_FACES faces or more is kept on disk (keyed by the mesh, the
# precision and the source of the modules that compute it).
QUERIES = ("auto", "exact", "grid")
GRID_MIN_FACES = 10_000
CACHE_MIN_FACES = 10_000
# Faces whose curvature is fitted at once (bounds the fit's memory).
CURVATURE_CHUNK = 65_536
# Sides of the convex prism that stands in for a cylinder in MJCF.
PRISM_SECTIONS = 64
DEFAULT_DENSITY = 1000.0  # [kg/m^3]


class ObjectError(FieldError):
    """An object spec, dimension or mesh that cannot be used.

    `field` names what is wrong ("object.r", "object.mesh", ...); str() reads
    "<field>: <message>", the message saying what was expected.
    """


class ObjectKind(str, enum.Enum):
    SPHERE = "sphere"
    BOX = "box"
    CYLINDER = "cylinder"
    CAPSULE = "capsule"
    MESH = "mesh"
    CLOUD = "cloud"


@pytree_dataclass
class MeshData:
    """A closed triangle mesh and what the JAX queries precompute from it.

    For V vertices and F faces; corner k of a face is faces[f, k], its edge k
    runs from corner k to corner (k + 1) % 3:
      vertices (V, 3) [m]; faces (F, 3) int, counter-clockwise seen from outside;
      triangles (F, 3, 3) [m] corner positions, vertices[faces];
      face_normals (F, 3) outward unit normals; face_areas (F,) [m^2];
      edge_normals (F, 3, 3) [f, k]: unit pseudo-normal of edge k (sum of the
        normals of the two faces that share it);
      vertex_normals (F, 3, 3) [f, k]: unit angle-weighted pseudo-normal of corner k;
      sharp_edges (F, 3) bool: edge k's dihedral angle exceeds SHARP_EDGE_ANGLE;
      sharp_vertices (F, 3) bool: corner k touches a sharp edge;
      face_curvature_radius (F,) [m]: smallest curvature radius fitted around
        the face, inf where flat;
      bounding_radius () [m]: largest vertex distance from the origin;
      grid: a `mesh_grid.NearestGrid` that finds each query's nearest face at a
        cost independent of F, or None for the exact brute force.
    """

    vertices: Array
    faces: Array
    triangles: Array
    face_normals: Array
    face_areas: Array
    edge_normals: Array
    vertex_normals: Array
    sharp_edges: Array
    sharp_vertices: Array
    face_curvature_radius: Array
    bounding_radius: Array
    grid: mesh_grid.NearestGrid | None = None

    @property
    def num_faces(self) -> int:
        return self.faces.shape[-2]


@pytree_dataclass
class GraspObject:
    """A grasped object in its own frame (origin at the estimated CM).

    kind (static): which shape; dims: its dimensions [m] (module docstring:
    sphere (r,), box (x, y, z) full lengths, cylinder (r, h) full length,
    capsule (r, h) straight-segment length, mesh and cloud (0,)); mesh:
    `MeshData` for meshes, else None; axis (static): 0, 1, 2 for a cylinder's
    or capsule's axis x, y, z (ignored by the other kinds); cloud:
    `point_cloud.CloudData` for point clouds, else None. Build with `sphere`, `box`, `cylinder`, `capsule`, `load_mesh`,
    `from_trimesh`, `from_point_cloud` or `parse_object_spec`.
    """

    kind: ObjectKind = static_field()
    dims: Array
    mesh: MeshData | None = None
    axis: int = static_field(default=1)
    cloud: point_cloud.CloudData | None = None


class SurfaceQuery(NamedTuple):
    """The surface seen from one point: signed distance [m] (negative inside),
    closest surface point (3,) [m], outward unit normal there (3,)."""

    distance: Array
    point: Array
    normal: Array


class MJCFFragments(NamedTuple):
    """MJCF text for one object: `asset` holds the <mesh> elements to put in
    <asset> ("" when none are needed), `body` the <body> for <worldbody>."""

    asset: str
    body: str


# ---------------------------------------------------------------------------
# Construction and validation of primitives


def _shown(value) -> str:
    return value if isinstance(value, str) and value else repr(value)


def _positive(key: str, value) -> float:
    """value as a finite positive float, else ObjectError naming object.<key>."""
    try:
        number = float(value)
    except (TypeError, ValueError):
        number = math.nan
    if not (math.isfinite(number) and number > 0.0):
        raise ObjectError(f"object.{key}", f"expected a positive number, got {_shown(value)}")
    return number


def _axis_index(axis) -> int:
    name = str(axis).strip().lower()
    if name not in AXES:
        raise ObjectError("object.axis", f"expected one of {', '.join(AXES)}, got {_shown(axis)}")
    return AXES.index(name)


def _primitive(kind: ObjectKind, values, axis: int = 1) -> GraspObject:
    return GraspObject(kind=kind, dims=jnp.asarray(values, dtype=float), axis=axis)


def sphere(r) -> GraspObject:
    """A sphere of radius r [m] centred at the origin."""
    return _primitive(ObjectKind.SPHERE, [_positive("r", r)])


def box(x, y, z) -> GraspObject:
    """A box of full edge lengths x, y, z [m] along the frame axes, centred."""
    return _primitive(ObjectKind.BOX, [_positive("x", x), _positive("y", y), _positive("z", z)])


def cylinder(r, h, axis=DEFAULT_AXIS) -> GraspObject:
    """A solid cylinder of radius r and full length h [m] along `axis`, centred."""
    return _primitive(ObjectKind.CYLINDER, [_positive("r", r), _positive("h", h)],
                      axis=_axis_index(axis))


def capsule(r, h, axis=DEFAULT_AXIS) -> GraspObject:
    """A capsule: the points within r [m] of the segment of length h [m]
    (between the hemisphere centres) along `axis`, centred at the origin."""
    return _primitive(ObjectKind.CAPSULE, [_positive("r", r), _positive("h", h)],
                      axis=_axis_index(axis))


PRIMITIVES = {"sphere": sphere, "box": box, "cylinder": cylinder, "capsule": capsule}


# ---------------------------------------------------------------------------
# Meshes: loading, validation and load-time precomputation (numpy)


def _resolve_mesh_path(path) -> Path:
    """path as given (relative to the working directory), else a file of the
    shipped objects folder (jaxgrasp/data/objects: `egg.stl`)."""
    candidate = Path(path).expanduser()
    if candidate.is_file():
        return candidate
    if not candidate.is_absolute() and (SHIPPED_OBJECTS_DIR / candidate).is_file():
        return SHIPPED_OBJECTS_DIR / candidate
    raise ObjectError("object.mesh", f"mesh file '{path}' not found (looked in the working "
                      f"directory and in the shipped objects, {SHIPPED_OBJECTS_DIR})")


def load_mesh(path, query: str = "auto") -> GraspObject:
    """An object from an OBJ, STL or PLY file (metres, origin at the CM).

    A relative path is tried from the working directory, then from the
    shipped objects. Vertices are merged (STL stores none shared); the mesh
    must pass `from_trimesh`'s checks. query: "auto", "exact" or "grid"
    (`from_trimesh`).
    """
    import trimesh  # here, not at import: 0.35 s that most commands never use
    resolved = _resolve_mesh_path(path)
    if resolved.suffix.lower() not in MESH_SUFFIXES:
        raise ObjectError("object.mesh", f"mesh '{path}' has an unsupported format; "
                          f"expected a file ending {', '.join(MESH_SUFFIXES)}")
    try:
        mesh = trimesh.load(resolved, force="mesh", process=True)
    except Exception as error:  # trimesh raises many types on bad files
        raise ObjectError("object.mesh", f"cannot read mesh '{path}': {error}") from error
    return from_trimesh(mesh, source=str(path), query=query)


def _check_mesh(mesh: trimesh.Trimesh, label: str) -> None:
    """Raise ObjectError unless mesh is a closed, outward, non-degenerate surface."""
    def fail(message):
        raise ObjectError("object.mesh", f"mesh '{label}' {message}")

    if len(mesh.faces) == 0 or len(mesh.vertices) == 0:
        fail("is empty (no faces); a closed surface is required")
    if not np.all(np.isfinite(mesh.vertices)):
        fail("has non-finite vertex coordinates")
    scale = float(np.max(np.linalg.norm(mesh.vertices, axis=1)))
    degenerate = int(np.sum(mesh.area_faces <= AREA_TOL * max(scale, 1e-300) ** 2))
    if degenerate:
        fail(f"has {degenerate} degenerate (zero-area) faces; remove them, e.g. with "
             "trimesh's mesh.update_faces(mesh.nondegenerate_faces())")
    edge_uses = np.unique(mesh.edges_sorted, axis=0, return_counts=True)[1]
    open_edges, shared_edges = int(np.sum(edge_uses == 1)), int(np.sum(edge_uses > 2))
    if open_edges or shared_edges:
        detail = ", ".join(text for count, text in (
            (open_edges, f"{open_edges} open edges"),
            (shared_edges, f"{shared_edges} edges shared by more than two faces")) if count)
        fail(f"is not watertight ({detail}); a closed surface is required")
    if not mesh.is_winding_consistent:
        fail("has inconsistently oriented faces; every face must wind counter-clockwise "
             "seen from outside (trimesh: mesh.fix_normals())")
    with np.errstate(divide="ignore", invalid="ignore"):  # trimesh divides by the volume
        volume = float(mesh.volume)
    if abs(volume) <= VOLUME_TOL * scale ** 3:
        fail(f"encloses zero volume ({volume:.3g} m^3); a solid is required")
    if volume < 0.0:
        fail(f"has inward-facing faces (volume {volume:.3g} m^3); flip them "
             "(trimesh: mesh.invert())")


def _edge_data(mesh: trimesh.Trimesh):
    """Per face edge (F, 3): pseudo-normal (F, 3, 3), dihedral angle (F, 3)
    [rad], and the index of the face across it (F, 3)."""
    import trimesh
    num_faces = len(mesh.faces)
    # mesh.edges[3 f + k] is edge k of face f; a watertight mesh pairs them all.
    pairs = trimesh.grouping.group_rows(mesh.edges_sorted, require_count=2)
    first, second = pairs[:, 0], pairs[:, 1]
    normals = mesh.face_normals
    summed = normals[first // 3] + normals[second // 3]
    angle = np.arccos(np.clip(np.sum(normals[first // 3] * normals[second // 3], axis=1), -1, 1))
    edge_normals = np.empty((3 * num_faces, 3))
    edge_angles = np.empty(3 * num_faces)
    neighbour = np.empty(3 * num_faces, dtype=int)
    length = np.linalg.norm(summed, axis=1, keepdims=True)
    for here, there in ((first, second), (second, first)):
        # a knife edge (opposite normals) falls back to each face's own normal
        edge_normals[here] = np.where(length > 0, summed / np.maximum(length, 1e-300),
                                      normals[here // 3])
        edge_angles[here] = angle
        neighbour[here] = there // 3
    return (edge_normals.reshape(num_faces, 3, 3), edge_angles.reshape(num_faces, 3),
            neighbour.reshape(num_faces, 3))


def _vertex_pseudo_normals(mesh: trimesh.Trimesh) -> np.ndarray:
    """Angle-weighted vertex normals (V, 3)."""
    summed = np.zeros((len(mesh.vertices), 3))
    weighted = mesh.face_angles[:, :, None] * mesh.face_normals[:, None, :]
    np.add.at(summed, mesh.faces, weighted)
    return quadric.unit(summed)


def _patch_vertices(faces: np.ndarray, neighbour: np.ndarray, smooth: np.ndarray,
                    num_vertices: int, rings: int) -> scipy.sparse.csr_matrix:
    """(F, V) pattern: the vertices of the faces within `rings` steps of each
    face, stepping across smooth edges only."""
    import scipy.sparse
    num_faces = len(faces)
    rows = np.repeat(np.arange(num_faces), 3)[smooth.ravel()]
    step = scipy.sparse.csr_matrix((np.ones(len(rows)), (rows, neighbour.ravel()[smooth.ravel()])),
                                   shape=(num_faces, num_faces))
    step = step + scipy.sparse.identity(num_faces, format="csr")
    reach = scipy.sparse.identity(num_faces, format="csr")
    for _ in range(rings):
        reach = (reach @ step).astype(bool).astype(float)
    incidence = scipy.sparse.csr_matrix(
        (np.ones(faces.size), (np.repeat(np.arange(num_faces), 3), faces.ravel())),
        shape=(num_faces, num_vertices))
    return (reach @ incidence).astype(bool).tocsr()


def _padded_rows(pattern: scipy.sparse.csr_matrix):
    """The column indices of each row of a sparse pattern, padded: (rows, m)
    int and the (rows, m) mask of real entries."""
    counts = np.diff(pattern.indptr)
    mask = np.arange(counts.max()) < counts[:, None]
    indices = np.zeros(mask.shape, dtype=int)
    indices[mask] = pattern.indices
    return indices, mask


def _face_curvature_radii(mesh: trimesh.Trimesh, neighbour: np.ndarray, smooth: np.ndarray,
                          flat_radius: float) -> np.ndarray:
    """Per face (F,): the fitted smallest curvature radius [m], inf if flat
    (fitted CURVATURE_CHUNK faces at a time, so that large meshes fit in memory)."""
    patches = _patch_vertices(np.asarray(mesh.faces), neighbour, smooth, len(mesh.vertices),
                              CURVATURE_RINGS)
    frames, centres = quadric.frames(mesh.face_normals), mesh.triangles_center
    largest = np.empty(len(mesh.faces))
    for start in range(0, len(mesh.faces), CURVATURE_CHUNK):
        rows = slice(start, start + CURVATURE_CHUNK)
        members, mask = _padded_rows(patches[rows])
        offsets = mesh.vertices[members] - centres[rows, None, :]
        local = np.einsum("fij,fmj->fmi", frames[rows], offsets)
        largest[rows] = np.max(np.abs(quadric.principal_curvatures(local, mask)), axis=1)
    with np.errstate(divide="ignore"):
        radii = 1.0 / largest
    return np.where(radii > flat_radius, np.inf, radii)


def _mesh_arrays(mesh: trimesh.Trimesh, label: str, grid: bool) -> dict[str, np.ndarray]:
    """Everything the queries pre-compute from a mesh (numpy), after its checks;
    with grid, the nearest-face grid's arrays too (prefixed "grid_")."""
    _check_mesh(mesh, label)
    vertices = np.asarray(mesh.vertices, dtype=float)
    faces = np.asarray(mesh.faces, dtype=np.int64)
    bounding_radius = float(np.max(np.linalg.norm(vertices, axis=1)))
    edge_normals, edge_angles, neighbour = _edge_data(mesh)
    sharp_edges = edge_angles > SHARP_EDGE_ANGLE
    sharp_vertex = np.zeros(len(vertices), dtype=bool)
    sharp_vertex[mesh.edges[sharp_edges.ravel()].ravel()] = True
    arrays = {
        "vertices": vertices, "faces": faces, "face_normals": np.asarray(mesh.face_normals),
        "face_areas": np.asarray(mesh.area_faces), "edge_normals": edge_normals,
        "vertex_normals": _vertex_pseudo_normals(mesh)[faces], "sharp_edges": sharp_edges,
        "sharp_vertices": sharp_vertex[faces],
        "face_curvature_radius": _face_curvature_radii(mesh, neighbour, ~sharp_edges,
                                                       FLAT_RADIUS * bounding_radius),
        "bounding_radius": np.asarray(bounding_radius)}
    if grid:
        built = mesh_grid.build(vertices, faces)
        arrays.update({f"grid_{name}": value for name, value in built.items()})
    return arrays


def _precomputation_source() -> str:
    """What the pre-computed mesh arrays depend on besides the mesh: the source
    of the modules that compute them (their constants included)."""
    return "".join(inspect.getsource(module) for module in (
        sys.modules[__name__], mesh_grid, quadric, triangles))


def from_trimesh(mesh: trimesh.Trimesh, source: str = "<trimesh>",
                 query: str = "auto") -> GraspObject:
    """An object from a trimesh mesh (metres, its frame = the object frame).

    query: "exact" (brute force over all faces), "grid" (the nearest-face grid
    of `mesh_grid`: cost independent of the face count, within its stated
    error bound) or "auto" (the grid from GRID_MIN_FACES faces on). Meshes of
    CACHE_MIN_FACES faces or more keep their pre-computation on disk under a
    hash of their vertices and faces, the float precision and the source of
    the modules that compute it (`runtime.array_cache`), so that a second
    load skips it and a changed computation does not read stale arrays.

    Raises ObjectError (field "object.mesh") when the mesh is empty, has
    zero-area faces, is not watertight, is inconsistently or inward oriented,
    or encloses zero volume; field "object.query" for an unknown query. `source`
    names the mesh in messages.
    """
    if query not in QUERIES:
        raise ObjectError("object.query", f"expected one of {', '.join(QUERIES)}, "
                          f"got {_shown(query)}")
    label = Path(source).name if source else "<trimesh>"
    grid = query == "grid" or (query == "auto" and len(mesh.faces) >= GRID_MIN_FACES)

    def compute():
        return _mesh_arrays(mesh, label, grid)

    if len(mesh.faces) >= CACHE_MIN_FACES:
        key = array_cache.digest(np.asarray(mesh.vertices, dtype=float),
                                 np.asarray(mesh.faces, dtype=np.int64), grid,
                                 bool(jax.config.jax_enable_x64), _precomputation_source())
        arrays = array_cache.cached("meshes", key, compute)
    else:
        arrays = compute()
    put = jax.device_put
    face_grid = mesh_grid.from_arrays({name[5:]: value for name, value in arrays.items()
                                       if name.startswith("grid_")}) if grid else None
    faces = arrays["faces"]
    data = MeshData(
        vertices=put(arrays["vertices"]), faces=put(faces),
        triangles=put(arrays["vertices"][faces]), face_normals=put(arrays["face_normals"]),
        face_areas=put(arrays["face_areas"]), edge_normals=put(arrays["edge_normals"]),
        vertex_normals=put(arrays["vertex_normals"]), sharp_edges=put(arrays["sharp_edges"]),
        sharp_vertices=put(arrays["sharp_vertices"]),
        face_curvature_radius=put(arrays["face_curvature_radius"]),
        bounding_radius=put(arrays["bounding_radius"]), grid=face_grid)
    return GraspObject(kind=ObjectKind.MESH, dims=jnp.zeros(0), mesh=data)


def from_point_cloud(points, normals=None, noise: float = 0.0,
                     neighbours: int = point_cloud.DEFAULT_NEIGHBOURS,
                     viewpoint=None) -> GraspObject:
    """An object from a partial, noisy view: points (N, 3) [m] in the object
    frame, optional normals (N, 3) (else estimated), the sensor's noise
    (standard deviation [m]), the neighbours of each local fit, and the
    sensor's position [m], one (3,) or one per point (N, 3) for merged views
    (orients the normals; default: away from the cloud's centroid). `point_cloud` says how it is fitted and queried, and
    `position_bound` gives the contact-position bound P_max it implies.
    Raises ObjectError naming the field ("object.points", ...)."""
    try:
        arrays = point_cloud.fit(points, normals, noise, neighbours, viewpoint)
    except point_cloud.CloudError as error:
        raise ObjectError(f"object.{error.field}", error.message) from error
    return GraspObject(kind=ObjectKind.CLOUD, dims=jnp.zeros(0),
                       cloud=point_cloud.from_arrays(arrays))


# ---------------------------------------------------------------------------
# Specs


def shipped_objects() -> dict[str, Path]:
    """The meshes shipped in jaxgrasp/data/objects/, by name (file stem)."""
    if not SHIPPED_OBJECTS_DIR.is_dir():
        return {}
    return {path.stem: path for path in sorted(SHIPPED_OBJECTS_DIR.iterdir())
            if path.suffix.lower() in MESH_SUFFIXES}


def _spec_help() -> str:
    names = ", ".join(shipped_objects()) or "none"
    return ("expected cylinder:r=R,h=H[,axis=y], box:x=X,y=Y,z=Z, sphere:r=R, "
            "capsule:r=R,h=H[,axis=y], mesh:path=FILE[,query=auto|exact|grid], a path ending "
            f"{'/'.join(MESH_SUFFIXES)}, or a shipped object name ({names})")


def _parse_parameters(text: str) -> dict[str, str]:
    """'r=0.03,h=0.02' -> {'r': '0.03', 'h': '0.02'}."""
    parameters = {}
    for item in text.split(","):
        key, sep, value = (part.strip() for part in item.partition("="))
        if not sep or not key:
            raise ObjectError("object",
                              f"expected key=value parameters, got {_shown(item.strip())}")
        if key in parameters:
            raise ObjectError(f"object.{key}", "given twice")
        parameters[key] = value
    return parameters


def _call_with_parameters(kind: str, constructor, parameters: dict[str, str]):
    signature = inspect.signature(constructor).parameters
    required = [name for name, p in signature.items() if p.default is inspect.Parameter.empty]
    for key in parameters:
        if key not in signature:
            raise ObjectError(f"object.{key}", f"unknown parameter of {kind}; expected "
                              f"{', '.join(signature)}")
    for key in required:
        if key not in parameters:
            raise ObjectError(f"object.{key}", f"missing; {kind} needs {', '.join(required)}")
    return constructor(**parameters)


def parse_object_spec(spec: str) -> GraspObject:
    """An object from a spec string.

    "cylinder:r=0.038,h=0.025[,axis=y]", "box:x=0.05,y=0.03,z=0.02",
    "sphere:r=0.03", "capsule:r=0.02,h=0.08[,axis=y]" (metres; module
    docstring for the meaning of each dimension), "mesh:path=FILE[,query=grid]",
    a path ending .stl/.obj/.ply, or the name of a shipped mesh ("egg").
    Raises ObjectError naming the offending field.
    """
    text = str(spec).strip()
    if not text:
        raise ObjectError("object", f"empty object spec; {_spec_help()}")
    kind, sep, parameter_text = text.partition(":")
    kind = kind.strip().lower()
    if text.lower().endswith(MESH_SUFFIXES) and kind != "mesh":
        return load_mesh(text)
    if kind in PRIMITIVES or kind == "mesh":
        if not sep or not parameter_text.strip():
            raise ObjectError("object", f"'{kind}' needs parameters; {_spec_help()}")
        parameters = _parse_parameters(parameter_text)
        if kind == "mesh":
            return _call_with_parameters(kind, load_mesh, parameters)
        return _call_with_parameters(kind, PRIMITIVES[kind], parameters)
    shipped = shipped_objects()
    if not sep and text in shipped:
        return load_mesh(shipped[text])
    raise ObjectError("object", f"unknown object {_shown(text)}; {_spec_help()}")


# ---------------------------------------------------------------------------
# JAX queries: primitives


def _safe_norm(vector):
    """|vector| with a zero (not NaN) gradient at the origin."""
    squared = jnp.sum(vector * vector, axis=-1)
    positive = squared > 0.0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, squared, 1.0)), 0.0)


def _direction(vector, fallback):
    """vector / |vector|, or fallback where vector is zero, and |vector|
    (vector (..., 3), length (...))."""
    length = _safe_norm(vector)
    nonzero = (length > 0.0)[..., None]
    safe = jnp.where(nonzero, length[..., None], 1.0)
    return jnp.where(nonzero, vector / safe, fallback), length


def _axis_frame(axis: int):
    """Unit vectors (axial, radial 1, radial 2), a right-handed cyclic triple."""
    eye = jnp.eye(3)
    return eye[axis], eye[(axis + 1) % 3], eye[(axis + 2) % 3]


def _box_query(p, half) -> SurfaceQuery:
    """Surface query for the box |x_i| <= half_i in any dimension (here 2, 3)."""
    excess = jnp.abs(p) - half
    outside = jnp.max(excess) > 0.0
    sign = jnp.where(p >= 0.0, 1.0, -1.0)
    face = jax.nn.one_hot(jnp.argmax(excess), p.shape[-1], dtype=bool)
    face_normal = jnp.where(face, sign, 0.0)
    closest = jnp.where(outside, jnp.clip(p, -half, half), jnp.where(face, sign * half, p))
    normal, distance = _direction(p - closest, face_normal)
    normal = jnp.where(outside, normal, face_normal)
    return SurfaceQuery(jnp.where(outside, distance, -distance), closest, normal)


def _box_half(obj):
    return 0.5 * obj.dims


def _cylinder_query(obj, p) -> SurfaceQuery:
    """The 2-D box query in (radial, axial) coordinates, mapped back."""
    axial_unit, radial_unit, _ = _axis_frame(obj.axis)
    axial = p @ axial_unit
    radial_dir, radial = _direction(p - axial * axial_unit, radial_unit)
    radius, height = obj.dims[0], obj.dims[1]
    planar = _box_query(jnp.stack([radial, axial]), jnp.stack([radius, 0.5 * height]))

    def lift(v):
        return v[0] * radial_dir + v[1] * axial_unit

    return SurfaceQuery(planar.distance, lift(planar.point), lift(planar.normal))


def _capsule_parts(obj):
    """(radius, half segment length, axis) of a capsule; a sphere is one of length 0."""
    if obj.kind is ObjectKind.SPHERE:
        return obj.dims[0], jnp.zeros_like(obj.dims[0]), 1
    return obj.dims[0], 0.5 * obj.dims[1], obj.axis


def _capsule_query(obj, p) -> SurfaceQuery:
    radius, half_length, axis = _capsule_parts(obj)
    axial_unit, radial_unit, _ = _axis_frame(axis)
    centre = jnp.clip(p @ axial_unit, -half_length, half_length) * axial_unit
    normal, length = _direction(p - centre, radial_unit)
    return SurfaceQuery(length - radius, centre + radius * normal, normal)


# ---------------------------------------------------------------------------
# JAX queries: meshes


def _nearest_face(mesh: MeshData, p):
    """The face nearest p: through the mesh's grid where it has one, else by
    brute force over all triangles; no gradient flows through the choice."""
    if mesh.grid is not None:
        return mesh_grid.nearest_face(mesh.grid, mesh.triangles, p)
    return jnp.argmin(triangles.distances_sq(jax.lax.stop_gradient(p), mesh.triangles))


def _mesh_closest(mesh: MeshData, p):
    """(SurfaceQuery, closest face index): the nearest face, then the exact
    closest point on it and the sign from its pseudo-normal."""
    face = _nearest_face(mesh, p)
    closest, feature = triangles.closest_on_triangle(p, mesh.triangles[face])
    pseudo_normals = jnp.concatenate([mesh.face_normals[face][None], mesh.edge_normals[face],
                                      mesh.vertex_normals[face]])
    pseudo = pseudo_normals[feature]
    direction, length = _direction(p - closest, pseudo)
    sign = jnp.where((p - closest) @ pseudo < 0.0, -1.0, 1.0)
    on_surface = length <= SURFACE_TOL * mesh.bounding_radius  # direction is rounding noise
    normal = jnp.where(on_surface, pseudo, sign * direction)
    return SurfaceQuery(sign * length, closest, normal), face


def _mesh_query(obj, p) -> SurfaceQuery:
    return _mesh_closest(obj.mesh, p)[0]


_QUERIES = {
    ObjectKind.SPHERE: _capsule_query,
    ObjectKind.CAPSULE: _capsule_query,
    ObjectKind.BOX: lambda obj, p: _box_query(p, _box_half(obj)),
    ObjectKind.CYLINDER: _cylinder_query,
    ObjectKind.MESH: _mesh_query,
    ObjectKind.CLOUD: lambda obj, p: SurfaceQuery(*point_cloud.query(obj.cloud, p)),
}


def closest_point(obj: GraspObject, point) -> SurfaceQuery:
    """Signed distance [m] (negative inside), closest surface point and outward
    unit normal there for one point (3,) in the object frame; vmap for batches.

    Analytic for primitives; exact brute force over the triangles for meshes
    (module docstring). Differentiable where the distance is smooth: its
    gradient is the normal.
    """
    return _QUERIES[obj.kind](obj, jnp.asarray(point))


def signed_distance(obj: GraspObject, point):
    """Signed distance [m] of one point (3,) to the surface, negative inside."""
    return closest_point(obj, point).distance


# ---------------------------------------------------------------------------
# Curvature


def _bounding_radius(obj):
    if obj.kind is ObjectKind.MESH:
        return obj.mesh.bounding_radius
    if obj.kind is ObjectKind.CLOUD:
        return obj.cloud.bounding_radius
    if obj.kind is ObjectKind.BOX:
        return jnp.linalg.norm(_box_half(obj))
    if obj.kind is ObjectKind.CYLINDER:
        return jnp.hypot(obj.dims[0], 0.5 * obj.dims[1])
    radius, half_length, _ = _capsule_parts(obj)
    return radius + half_length


def _on_faces(coordinates, half, tol):
    """Per coordinate: does the point lie on the face |x_i| = half_i (within tol)."""
    return jnp.abs(jnp.abs(coordinates) - half) <= tol


def _mesh_curvature_radius(mesh: MeshData, p, tol):
    query, face = _mesh_closest(mesh, p)
    corners = mesh.triangles[face]
    edge_gap_sq = triangles.parts(query.point, corners[None]).edge_sq[:, 0]
    corner_gap = jnp.linalg.norm(query.point - corners, axis=1)
    on_sharp = (jnp.any(mesh.sharp_edges[face] & (edge_gap_sq <= tol ** 2))
                | jnp.any(mesh.sharp_vertices[face] & (corner_gap <= tol)))
    return jnp.where(on_sharp, 0.0, mesh.face_curvature_radius[face])


def curvature_radius(obj: GraspObject, point):
    """Smallest absolute radius of curvature [m] at the surface point closest
    to `point` (3,): inf on flat faces, 0 on sharp edges (module docstring).

    Analytic for primitives; for meshes the per-face quadric-fit estimate of
    the closest face (module docstring for method and accuracy).
    """
    point = jnp.asarray(point)
    tol = EDGE_TOL * _bounding_radius(obj)
    if obj.kind is ObjectKind.MESH:
        return _mesh_curvature_radius(obj.mesh, point, tol)
    if obj.kind is ObjectKind.CLOUD:
        return point_cloud.curvature_radius(obj.cloud, point)
    if obj.kind in (ObjectKind.SPHERE, ObjectKind.CAPSULE):
        return obj.dims[0] * jnp.ones_like(point[0])
    surface = closest_point(obj, point).point
    if obj.kind is ObjectKind.BOX:
        edge = jnp.sum(_on_faces(surface, _box_half(obj), tol)) >= 2
        return jnp.where(edge, 0.0, jnp.inf)
    axial_unit = _axis_frame(obj.axis)[0]
    axial = surface @ axial_unit
    radial = _safe_norm(surface - axial * axial_unit)
    on_cap, on_side = _on_faces(jnp.stack([axial, radial]), jnp.stack([0.5 * obj.dims[1],
                                                                       obj.dims[0]]), tol)
    return jnp.where(on_cap & on_side, 0.0, jnp.where(on_cap, jnp.inf, obj.dims[0]))


def position_bound(obj: GraspObject, point):
    """The contact-position bound [m] that the object's own uncertainty implies
    at the surface point closest to `point` (3,): a point cloud's perception
    bound (`point_cloud` module docstring); 0 for primitives and meshes, which
    are taken as exact (their P_max is the user's)."""
    if obj.kind is ObjectKind.CLOUD:
        return point_cloud.position_bound(obj.cloud, jnp.asarray(point))
    return jnp.zeros_like(jnp.asarray(point, dtype=float)[0])


# ---------------------------------------------------------------------------
# Surface sampling


def _pick(areas, u):
    """Indices i with probability areas[i] / sum(areas) (inverse CDF of u, uniform
    in [0, 1)); zero-area entries are never picked."""
    cumulative = jnp.cumsum(areas)
    index = jnp.searchsorted(cumulative, u * cumulative[-1], side="right")
    return jnp.minimum(index, areas.shape[0] - 1)


def _around_axis(axis, angle, axial_cosine):
    """Unit vectors (count, 3) at `angle` about the axis whose component along
    it is axial_cosine; uniform on the sphere for uniform angle and cosine."""
    axial_unit, radial_1, radial_2 = _axis_frame(axis)
    sine = jnp.sqrt(jnp.maximum(1.0 - axial_cosine ** 2, 0.0))[:, None]
    return (sine * (jnp.cos(angle)[:, None] * radial_1 + jnp.sin(angle)[:, None] * radial_2)
            + axial_cosine[:, None] * axial_unit)


def _sample_box(obj, key, count):
    half = _box_half(obj)
    u = jax.random.uniform(key, (count, 4))
    face_areas = 4.0 * jnp.repeat(jnp.stack([half[1] * half[2], half[0] * half[2],
                                             half[0] * half[1]]), 2)  # +x, -x, +y, ...
    face = _pick(face_areas, u[:, 0])
    on_face = jax.nn.one_hot(face // 2, 3, dtype=bool)
    sign = jnp.where(face % 2 == 0, 1.0, -1.0)[:, None]
    inner = (2.0 * u[:, 1:] - 1.0) * half
    return jnp.where(on_face, sign * half, inner), jnp.where(on_face, sign, 0.0)


def _sample_cylinder(obj, key, count):
    radius, half_height = obj.dims[0], 0.5 * obj.dims[1]
    axial_unit = _axis_frame(obj.axis)[0]
    u = jax.random.uniform(key, (count, 3))
    part = _pick(jnp.stack([4.0 * jnp.pi * radius * half_height, jnp.pi * radius ** 2,
                            jnp.pi * radius ** 2]), u[:, 0])  # side, +cap, -cap
    radial_dir = _around_axis(obj.axis, 2.0 * jnp.pi * u[:, 1], jnp.zeros(count))
    side = (part == 0)[:, None]
    cap_sign = jnp.where(part == 1, 1.0, -1.0)[:, None]
    radial = jnp.where(side, radius, radius * jnp.sqrt(u[:, 2:]))
    axial = jnp.where(side, half_height * (2.0 * u[:, 2:] - 1.0), cap_sign * half_height)
    points = radial * radial_dir + axial * axial_unit
    return points, jnp.where(side, radial_dir, cap_sign * axial_unit)


def _sample_capsule(obj, key, count):
    radius, half_length, axis = _capsule_parts(obj)
    axial_unit = _axis_frame(axis)[0]
    u = jax.random.uniform(key, (count, 3))
    side = (_pick(jnp.stack([4.0 * jnp.pi * radius * half_length, 4.0 * jnp.pi * radius ** 2]),
                  u[:, 0]) == 0)[:, None]
    angle, place = 2.0 * jnp.pi * u[:, 1], 2.0 * u[:, 2] - 1.0
    normals = _around_axis(axis, angle, jnp.where(side[:, 0], 0.0, place))
    axial = jnp.where(side, half_length * place[:, None],
                      jnp.where(place[:, None] >= 0.0, half_length, -half_length))
    return radius * normals + axial * axial_unit, normals


def _sample_mesh(obj, key, count):
    mesh = obj.mesh
    u = jax.random.uniform(key, (count, 3))
    face = _pick(mesh.face_areas, u[:, 0])
    root = jnp.sqrt(u[:, 1])
    weights = jnp.stack([1.0 - root, root * (1.0 - u[:, 2]), root * u[:, 2]], axis=1)
    points = jnp.einsum("nk,nkj->nj", weights, mesh.triangles[face])
    return points, mesh.face_normals[face]


_SAMPLERS = {
    ObjectKind.SPHERE: _sample_capsule,
    ObjectKind.CAPSULE: _sample_capsule,
    ObjectKind.BOX: _sample_box,
    ObjectKind.CYLINDER: _sample_cylinder,
    ObjectKind.MESH: _sample_mesh,
    ObjectKind.CLOUD: lambda obj, key, count: point_cloud.sample(obj.cloud, key, count),
}


def sample_surface(obj: GraspObject, key, n: int):
    """n surface points (n, 3) [m], uniform by area, and their outward unit
    normals (n, 3). key: a jax.random key; n static (jit with static_argnums)."""
    return _SAMPLERS[obj.kind](obj, key, n)


# ---------------------------------------------------------------------------
# Export: trimesh and MJCF


def to_trimesh(obj: GraspObject, sections: int = PRISM_SECTIONS) -> trimesh.Trimesh:
    """The object as a trimesh mesh in the object frame: a mesh as loaded;
    primitives as polygonal approximations with vertices on the surface
    (`sections` around a cylinder's or capsule's axis; a sphere is an
    icosphere of 642 vertices)."""
    import trimesh
    if obj.kind is ObjectKind.CLOUD:
        raise ObjectError("object", "a point cloud has no surface mesh to export; simulate "
                          "the object it was seen from")
    dims = [float(d) for d in np.asarray(obj.dims)]
    if obj.kind is ObjectKind.MESH:
        return trimesh.Trimesh(np.asarray(obj.mesh.vertices), np.asarray(obj.mesh.faces),
                               process=False)
    if obj.kind is ObjectKind.SPHERE:
        return trimesh.creation.icosphere(subdivisions=3, radius=dims[0])
    if obj.kind is ObjectKind.BOX:
        return trimesh.creation.box(extents=dims)
    along_axis = trimesh.geometry.align_vectors([0.0, 0.0, 1.0], np.eye(3)[obj.axis])
    if obj.kind is ObjectKind.CYLINDER:
        return trimesh.creation.cylinder(radius=dims[0], height=dims[1], sections=sections,
                                         transform=along_axis)
    return trimesh.creation.capsule(height=dims[1], radius=dims[0], count=[sections, sections],
                                    transform=along_axis)


def _numbers(values) -> str:
    return " ".join(repr(float(v)) for v in np.ravel(values))


def _mesh_asset(name: str, mesh: trimesh.Trimesh) -> ET.Element:
    """A <mesh> asset with the vertices and faces inline."""
    return ET.Element("mesh", name=name, vertex=_numbers(mesh.vertices),
                      face=" ".join(str(int(i)) for i in np.ravel(mesh.faces)),
                      inertia="exact")


def _geom_shape(obj: GraspObject, mesh_name: str, sections: int) -> dict[str, str]:
    """The type/size attributes of the object's <geom>."""
    dims = np.asarray(obj.dims, dtype=float)
    if obj.kind is ObjectKind.CYLINDER and sections == 0:
        end = 0.5 * dims[1] * np.eye(3)[obj.axis]
        return {"type": "cylinder", "size": _numbers(dims[:1]),
                "fromto": _numbers(np.concatenate([-end, end]))}
    if obj.kind is ObjectKind.SPHERE:
        return {"type": "sphere", "size": _numbers(dims[:1])}
    if obj.kind is ObjectKind.BOX:
        return {"type": "box", "size": _numbers(0.5 * dims)}
    if obj.kind is ObjectKind.CAPSULE:
        end = 0.5 * dims[1] * np.eye(3)[obj.axis]
        return {"type": "capsule", "size": _numbers(dims[:1]),
                "fromto": _numbers(np.concatenate([-end, end]))}
    return {"type": "mesh", "mesh": mesh_name}


def to_mjcf(obj: GraspObject, name: str = "object", pos=(0.0, 0.0, 0.0),
            quat=(1.0, 0.0, 0.0, 0.0), mass=None, density=DEFAULT_DENSITY,
            freejoint: bool = True, sections: int = PRISM_SECTIONS,
            geom_attributes: dict[str, str] | None = None) -> MJCFFragments:
    """MJCF text for the object: a body named `name` at pos [m], quat (w, x,
    y, z), whose origin is the object frame, with one geom and (optionally) a
    freejoint named f"{name}_joint".

    Spheres, boxes and capsules become MuJoCo geoms of those types. A
    cylinder becomes a convex prism mesh of `sections` sides with its vertices
    on the cylinder (MJX's cylinder collisions are approximate), or with
    sections=0 MuJoCo's cylinder primitive (the form MJX collides best: its
    sphere-cylinder test is a distance-function optimisation, while a prism's
    caps of more than 20 vertices are outside MJX's convex collider); a mesh
    becomes a mesh asset, vertices and faces inline (MuJoCo collides with its
    convex hull). Mass: `mass` [kg] if given, else `density` [kg/m^3] times
    the geom's volume. geom_attributes (e.g. {"friction": "0.5 0.005 0.0001"})
    are added to the geom.
    """
    if obj.kind is ObjectKind.CLOUD:
        to_trimesh(obj)  # raises: a cloud has no mesh to collide with
    if mass is not None:
        _positive("mass", mass)
    _positive("density", density)
    mesh_name = f"{name}_mesh"
    assets = []
    if obj.kind is ObjectKind.MESH or (obj.kind is ObjectKind.CYLINDER and sections):
        assets.append(_mesh_asset(mesh_name, to_trimesh(obj, sections)))
    body = ET.Element("body", name=name, pos=_numbers(pos), quat=_numbers(quat))
    if freejoint:
        ET.SubElement(body, "freejoint", name=f"{name}_joint")
    inertial = ({"mass": repr(float(mass))} if mass is not None
                else {"density": repr(float(density))})
    ET.SubElement(body, "geom", name=f"{name}_geom", **_geom_shape(obj, mesh_name, sections), **inertial,
                  **(geom_attributes or {}))
    return MJCFFragments(asset="\n".join(ET.tostring(a, encoding="unicode") for a in assets),
                         body=ET.tostring(body, encoding="unicode"))
