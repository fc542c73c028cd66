"""Mesh queries at constant cost: the nearest-face grid against the brute force, side by side.

    python experiments/bench_mesh_queries.py [--faces 1000 10000 100000 1000000]
        [--queries 1000000] [--exact-pairs 200000000] [--candidates 4096] [--tag _x]

For each size, a noise-deformed torus of exactly that many faces (2 x major x
minor sections, generated here, 0.1 mm of radial noise): the pre-computation
(no disk cache), then `queries` closest-point and curvature-radius queries,
near the surface and in the bounding box, through the grid; the same
queries' first few through the brute force (as many as `--exact-pairs`
point-triangle pairs allow; their time per query is scaled to `queries`,
which the table says), with the grid's distance error on them.

Then `candidates.generate` (4096 contact sets, IK, contacts, LP (29)) on the
shipped puck (2496 faces, brute force) and on the puck Loop-subdivided to
159744 faces (smoothed, like a scan of it; through the grid), cold and warm,
in the same run.
Writes experiments/results/bench_mesh_queries_<device><tag>.json and prints
the tables.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from collections import Counter
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import trimesh  # noqa: E402

from jaxgrasp.lp import get_solver  # noqa: E402
from jaxgrasp.planning import candidates  # noqa: E402
from jaxgrasp.robot import hand as hand_lib  # noqa: E402
from jaxgrasp.robot import objects  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"
CHUNK = 1 << 15  # query points per compiled call


def noisy_torus(faces: int, seed: int = 0, noise: float = 1e-4) -> trimesh.Trimesh:
    """A torus (major radius 35 mm, minor 12 mm) of exactly `faces` faces, its
    vertices moved off the tube's centre circle by N(0, noise) [m]."""
    half = faces // 2
    divisors = [d for d in range(1, int(np.sqrt(half)) + 1) if half % d == 0]
    minor = min(divisors, key=lambda d: abs(d - np.sqrt(half / 2.5)))
    major = half // minor
    if 2 * major * minor != faces or minor < 3:
        raise SystemExit(f"--faces {faces}: expected an even count 2 x major x minor")
    mesh = trimesh.creation.torus(major_radius=0.035, minor_radius=0.012,
                                  major_sections=major, minor_sections=minor)
    vertices = np.asarray(mesh.vertices)
    ring = vertices * [1.0, 1.0, 0.0]
    centre = 0.035 * ring / np.linalg.norm(ring, axis=1, keepdims=True)
    tube = vertices - centre
    scale = 1.0 + np.random.default_rng(seed).normal(0.0, noise / 0.012, (len(vertices), 1))
    return trimesh.Trimesh(centre + tube * scale, mesh.faces, process=False)


def query_points(mesh: trimesh.Trimesh, count: int, seed: int = 0) -> np.ndarray:
    """Surface points moved along the normal by up to 3 mm (90 %), and points
    anywhere in the bounding box grown by 1 cm (10 %)."""
    rng = np.random.default_rng(seed)
    near = count - count // 10
    points, face = trimesh.sample.sample_surface(mesh, near, seed=seed)
    points = points + rng.uniform(-0.003, 0.003, (near, 1)) * mesh.face_normals[face]
    low, high = mesh.bounds[0] - 0.01, mesh.bounds[1] + 0.01
    return np.concatenate([points, rng.uniform(low, high, (count - near, 3))])


@jax.jit
def _query(obj, points):
    found = jax.vmap(objects.closest_point, (None, 0))(obj, points)
    return found.distance, found.point, jax.vmap(objects.curvature_radius, (None, 0))(obj, points)


def run_queries(obj, points: np.ndarray, chunk: int):
    """All queries in chunks of one shape: (seconds of the first chunk, seconds
    of all chunks after it, per-query arrays)."""
    padded = np.concatenate([points, np.repeat(points[-1:], (-len(points)) % chunk, axis=0)])
    parts, first, start = [], None, time.perf_counter()
    for k in range(0, len(padded), chunk):
        parts.append(jax.block_until_ready(_query(obj, jnp.asarray(padded[k:k + chunk]))))
        if first is None:
            first = time.perf_counter() - start
            start = time.perf_counter()
    rest = time.perf_counter() - start
    joined = [np.concatenate([np.asarray(p[i]) for p in parts])[:len(points)] for i in range(3)]
    return first, rest, joined


