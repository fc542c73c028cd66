"""A grid of nearest faces: mesh queries at a cost independent of the face count.

The exact mesh query tests every triangle (`objects` module docstring): O(F)
per point, fine for the few thousand faces of a modelled object, 40 times
slower on a scan of 10^5. For large meshes `build` pre-computes, once per
mesh (numpy and one jitted kernel; `objects.from_trimesh` keeps the result on
disk under the mesh's hash):

- a regular grid of spacing h over the mesh's bounding box grown by a margin:
  h = max(the median edge length, the longest side / MAX_CELLS), so that the
  grid holds at most about MAX_CELLS^3 points however fine the mesh;
- for every grid point within BAND = sqrt(3) h of the surface, the index of
  its nearest face, exactly: each face is rasterised onto the grid points of
  its bounding box grown by BAND, and the smallest distance kept per point
  (a grid point within BAND of the surface lies in its nearest face's grown
  box, so it is found);
- beyond the band, the nearest (by exact distance) of the FAR_CANDIDATES
  faces whose centroids are nearest (scipy's KD-tree): for points away from
  the surface, such as fingertip centres a tip radius off it (not exact
  there: a face can be nearer than all of these);
- per face, the faces the walk may step to: the three across its edges and,
  around each corner, up to FAN_FACES faces of the vertex's fan (the whole
  ring on regular meshes; a bounded, evenly spread part of it around a
  vertex of high degree).

A query (`nearest_face`, one point p, vmapped outside) takes the faces of
the eight corners of p's cell (p clamped into the grid), keeps the one
nearest p, then walks WALK_STEPS steps to a face of the current one's
(capped) vertex ring nearer p while there is one. The caller then computes
the closest point on that face
exactly, as the brute force does on its argmin: the point returned always
lies on a real face, with that face's normal, pseudo-normals and curvature.
Cost: at most 8 + 24 WALK_STEPS = 392 point-triangle tests, whatever F.

Error bound. Let d(p) be the distance to the mesh and d^(p) >= d(p) the
distance to the face found. For a corner c of p's cell whose nearest face f_c
is exact, d^(p) <= dist(p, f_c) <= d(c) + |p - c| <= d(p) + 2 |p - c|, so
d^(p) - d(p) <= 2 min_c |p - c| <= sqrt(3) h wherever p's nearest corner lies
in the band, which holds for every p within sqrt(3) h / 2 of the surface (all
contacts, and fingertips near them). The walk only lowers d^. Measured on
smooth generated meshes (tests/test_mesh_grid.py) the face found is the
exact one for nearly every query and the distance error is orders below the
bound; `docs/hands-and-objects.md` gives the numbers. Where two faces are
equally near, either may be returned (their distances agree).
"""

from __future__ import annotations

import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxgrasp.core.types import pytree_dataclass, static_field
from jaxgrasp.robot import triangles

Array = Any

MAX_CELLS = 160            # grid points along the longest side, at most (about)
WALK_STEPS = 16            # greedy steps over vertex rings after the corner pick
FAN_FACES = 7              # faces per corner's fan the walk may step to (the ring, capped)
BAND_CELLS = math.sqrt(3)  # exact nearest faces within BAND_CELLS x h of the surface
MARGIN_CELLS = 4           # the grid extends this many cells beyond the bounding box
PAIRS_PER_CHUNK = 1 << 20  # face x grid-point pairs per call of the rasterising kernel
FAR_CANDIDATES = 16        # faces by nearest centroid tested for each grid point beyond the band
FAR_CHUNK = 1 << 16        # grid points per call of that test


@pytree_dataclass
class NearestGrid:
    """Nearest elements on a grid (module docstring): the faces of a mesh of F
    faces, or the samples of a point cloud (`point_cloud`).

    origin (3,) [m] the grid point (0, 0, 0); spacing () [m] h; nearest
    (nx, ny, nz) int32 the nearest element (for a mesh: exact within the
    band) of each grid point; neighbours (F, k) int32 the elements the walk
    may step to from each (a face: its vertex ring; a sample: its nearest
    neighbours). steps (static): the walk's length.
    """

    origin: Array
    spacing: Array
    nearest: Array
    neighbours: Array
    steps: int = static_field(default=WALK_STEPS)


def spacing_for(vertices: np.ndarray, faces: np.ndarray, max_cells: int = MAX_CELLS) -> float:
    """h = max(median edge length, longest bounding-box side / max_cells) [m]."""
    corners = vertices[faces]
    edges = np.linalg.norm(corners - np.roll(corners, -1, axis=1), axis=2)
    side = float(np.max(np.ptp(vertices, axis=0)))
    return max(float(np.median(edges)), side / max_cells)


