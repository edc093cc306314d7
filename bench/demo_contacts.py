"""How a labelled demo's grasps hold, by kind, and how near their contacts lie to the mesh.

For a results folder of a labelled demo (`snakemake -j2`, or any config of it): per
grasp kind (the sample id's suffix) the samples that hold, hold unflagged and are
flagged, with the flags; then each object's contacts and how far their points (the
object's frame) lie from its mesh (trimesh's nearest point), against the 3 mm that
is half the contact softness (solimp width).

    python bench/demo_contacts.py [RESULTS]          # default: results
"""

from __future__ import annotations

import argparse
from collections import defaultdict
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import trimesh

from forcelabel.datasets.demo import grasp_kind

_BOUND_M = 0.003


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("results", nargs="?", default="results", help="a labelled demo's results folder")
    results = Path(parser.parse_args().results)
    samples = pq.read_table(results / "labels" / "samples").to_pylist()
    labelled = [s for s in samples if s["status"] == "labelled"]
    print(f"{len(samples)} samples, {len(labelled)} labelled, {sum(s['stable'] for s in labelled)} stable, "
          f"{sum(s['flagged'] for s in labelled)} flagged")
    print("| kind | grasps | stable | stable, unflagged | flagged |\n|---|---|---|---|---|")
    by_kind = defaultdict(list)
    for s in labelled:
        by_kind[grasp_kind(s["sample_id"]) or "no kind"].append(s)
    for kind, rows in sorted(by_kind.items()):
        stable = sum(r["stable"] for r in rows)
        clean = sum(r["stable"] and not r["flagged"] for r in rows)
        print(f"| {kind} | {len(rows)} | {stable} ({100 * stable / len(rows):.1f} %) | {clean} | "
              f"{sum(r['flagged'] for r in rows)} |")
    for s in labelled:
        if s["flagged"]:
            print(f"  flagged {s['sample_id']}: {', '.join(s['flags'])} (hull overlap "
                  f"{1000 * s['hull_penetration']:.1f} mm)")

    manifest = pq.read_table(results / "manifest.parquet").to_pylist()
    mesh_of = {row["object_id"]: results / row["object_mesh"] for row in manifest}
    contacts = pq.read_table(results / "labels" / "contacts", columns=["object_id", "point_object"]).to_pylist()
    points = defaultdict(list)
    for c in contacts:
        points[c["object_id"]].append(c["point_object"])
    print(f"\n| object | contacts | farthest from the mesh (mm) | beyond {1000 * _BOUND_M:.0f} mm |\n|---|---|---|---|")
    every = []
    for object_id in sorted(points):
        mesh = trimesh.load(mesh_of[object_id], force="mesh")
        _, distance, _ = trimesh.proximity.closest_point(mesh, np.asarray(points[object_id]))
        every.append(distance)
        print(f"| {object_id} | {len(distance)} | {1000 * distance.max():.1f} | {(distance > _BOUND_M).sum()} |")
    every = np.concatenate(every)
    print(f"| all | {len(every)} | {1000 * every.max():.1f} | {(every > _BOUND_M).sum()} |")


if __name__ == "__main__":
    main()
