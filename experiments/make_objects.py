"""Regenerate the meshes shipped in configs/objects/ (deterministic, trimesh only).

    python experiments/make_objects.py

egg.stl: a hen's-egg shape, 58 mm long along the object frame's y axis (the
axis convention of jaxgrasp.objects) and about 43 mm across, blunt end at +y.
It is an icosphere (3 subdivisions: 642 vertices, 1280 faces) mapped through

    x = b (1 + k t) sx,   y = a t,   z = b (1 + k t) sz,    t = sy,

for unit-sphere points (sx, sy, sz): a surface of revolution about y with
profile radius b sqrt(1 - t^2) (1 + k t), a = 29 mm, b = 21 mm, k = 0.12
(convex for these values). The mesh is then shifted so that its centre of
mass (uniform density) is the origin: the object frame of jaxgrasp.objects.
Binary STL stores float32 vertices; the loaded mesh is what the tests use.

pebble.stl: a flat, slightly lopsided pebble sized for the Kanazawa stand-in's
Table II workspace (about the 76 mm x 25 mm cylinder): the same icosphere
mapped through x = A sx (1 + c sz), y = H sy, z = B sz with A = 41 mm,
H = 13.5 mm, B = 36 mm, c = 0.08 (82 mm x 27 mm x 72 mm), shifted to its
centre of mass.
"""

from pathlib import Path

import numpy as np
import trimesh

OBJECTS_DIR = Path(__file__).resolve().parents[1] / "configs" / "objects"

EGG_HALF_LENGTH = 0.029  # a [m]
EGG_RADIUS = 0.021  # b [m]
EGG_TAPER = 0.12  # k: the blunt end (+y) is wider than the pointed end
EGG_SUBDIVISIONS = 3


def egg_mesh(half_length=EGG_HALF_LENGTH, radius=EGG_RADIUS, taper=EGG_TAPER,
             subdivisions=EGG_SUBDIVISIONS):
    """The egg as a trimesh, axis along y, centre of mass at the origin."""
    sphere = trimesh.creation.icosphere(subdivisions=subdivisions, radius=1.0)
    unit = np.asarray(sphere.vertices)
    t = unit[:, 1]
    widen = radius * (1.0 + taper * t)
    vertices = np.stack([widen * unit[:, 0], half_length * t, widen * unit[:, 2]], axis=1)
    egg = trimesh.Trimesh(vertices=vertices, faces=sphere.faces, process=False)
    egg.apply_translation(-egg.center_mass)
    return egg


PEBBLE_AXES = (0.041, 0.0135, 0.036)  # A, H, B [m]
PEBBLE_LOPSIDE = 0.08  # c


def pebble_mesh(axes=PEBBLE_AXES, lopside=PEBBLE_LOPSIDE, subdivisions=EGG_SUBDIVISIONS):
    """The pebble as a trimesh, thin along y, centre of mass at the origin."""
    sphere = trimesh.creation.icosphere(subdivisions=subdivisions, radius=1.0)
    unit = np.asarray(sphere.vertices)
    vertices = np.asarray(axes) * unit
    vertices[:, 0] *= 1.0 + lopside * unit[:, 2]
    pebble = trimesh.Trimesh(vertices=vertices, faces=sphere.faces, process=False)
    pebble.apply_translation(-pebble.center_mass)
    return pebble


def main():
    OBJECTS_DIR.mkdir(parents=True, exist_ok=True)
    for name, mesh in (("egg", egg_mesh()), ("pebble", pebble_mesh())):
        path = OBJECTS_DIR / f"{name}.stl"
        mesh.export(path, file_type="stl")
        print(f"{path}: {len(mesh.faces)} faces, watertight={mesh.is_watertight}, "
              f"convex={mesh.is_convex}, extents={np.round(mesh.extents * 1000, 2)} mm, "
              f"volume={mesh.volume * 1e6:.2f} cm^3, {path.stat().st_size} bytes")


if __name__ == "__main__":
    main()