@jax.jit
def _pair_distances(tri, lo, hi, offsets, origin, spacing):
    """Distances (C, S) from each face tri[c] (C, 3, 3) to the grid points lo[c] +
    offsets (S, 3) [cells], inf where a point lies beyond hi[c]; and those cells."""
    cells = lo[:, None, :] + offsets[None]
    inside = jnp.all(cells <= hi[:, None, :], axis=-1)
    points = origin + cells * spacing

    def per_face(triangle, face_points):
        return jax.vmap(lambda p: triangles.distances_sq(p, triangle[None])[0])(face_points)

    distance = jnp.sqrt(jax.vmap(per_face)(tri, points))
    return jnp.where(inside, distance, jnp.inf), cells


def _rasterise(tri: np.ndarray, origin: np.ndarray, spacing: float, shape, band: float):
    """Per grid point (flat index): the smallest distance to a face within the
    band and that face (int64 key: float32 distance bits << 32 | face), or
    the largest int64 where no face's grown box reaches it."""
    lo = np.maximum(np.ceil((tri.min(axis=1) - band - origin) / spacing), 0).astype(np.int32)
    hi = np.minimum(np.floor((tri.max(axis=1) + band - origin) / spacing),
                    np.asarray(shape) - 1).astype(np.int32)
    keys = np.full(int(np.prod(shape)), np.iinfo(np.int64).max, dtype=np.int64)
    span = (hi - lo + 1).max(axis=1)
    size = np.maximum(2 ** np.ceil(np.log2(np.maximum(span, 1))), 1).astype(int)
    strides = np.array([shape[1] * shape[2], shape[2], 1])
    for side in np.unique(size):
        members = np.flatnonzero(size == side)
        grid = np.arange(side)
        offsets = np.stack(np.meshgrid(grid, grid, grid, indexing="ij"), -1).reshape(-1, 3)
        chunk = max(1, PAIRS_PER_CHUNK // len(offsets))
        chunk = min(chunk, 1 << int(math.ceil(math.log2(len(members)))))
        for start in range(0, len(members), chunk):
            part = members[start:start + chunk]
            padded = np.concatenate([part, np.full(chunk - len(part), part[0])])
            distance, cells = jax.device_get(_pair_distances(
                tri[padded], lo[padded], hi[padded], offsets, origin, spacing))
            distance = np.asarray(distance, dtype=np.float32)
            near = distance <= band
            bits = distance[near].view(np.int32).astype(np.int64)
            face = np.broadcast_to(padded[:, None], distance.shape)[near]
            np.minimum.at(keys, cells[near] @ strides, (bits << 32) | face)
    return keys


def edge_neighbours(faces: np.ndarray) -> np.ndarray:
    """(F, 3) the face across each edge of each face (a closed mesh pairs them)."""
    faces = np.asarray(faces, dtype=np.int64)
    edges = np.sort(np.stack([faces, np.roll(faces, -1, axis=1)], axis=2).reshape(-1, 2), axis=1)
    order = np.lexsort((edges[:, 1], edges[:, 0]))
    first, second = order[0::2], order[1::2]
    across = np.empty(len(edges), dtype=np.int64)
    across[first], across[second] = second // 3, first // 3
    return across.reshape(-1, 3)


def walk_neighbours(faces: np.ndarray, num_vertices: int) -> np.ndarray:
    """(F, 3 + 3 FAN_FACES) int32: the three faces across each face's edges,
    then, around each of its corners, up to FAN_FACES faces of that vertex's
    fan spread evenly over it (all of it where the degree is FAN_FACES or
    less), so that the ring is covered on regular meshes and the width stays
    bounded however high a vertex's degree (a cylinder cap's centre)."""
    faces = np.asarray(faces, dtype=np.int64)
    corner_vertex = faces.ravel()
    order = np.argsort(corner_vertex, kind="stable")
    start = np.searchsorted(corner_vertex[order], np.arange(num_vertices + 1))
    degree = np.diff(start)
    # FAN_FACES picks per vertex, evenly over its fan (repeats where smaller).
    picks = (np.arange(FAN_FACES)[None, :] * degree[:, None]) // FAN_FACES
    fan = order[start[:-1, None] + picks] // 3  # (V, FAN_FACES)
    rings = fan[faces].reshape(len(faces), 3 * FAN_FACES)
    return np.concatenate([edge_neighbours(faces), rings], axis=1).astype(np.int32)


@jax.jit
def _nearest_of(tri, candidates, points):
    """For each point, the candidate face (of candidates (M, k)) nearest it."""
    def one(p, faces):
        return faces[jnp.argmin(triangles.distances_sq(p, tri[faces]))]
    return jax.vmap(one)(points, candidates)


def _nearest_of_near_centroids(tri: np.ndarray, points: np.ndarray) -> np.ndarray:
    """For points away from the surface: the nearest of the FAR_CANDIDATES faces
    whose centroids are nearest (scipy's KD-tree), by exact distance."""
    import scipy.spatial

    count = min(FAR_CANDIDATES, len(tri))
    candidates = scipy.spatial.cKDTree(tri.mean(axis=1)).query(points, count, workers=-1)[1]
    candidates = candidates.reshape(len(points), count)
    out = np.empty(len(points), dtype=np.int32)
    device_tri = jnp.asarray(tri)
    for start in range(0, len(points), FAR_CHUNK):
        part = slice(start, start + FAR_CHUNK)
        size = len(points[part])
        pad = FAR_CHUNK - size
        chosen = _nearest_of(device_tri,
                             jnp.asarray(np.pad(candidates[part], ((0, pad), (0, 0)), mode="edge")),
                             jnp.asarray(np.pad(points[part], ((0, pad), (0, 0)), mode="edge")))
        out[part] = np.asarray(chosen)[:size]
    return out


def build(vertices, faces, max_cells: int = MAX_CELLS) -> dict[str, np.ndarray]:
    """The pre-computation of the module docstring, as numpy arrays (origin,
    spacing, nearest, neighbours) for `from_arrays`; vertices (V, 3) [m],
    faces (F, 3)."""
    import scipy.spatial

    vertices = np.asarray(vertices, dtype=float)
    faces = np.asarray(faces, dtype=np.int64)
    spacing = spacing_for(vertices, faces, max_cells)
    band = BAND_CELLS * spacing
    origin = vertices.min(axis=0) - (band + MARGIN_CELLS * spacing)
    upper = vertices.max(axis=0) + (band + MARGIN_CELLS * spacing)
    shape = tuple(int(n) for n in np.ceil((upper - origin) / spacing).astype(int) + 1)
    keys = _rasterise(vertices[faces], origin, spacing, shape, band).reshape(shape)
    in_band = keys != np.iinfo(np.int64).max
    nearest = (keys & 0xFFFFFFFF).astype(np.int32)
    if not np.all(in_band):
        far = np.flatnonzero(~in_band.ravel())
        points = origin + np.stack(np.unravel_index(far, shape), axis=1) * spacing
        nearest.ravel()[far] = _nearest_of_near_centroids(vertices[faces], points)
    return {"origin": origin, "spacing": np.asarray(spacing), "nearest": nearest,
            "neighbours": walk_neighbours(faces, len(vertices))}


def from_arrays(arrays: dict) -> NearestGrid:
    """A NearestGrid (device arrays) from `build`'s (or `point_cloud`'s) numpy arrays."""
    put = jax.device_put
    return NearestGrid(origin=put(np.asarray(arrays["origin"], dtype=float)),
                    spacing=put(np.asarray(arrays["spacing"], dtype=float)),
                    nearest=put(np.asarray(arrays["nearest"], dtype=np.int32)),
                    neighbours=put(np.asarray(arrays["neighbours"], dtype=np.int32)))


def nearest(grid: NearestGrid, distances_sq, p):
    """The element nearest the point p (3,) through the grid: the nearest of
    the eight corners' elements, then the walk over `grid.neighbours` (module
    docstring). distances_sq(indices) gives the squared distances (m,) from p
    to the elements `indices` (m,). No gradient flows through the choice."""
    p = jax.lax.stop_gradient(p)
    shape = jnp.asarray(grid.nearest.shape)
    cell = jnp.clip(jnp.floor((p - grid.origin) / grid.spacing).astype(jnp.int32), 0, shape - 2)
    corner = cell + jnp.asarray(np.indices((2, 2, 2)).reshape(3, -1).T, dtype=jnp.int32)
    candidates = grid.nearest[corner[:, 0], corner[:, 1], corner[:, 2]]
    distance_sq = distances_sq(candidates)
    best = jnp.argmin(distance_sq)

    def step(_, state):
        element, element_sq = state
        around = grid.neighbours[element]
        around_sq = distances_sq(around)
        k = jnp.argmin(around_sq)
        closer = around_sq[k] < element_sq
        return (jnp.where(closer, around[k], element),
                jnp.where(closer, around_sq[k], element_sq))

    element, _ = jax.lax.fori_loop(0, grid.steps, step, (candidates[best], distance_sq[best]))
    return element


def nearest_face(grid: NearestGrid, mesh_triangles, p):
    """The face of mesh_triangles (F, 3, 3) nearest the point p (3,)."""
    p = jax.lax.stop_gradient(p)
    return nearest(grid, lambda faces: triangles.distances_sq(p, mesh_triangles[faces]), p)
