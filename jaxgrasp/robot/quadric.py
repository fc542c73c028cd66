"""Local quadric fits (numpy): the curvature of a surface sampled by points.

Used at load time by meshes (per face, its vertices within a few face-rings)
and by point clouds (per sample, its nearest neighbours): the points are put
in a frame whose z is the surface normal, and the height field
z = a x^2 + b x y + c y^2 + d x + e y + g is fitted by least squares; the
principal curvatures are the eigenvalues of the fitted shape operator (second
over first fundamental form) at x = y = 0.
"""

import numpy as np


def unit(vectors: np.ndarray) -> np.ndarray:
    return vectors / np.linalg.norm(vectors, axis=-1, keepdims=True)


def frames(normals: np.ndarray) -> np.ndarray:
    """(F, 3, 3) rows: two unit tangents and the unit normal (F, 3) itself."""
    helper = np.eye(3)[np.argmin(np.abs(normals), axis=1)]
    tangent = unit(np.cross(normals, helper))
    return np.stack([tangent, np.cross(normals, tangent), normals], axis=1)


def fit(local: np.ndarray, mask: np.ndarray):
    """The height fields z = f(x, y) = a x^2 + b x y + c y^2 + d x + e y + g
    fitted (least squares, minimum norm where underdetermined) to the points
    local (F, m, 3) where mask (F, m): (principal curvatures (F, 2) [1/m] at
    x = y = 0, coefficients (a, b, c, d, e, g), each (F,), in metres)."""
    span = np.max(np.where(mask, np.max(np.abs(local[..., :2]), axis=2), 0.0), axis=1)
    x, y, z = np.moveaxis(local / span[:, None, None], 2, 0)
    design = np.stack([x * x, x * y, y * y, x, y, np.ones_like(x)], axis=2) * mask[..., None]
    a, b, c, fx, fy, g = np.einsum("fkm,fm->kf", np.linalg.pinv(design), z * mask)
    first_form = np.stack([1 + fx * fx, fx * fy, fx * fy, 1 + fy * fy], axis=1).reshape(-1, 2, 2)
    second_form = (np.stack([2 * a, b, b, 2 * c], axis=1).reshape(-1, 2, 2)
                   / np.sqrt(1 + fx * fx + fy * fy)[:, None, None])
    # Eigenvalues of first_form^-1 second_form, via the symmetric L^-1 II L^-T.
    inverse_factor = np.linalg.inv(np.linalg.cholesky(first_form))
    symmetric = inverse_factor @ second_form @ np.swapaxes(inverse_factor, 1, 2)
    curvatures = np.linalg.eigvalsh(symmetric) / span[:, None]
    return curvatures, (a / span, b / span, c / span, fx, fy, g * span)


def principal_curvatures(local: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """The principal curvatures (F, 2) [1/m] of `fit`."""
    return fit(local, mask)[0]
