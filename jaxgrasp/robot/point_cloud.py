"""Objects seen as point clouds: partial, noisy views, and the contact-position
bound they imply.

Pre-computation (`fit`, numpy and scipy's KD-tree, once per cloud; wrapped by
`objects.from_point_cloud`), for N samples and k neighbours (default 64:
fewer leave the fitted slope, and with it the contact error from a fingertip
centre, several times noisier; tests/test_point_cloud.py):

- a noisy cloud (noise sigma > 0) is first thinned by averaging it in voxels
  of 2 sigma, so that the neighbourhoods span several noise widths however
  dense the scan (the averages are not less noisy along the normal: voxels
  cut the noise into layers; the fit's residual measures what remains);

- each sample's k nearest neighbours and its local spacing s (the median
  distance to its six nearest);
- its normal: the smallest principal axis of its neighbourhood (or the given
  normal), oriented towards the `viewpoint` (the sensor: the surfaces a
  camera sees face it) or, without one, away from the cloud's centroid;
- a quadric height field fitted over the neighbourhood in the normal's frame
  (`quadric`): the sample moved onto it (denoised), the normal tilted to its
  gradient, the smallest curvature radius R, and the fit's residual r (RMS,
  over k + 1 - 6 degrees of freedom);
- the local noise level sigma = max(noise, r): the sensor's where the
  quadric explains the neighbourhood, the residual where it does not (an
  edge, a fold, an outlier), and with it the standard deviations of the
  fit's offset and slope at the sample;
- a grid of nearest samples (`mesh_grid.NearestGrid`; exact at every grid
  point, from the KD-tree).

The implicit surface (`query`, one point p, vmapped outside): the sample i
nearest p (the grid's corners, then a walk over the nearest
WALK_NEIGHBOURS), then a Gaussian-weighted blend (width s_i) over i and its
BLEND_NEIGHBOURS nearest j of their
fitted height fields: each gives a signed distance (w - f(u, v)) /
sqrt(1 + |grad f|^2) and a normal from p's coordinates (u, v, w) in its
frame (a first-order distance to the height field, exact for a plane); d
is their weighted mean, the normal the normalised weighted sum of the
height fields' normals below p, the closest point p - d n (within 0.1 mm on
an 8000-sample sphere of 40 mm, tests/test_point_cloud.py).

The contact-position bound (`position_bound`), the P_max of (9)-(28) that
perception implies for the surface point c found from a point p at distance
|d| (a fingertip centre: contacts are the surface points nearest it), with i
the sample nearest c:

    P = 3 (sd_g,i + |d| sd_theta,i)          the fit's offset and slope errors (3 sigma),
                                             sigma^2 (D^T D)^-1 of its least squares: a
                                             slope error theta moves c by |d| theta
      + |c - x_i|^2 / (2 R_i)                the surface's departure from i's fit
      + max(0, |c - x_i| - s_i)              extrapolation beyond the samples

The last term makes contacts off the seen part of the object (a partial
view's far side) as uncertain as they are far from any sample. (29) takes one
P_max per grasp, as the paper does: a grasp's is the largest of its contacts'
bounds. tests/test_point_cloud.py measures how often
the bound covers the true contact error on generated views.
"""

from __future__ import annotations

import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxgrasp.core.errors import FieldError
from jaxgrasp.core.types import pytree_dataclass
from jaxgrasp.robot import mesh_grid, quadric

Array = Any

DEFAULT_NEIGHBOURS = 64
BLEND_NEIGHBOURS = 16    # of them, the nearest blended by a query
WALK_NEIGHBOURS = 8      # of them, the nearest the grid's walk may step to
SPACING_NEIGHBOURS = 6   # the local spacing: median distance to this many nearest samples
VOXEL_NOISE = 2.0        # noisy clouds are averaged in voxels of this many noise sigmas
BOUND_SIGMAS = 3.0       # the fit's terms of the bound, in standard deviations


class CloudError(FieldError):
    """Point-cloud input that cannot be used; `field` names it."""


