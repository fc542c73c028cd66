"""Regenerate the meshes shipped in jaxgrasp/data/objects/ (deterministic, trimesh only).

    python experiments/make_objects.py

egg.stl: a hen's-egg shape, 58 mm long along the object frame's y axis (the
axis convention of jaxgrasp.robot.objects) and about 43 mm across, blunt end at +y.
It is an icosphere (3 subdivisions: 642 vertices, 1280 faces) mapped through

    x = b (1 + k t) sx,   y = a t,   z = b (1 + k t) sz,    t = sy,

for unit-sphere points (sx, sy, sz): a surface of revolution about y with
profile radius b sqrt(1 - t^2) (1 + k t), a = 29 mm, b = 21 mm, k = 0.12
(convex for these values). The mesh is then shifted so that its centre of
mass (uniform density) is the origin: the object frame of jaxgrasp.robot.objects.
Binary STL stores float32 vertices; the loaded mesh is what the tests use.

puck.stl: an oval puck sized for the Kanazawa stand-in's Table II workspace
(about the 76 mm x 25 mm cylinder): the rounded rectangle profile (radius 38 mm,
height 25 mm, rim fillets of 5 mm in 8 segments, flat faces in 5 rings)
revolved about y in 48 sections, then scaled by 1.1 along x and 0.9 along z (84 mm x 25 mm x 68 mm):
flat faces on top and bottom, sides whose horizontal radius of curvature runs
from about 28 mm to 51 mm, sharp-free rims. Shifted to its centre of mass.
"""

from pathlib import Path

import numpy as np
import trimesh

OBJECTS_DIR = Path(__file__).resolve().parents[1] / "jaxgrasp" / "data" / "objects"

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


PUCK_RADIUS, PUCK_HEIGHT, PUCK_FILLET = 0.038, 0.025, 0.005  # [m]
PUCK_SCALE = (1.1, 1.0, 0.9)  # x, y, z
PUCK_SECTIONS, FILLET_SEGMENTS, FLAT_RINGS = 48, 8, 5


def puck_mesh(radius=PUCK_RADIUS, height=PUCK_HEIGHT, fillet=PUCK_FILLET, scale=PUCK_SCALE,
              sections=PUCK_SECTIONS, segments=FILLET_SEGMENTS):
    """The oval puck as a trimesh, axis along y, centre of mass at the origin."""
    half = height / 2
    angles = np.linspace(0.0, np.pi / 2, segments + 1)
    lower = np.stack([radius - fillet + fillet * np.sin(angles),
                      -half + fillet - fillet * np.cos(angles)], axis=1)
    upper = np.stack([radius - fillet + fillet * np.cos(angles),
                      half - fillet + fillet * np.sin(angles)], axis=1)
    # Flat top and bottom in rings of at most 7 mm, so the curvature estimate's
    # two face rings around a face-centre point stay on the flat face.
    flat = np.linspace(0.0, radius - fillet, FLAT_RINGS + 1)[:-1]
    bottom = np.stack([flat, np.full_like(flat, -half)], axis=1)
    top = np.stack([flat[::-1], np.full_like(flat, half)], axis=1)
    profile = np.concatenate([bottom, lower, upper, top])
    # trimesh revolves (radius, height) profiles about its z axis: map z -> y.
    puck = trimesh.creation.revolve(profile, sections=sections)
    puck.vertices = puck.vertices[:, [0, 2, 1]] * np.asarray(scale)
    if puck.volume < 0:
        puck.invert()
    puck.apply_translation(-puck.center_mass)
    return puck


def main():
    OBJECTS_DIR.mkdir(parents=True, exist_ok=True)
    for name, mesh in (("egg", egg_mesh()), ("puck", puck_mesh())):
        path = OBJECTS_DIR / f"{name}.stl"
        mesh.export(path, file_type="stl")
        print(f"{path}: {len(mesh.faces)} faces, watertight={mesh.is_watertight}, "
              f"convex={mesh.is_convex}, extents={np.round(mesh.extents * 1000, 2)} mm, "
              f"volume={mesh.volume * 1e6:.2f} cm^3, {path.stat().st_size} bytes")


if __name__ == "__main__":
    main()
