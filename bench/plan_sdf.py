"""The signed distance grid of ``forcelabel plan`` against trimesh's exact signed distance.

For each mesh (the CI box and can, the demo's mug with its handle and its bowl) it
builds the grid with the config's ``plan.sdf`` and prints

- the build time (s) and the grid's nodes;
- the error (mm) against trimesh's exact signed distance (sign flipped: negative
  inside) at points within 5 mm of the surface, both sides: median, 99th percentile,
  largest, and sign errors beyond 0.2 mm;
- calls per second of both on calls of one built-in hand's vertex count (what the
  planner asks), and their ratio;

and, on the demo's objects, the seconds per planned grasp with the grid against the
demo's own analytic signed distance (the baseline), and how far the planned hands
differ.

    python bench/plan_sdf.py [--spacing 0.001] [--grasps 3]
"""

from __future__ import annotations

import argparse
import platform
import time
from pathlib import Path

import numpy as np
import trimesh

from forcelabel.config import default_settings
from forcelabel.datasets.demo.grasps import GraspPlanner, plan_grasp
from forcelabel.datasets.demo.objects import demo_objects
from forcelabel.datasets.plan import PlanObject
from forcelabel.datasets.sdf import grid_sdf, repair
from forcelabel.hand import make_hand
from forcelabel.meshes import read_checked_mesh

REPO = Path(__file__).resolve().parents[1]


def _calls_per_s(fn, pts: np.ndarray, seconds: float = 1.0) -> float:
    n, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds or n < 2:
        fn(pts)
        n += 1
    return n / (time.perf_counter() - start)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--spacing", type=float, default=None, help="grid step, m (default: plan.sdf.spacing_m)")
    ap.add_argument("--grasps", type=int, default=3, help="grasps per kind planned on each demo object")
    args = ap.parse_args()
    settings = default_settings()
    s = settings.plan.sdf
    spacing = args.spacing or s.spacing_m
    hand = make_hand(settings.updated({"hand": {"model": "procedural"}}))
    n_hand = len(hand.part_labels)
    print(f"machine: {platform.machine()}, {platform.processor() or '?'}; grid step {spacing * 1000:.2f} mm, "
          f"padding {s.padding_m * 1000:.0f} mm, band {s.band_m * 1000:.0f} mm; calls of {n_hand} points")
    demo = {o.object_id: o for o in demo_objects()}
    meshes = {}
    for name in ("box", "can"):
        meshes[f"ci-{name}"] = read_checked_mesh(REPO / ".test" / "two-meshes" / "data" / "objects" / f"{name}.ply",
                                                 merge=True)
    for name in ("mug", "bowl"):
        meshes[f"demo-{name}"] = (demo[name].mesh.vertices, demo[name].mesh.faces)
    rng = np.random.default_rng(0)
    for name, (v, f) in meshes.items():
        mesh = repair(v, f).mesh
        start = time.perf_counter()
        grid = grid_sdf(mesh, spacing, s.padding_m, s.band_m, s.max_nodes)
        build = time.perf_counter() - start
        pts, face = trimesh.sample.sample_surface(mesh, 4000, seed=1)
        pts = pts + rng.uniform(-0.005, 0.005, (len(pts), 1)) * mesh.face_normals[face]
        exact = -trimesh.proximity.signed_distance(mesh, pts)
        err = np.abs(grid(pts) - exact) * 1000
        wrong = int((np.sign(grid(pts)) != np.sign(exact))[np.abs(exact) > 2e-4].sum())
        call = pts[:n_hand]
        fast = _calls_per_s(grid, call)
        slow = _calls_per_s(lambda p: trimesh.proximity.signed_distance(mesh, p), call, 2.0)
        print(f"{name:10s} {len(mesh.faces):6d} faces: build {build:5.1f} s, {grid.values.size / 1e6:.1f} M nodes; "
              f"error mm median {np.median(err):.3f} p99 {np.percentile(err, 99):.3f} max {err.max():.3f}, "
              f"{wrong} sign errors; calls/s grid {fast:.0f} exact {slow:.2f}: ratio {fast / slow:.0f}")
    print("planning, grid against the demo's analytic signed distance:")
    for name in ("box", "mug", "bowl"):
        obj = demo[name]
        mesh = repair(obj.mesh.vertices, obj.mesh.faces).mesh
        gridded = PlanObject(name, mesh, grid_sdf(mesh, spacing, s.padding_m, s.band_m, s.max_nodes))
        times = {"analytic": 0.0, "grid": 0.0}
        diffs, depth = [], []
        for kind in ("power", "precision", "weak"):
            for g in range(args.grasps):
                verts = {}
                for label, o in (("analytic", obj), ("grid", gridded)):
                    planner = GraspPlanner(hand, o, np.zeros(3), np.array([1.0, 0, 0, 0]), hand.flexion_limits)
                    start = time.perf_counter()
                    grasp = plan_grasp(planner, np.random.default_rng(g), kind, tuple(settings.plan.squeeze_m),
                                       settings.plan.standoff_m, np.zeros(3), np.array([1.0, 0, 0, 0]))
                    times[label] += time.perf_counter() - start
                    verts[label] = grasp.vertices
                diffs.append(np.abs(verts["grid"] - verts["analytic"]).max() * 1000)
                depth.append(-obj.sdf(verts["grid"]).min() * 1000)
        n = 3 * args.grasps
        print(f"  {name:5s}: s/grasp analytic {times['analytic'] / n:.2f} grid {times['grid'] / n:.2f} "
              f"(ratio {times['grid'] / times['analytic']:.2f}); hands differ by median {np.median(diffs):.2f} mm, "
              f"max {max(diffs):.1f} mm; deepest vertex (exact) {max(depth):.2f} mm for a soft tissue of at most "
              f"{1000 * settings.plan.squeeze_m[1]:.1f} mm")


if __name__ == "__main__":
    main()