@pytree_dataclass
class CloudData:
    """A fitted point cloud (module docstring) of N samples, k neighbours each.

    origins (N, 3) [m] the samples as measured; frames (N, 3, 3) rows: two
    tangents and the normal of each sample's fit; coefficients (N, 6) its
    height field (a, b, c, d, e, g) in that frame [m]; points (N, 3) [m] the
    samples moved onto their fits; normals (N, 3) the fits' outward unit
    normals there; curvature_radius (N,) [m] (inf where flat); offset_std,
    angle_std (N,) [m], [rad] the fits' standard deviations of offset and
    slope; spacing (N,) [m]; support (N, BLEND_NEIGHBOURS) int32 each
    sample's nearest neighbours;
    bounding_radius () [m]; grid the nearest samples' grid.
    """

    origins: Array
    frames: Array
    coefficients: Array
    points: Array
    normals: Array
    curvature_radius: Array
    offset_std: Array
    angle_std: Array
    spacing: Array
    support: Array
    bounding_radius: Array
    grid: mesh_grid.NearestGrid


def _checked(points, normals, noise, neighbours, viewpoint):
    points = np.asarray(points, dtype=float)
    if points.ndim != 2 or points.shape[1] != 3:
        raise CloudError("points", f"expected an (N, 3) array [m], got shape {points.shape}")
    if not np.all(np.isfinite(points)):
        raise CloudError("points", "expected finite coordinates")
    if not isinstance(neighbours, (int, np.integer)) or neighbours < BLEND_NEIGHBOURS:
        raise CloudError("neighbours", f"expected an integer >= {BLEND_NEIGHBOURS}, "
                         f"got {neighbours!r}")
    if len(points) < neighbours + 1:
        raise CloudError("points", f"expected at least {neighbours + 1} points, got {len(points)}")
    try:
        noise = float(noise)
    except (TypeError, ValueError):
        noise = math.nan
    if not (math.isfinite(noise) and noise >= 0):
        raise CloudError("noise", f"expected a non-negative number [m], got {noise!r}")
    if normals is not None:
        normals = np.asarray(normals, dtype=float)
        if normals.shape != points.shape or not np.all(np.isfinite(normals)):
            raise CloudError("normals", f"expected finite normals of shape {points.shape}")
        length = np.linalg.norm(normals, axis=1)
        if np.any(length <= 0):
            raise CloudError("normals", "expected non-zero normals")
        normals = normals / length[:, None]
    if viewpoint is not None:
        viewpoint = np.asarray(viewpoint, dtype=float)
        if viewpoint.shape not in ((3,), points.shape) or not np.all(np.isfinite(viewpoint)):
            raise CloudError("viewpoint", f"expected 3 finite numbers [m] or one sensor position "
                             f"per point {points.shape}, got shape {viewpoint.shape}")
        viewpoint = np.broadcast_to(viewpoint, points.shape)
    return points, normals, float(noise), int(neighbours), viewpoint


def voxel_average(points, normals, viewpoint, size: float):
    """Points (and their normals and sensors) averaged per cubic voxel of the
    given size [m], and how many each average holds."""
    cells = np.floor(points / size).astype(np.int64)
    _, group, count = np.unique(cells, axis=0, return_inverse=True, return_counts=True)
    group = group.ravel()

    def mean(a):
        return None if a is None else np.stack(
            [np.bincount(group, a[:, k]) for k in range(3)], axis=1) / count[:, None]

    averaged_normals = mean(normals)
    if averaged_normals is not None:
        length = np.linalg.norm(averaged_normals, axis=1, keepdims=True)
        averaged_normals = averaged_normals / np.maximum(length, 1e-300)
    return mean(points), averaged_normals, mean(viewpoint), count