def bench_size(faces: int, queries: int, exact_pairs: int) -> dict:
    mesh = noisy_torus(faces)
    start = time.perf_counter()
    grid_obj = objects.from_trimesh(mesh, query="grid")
    precompute = time.perf_counter() - start
    exact_obj = objects.from_trimesh(mesh, query="exact")
    points = query_points(mesh, queries)
    chunk = min(CHUNK, queries)
    first, rest, (distance, _, radius) = run_queries(grid_obj, points, chunk)
    warm_per_query = rest / max(queries - chunk, 1) if queries > chunk else first / queries
    # The brute force holds ~25 floats per point and face: small chunks.
    exact_count = int(min(queries, max(64, exact_pairs // faces)))
    exact_chunk = int(max(1, min(4096, 2 ** int(np.log2(max(1, 2e7 // faces))))))
    exact_count = max(exact_chunk * 2, exact_count - exact_count % exact_chunk)
    e_first, e_rest, (e_distance, _, e_radius) = run_queries(exact_obj, points[:exact_count],
                                                              exact_chunk)
    exact_per_query = e_rest / (exact_count - exact_chunk)
    error = np.abs(distance[:exact_count]) - np.abs(e_distance)
    same = np.abs(error) <= 1e-12
    spacing = float(grid_obj.mesh.grid.spacing)
    return {"faces": faces, "grid_spacing_m": spacing, "grid_shape": list(grid_obj.mesh.grid.nearest.shape),
            "precompute_s": precompute, "queries": queries,
            "grid_first_chunk_s": first, "grid_seconds": warm_per_query * queries,
            "grid_per_query_us": 1e6 * warm_per_query,
            "exact_queries_timed": exact_count, "exact_first_chunk_s": e_first,
            "exact_seconds_scaled": exact_per_query * queries,
            "exact_per_query_us": 1e6 * exact_per_query,
            "speedup": exact_per_query / warm_per_query,
            "exact_share": float(same.mean()), "max_distance_error_m": float(error.max()),
            "bound_m": float(np.sqrt(3) * spacing),
            "curvature_same_share": float(np.mean(radius[:exact_count] == e_radius))}


def bench_candidates(n: int) -> list[dict]:
    hand = hand_lib.load_hand("kanazawa_standin")
    fingers = tuple(hand.finger_index(f) for f in ("thumb", "index", "middle"))
    puck = trimesh.load(objects.SHIPPED_OBJECTS_DIR / "puck.stl", force="mesh")
    fine = puck.subdivide_loop(iterations=3)  # smooth, like a scan: no facet kinks
    rows = []
    for name, obj in (("puck", objects.from_trimesh(puck, query="exact")),
                      ("puck, Loop-subdivided", objects.from_trimesh(fine, query="grid"))):
        for run in ("cold", "warm"):
            result = candidates.generate(hand, obj, fingers, n, {"model": "fpc"},
                                         seed=0 if run == "cold" else 1,
                                         solver=get_solver("highs"))
            rows.append({"object": name, "faces": obj.mesh.num_faces, "run": run, "n": n,
                         "query": "exact" if obj.mesh.grid is None else "grid",
                         "seconds": result.seconds,
                         "statuses": dict(Counter(s.label for s in result.solution.statuses))})
            print(f"{name:16s} {run:5s} " + "  ".join(f"{k} {v:6.1f}" for k, v in
                                                      result.seconds.items()), flush=True)
    return rows


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--faces", type=int, nargs="*", default=[1000, 10000, 100000, 1000000],
                        help="mesh sizes (none: the candidates only)")
    parser.add_argument("--queries", type=int, default=1_000_000)
    parser.add_argument("--exact-pairs", type=float, default=2e8)
    parser.add_argument("--candidates", type=int, default=4096, help="0 skips them")
    parser.add_argument("--tag", default="")
    args = parser.parse_args(argv)
    os.environ["JAXGRASP_CACHE"] = "off"  # time the pre-computation, every time
    sizes = []
    for faces in args.faces:
        sizes.append(bench_size(faces, args.queries, int(args.exact_pairs)))
        r = sizes[-1]
        print(f"{faces:>8d} faces: precompute {r['precompute_s']:.1f} s, grid "
              f"{r['grid_per_query_us']:.2f} us/query, exact {r['exact_per_query_us']:.1f} "
              f"us/query ({r['speedup']:.0f}x)", flush=True)
    rows = bench_candidates(args.candidates) if args.candidates else []
    device = jax.devices()[0].platform
    out = RESULTS / f"bench_mesh_queries_{device}{args.tag}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"machine": platform.machine(), "device": str(jax.devices()[0]),
                               "cpu_count": os.cpu_count(), "jax": jax.__version__,
                               "sizes": sizes, "candidates": rows}, indent=1) + "\n")
    if sizes:
        print(f"\n{args.queries} closest-point + curvature queries (exact: timed on the first "
              "few, scaled)\n")
        print("| faces | grid h [mm] | pre-computation s | grid s | exact s | grid faster | "
              "exact face | max error [um] | bound [um] |")
        print("| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for r in sizes:
        print(f"| {r['faces']} | {1e3 * r['grid_spacing_m']:.2f} | {r['precompute_s']:.1f} | "
              f"{r['grid_seconds']:.2f} | {r['exact_seconds_scaled']:.1f} "
              f"({r['exact_queries_timed']}) | {r['speedup']:.0f}x | "
              f"{100 * r['exact_share']:.2f} % | {1e6 * r['max_distance_error_m']:.3f} | "
              f"{1e6 * r['bound_m']:.0f} |")
    if rows:
        print("\n| object | faces | query | run | sample s | IK + contacts s | LP s | graspable |")
        print("| --- | ---: | --- | --- | ---: | ---: | ---: | ---: |")
        for r in rows:
            s = r["seconds"]
            print(f"| {r['object']} | {r['faces']} | {r['query']} | {r['run']} | "
                  f"{s['sample']:.1f} | {s['ik_contacts']:.1f} | {s['lp']:.1f} | "
                  f"{r['statuses'].get('graspable', 0)} |")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