def fit(points, normals=None, noise: float = 0.0, neighbours: int = DEFAULT_NEIGHBOURS,
        viewpoint=None) -> dict[str, np.ndarray]:
    """The pre-computation of the module docstring, as numpy arrays."""
    import scipy.spatial

    points, normals, noise, k, viewpoint = _checked(points, normals, noise, neighbours, viewpoint)
    if noise > 0:
        points, normals, viewpoint, _ = voxel_average(points, normals, viewpoint,
                                                      VOXEL_NOISE * noise)
        if len(points) < k + 1:
            raise CloudError("points", f"expected at least {k + 1} voxels of {VOXEL_NOISE} x "
                             f"noise, got {len(points)}; the cloud is too small for its noise")
    tree = scipy.spatial.cKDTree(points)
    distance, index = tree.query(points, k + 1)  # column 0: the sample itself
    spacing = np.median(distance[:, 1:SPACING_NEIGHBOURS + 1], axis=1)
    if np.any(spacing <= 0):
        raise CloudError("points", "has duplicate points; remove them first")
    around = points[index]  # (N, k + 1, 3)
    centred = around - around.mean(axis=1, keepdims=True)
    if normals is None:
        normals = np.linalg.eigh(np.einsum("nki,nkj->nij", centred, centred))[1][:, :, 0]
    outward = (viewpoint - points) if viewpoint is not None else points - points.mean(axis=0)
    normals = normals * np.where(np.sum(normals * outward, axis=1) < 0, -1.0, 1.0)[:, None]
    frames = quadric.frames(normals)
    local = np.einsum("nij,nkj->nki", frames, around - points[:, None, :])
    curvatures, coefficients = quadric.fit(local, np.ones(local.shape[:2], dtype=bool))
    coefficients = np.stack(coefficients, axis=1)  # (N, 6): a, b, c, d, e, g
    x, y, z = np.moveaxis(local, 2, 0)
    design = np.stack([x * x, x * y, y * y, x, y, np.ones_like(x)], axis=2)
    residual = np.sqrt(np.sum((z - np.einsum("nkm,nm->nk", design, coefficients)) ** 2, axis=1)
                       / max(k + 1 - 6, 1))
    sigma = np.maximum(noise, residual)
    # The fit's covariance sigma^2 (D^T D)^-1, in coordinates scaled by the
    # neighbourhood's span (as quadric.fit solves it, well conditioned): the
    # standard deviations of the surface's offset g and slope (d, e).
    span = np.max(np.abs(local[..., :2]), axis=(1, 2))
    scaled = design / np.stack([span ** 2, span ** 2, span ** 2, span, span,
                                np.ones_like(span)], axis=1)[:, None, :]
    covariance = np.linalg.pinv(np.einsum("nki,nkj->nij", scaled, scaled))
    offset_std = sigma * np.sqrt(np.maximum(covariance[:, 5, 5], 0.0))
    angle_std = sigma / span * np.sqrt(np.maximum(covariance[:, 3, 3] + covariance[:, 4, 4], 0.0))
    a, b, c, d, e, g = coefficients.T
    on_surface = points + g[:, None] * normals
    tilted = quadric.unit(normals - d[:, None] * frames[:, 0] - e[:, None] * frames[:, 1])
    with np.errstate(divide="ignore"):
        radius = 1.0 / np.max(np.abs(curvatures), axis=1)
    bounding = float(np.max(np.linalg.norm(on_surface, axis=1)))
    radius = np.where(radius > 1e6 * bounding, np.inf, radius)
    grid = _nearest_grid(on_surface, np.median(spacing), index[:, 1:WALK_NEIGHBOURS + 1])
    return {"origins": points, "frames": frames, "coefficients": coefficients,
            "points": on_surface, "normals": tilted, "curvature_radius": radius,
            "offset_std": offset_std, "angle_std": angle_std, "spacing": spacing,
            "support": index[:, 1:BLEND_NEIGHBOURS + 1].astype(np.int32),
            "bounding_radius": np.asarray(bounding),
            **{f"grid_{name}": value for name, value in grid.items()}}


def _nearest_grid(points, spacing, support) -> dict[str, np.ndarray]:
    """A grid (mesh_grid.NearestGrid arrays) holding every grid point's exact
    nearest sample."""
    import scipy.spatial

    side = float(np.max(np.ptp(points, axis=0)))
    h = max(float(spacing), side / mesh_grid.MAX_CELLS)
    margin = (mesh_grid.MARGIN_CELLS + 1) * h
    origin = points.min(axis=0) - margin
    shape = np.ceil((points.max(axis=0) + margin - origin) / h).astype(int) + 1
    cells = np.indices(shape).reshape(3, -1).T
    nearest = scipy.spatial.cKDTree(points).query(origin + cells * h)[1]
    return {"origin": origin, "spacing": np.asarray(h),
            "nearest": nearest.reshape(shape).astype(np.int32),
            "neighbours": support.astype(np.int32)}


def from_arrays(arrays: dict) -> CloudData:
    """CloudData (device arrays) from `fit`'s arrays."""
    put = jax.device_put
    grid = mesh_grid.from_arrays({name[5:]: value for name, value in arrays.items()
                                  if name.startswith("grid_")})
    fields = {name: put(np.asarray(arrays[name])) for name in (
        "origins", "frames", "coefficients", "points", "normals", "curvature_radius",
        "offset_std", "angle_std", "spacing", "support")}
    return CloudData(**fields, bounding_radius=put(np.asarray(arrays["bounding_radius"],
                                                              dtype=float)), grid=grid)


def nearest_sample(cloud: CloudData, p):
    """The index of the sample nearest p (3,)."""
    p = jax.lax.stop_gradient(p)
    return mesh_grid.nearest(
        cloud.grid, lambda samples: jnp.sum((cloud.points[samples] - p) ** 2, axis=-1), p)


def _height_field(cloud: CloudData, j, p):
    """Sample j's fit seen from p: (signed distance estimate, outward unit normal
    of the height field at p's (u, v)) from its value and slope there."""
    u, v, w = cloud.frames[j] @ (p - cloud.origins[j])
    a, b, c, d, e, g = cloud.coefficients[j]
    slope_u, slope_v = 2.0 * a * u + b * v + d, b * u + 2.0 * c * v + e
    lift = jnp.sqrt(1.0 + slope_u ** 2 + slope_v ** 2)
    height = a * u * u + b * u * v + c * v * v + d * u + e * v + g
    normal = cloud.frames[j].T @ (jnp.stack([-slope_u, -slope_v, jnp.ones_like(u)]) / lift)
    return (w - height) / lift, normal


def query(cloud: CloudData, p):
    """(signed distance, closest point, outward normal) of the implicit surface
    (module docstring) for one point p (3,)."""
    i = nearest_sample(cloud, p)
    members = jnp.concatenate([i[None], cloud.support[i]])
    offsets = p - cloud.points[members]
    squared = jnp.sum(offsets ** 2, axis=1)
    # Weights relative to the nearest sample's, so that far queries stay finite.
    weight = jnp.exp(-0.5 * (squared - squared[0]) / cloud.spacing[i] ** 2)
    distances, normals = jax.vmap(lambda j: _height_field(cloud, j, p))(members)
    blended = jnp.sum(weight[:, None] * normals, axis=0)
    normal = blended / jnp.linalg.norm(blended)
    distance = jnp.sum(weight * distances) / jnp.sum(weight)
    return distance, p - distance * normal, normal


def curvature_radius(cloud: CloudData, p):
    """The fitted curvature radius [m] of the sample nearest p's closest point."""
    surface = query(cloud, p)[1]
    return cloud.curvature_radius[nearest_sample(cloud, surface)]


def position_bound(cloud: CloudData, p):
    """P of the module docstring [m]: the bound on the error of the surface
    point found from p (3,), a fingertip centre or the contact itself."""
    distance, surface, _ = query(cloud, p)
    i = nearest_sample(cloud, surface)
    gap = jnp.linalg.norm(surface - cloud.points[i])
    radius = cloud.curvature_radius[i]
    flat = jnp.isinf(radius)
    bend = jnp.where(flat, 0.0, gap ** 2 / (2.0 * jnp.where(flat, 1.0, radius)))
    return (BOUND_SIGMAS * (cloud.offset_std[i] + jnp.abs(distance) * cloud.angle_std[i])
            + bend + jnp.maximum(0.0, gap - cloud.spacing[i]))


def sample(cloud: CloudData, key, n: int):
    """n samples (points, normals), drawn with probability by the area each
    stands for (spacing^2)."""
    area = cloud.spacing ** 2
    cumulative = jnp.cumsum(area)
    index = jnp.searchsorted(cumulative, jax.random.uniform(key, (n,)) * cumulative[-1],
                             side="right")
    index = jnp.minimum(index, area.shape[0] - 1)
    return cloud.points[index], cloud.normals[index]
