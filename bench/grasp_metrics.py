"""Seconds per grasp of each grasp metric, on a labelled run's grasps.

For the first N grasps of a run (its prepared manifest and object hulls), one process,
one core: the field's SD (PyBullet) on the hulls as CoACD left them (the baseline) and
on the hulls reduced to ``decompose.object.max_ch_vertex`` vertices (ours, what the
stage runs), PD with CR, exact IV, the voxel protocol's IV, and the joints; the ratio
of the two SDs' costs and how far their values lie apart.

    python bench/grasp_metrics.py --results results [--n 24]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from forcelabel.config import default_settings
from forcelabel.datasets.prepare import read_prepared
from forcelabel.labelling.hull_file import load_hulls
from forcelabel.labelling.scene import object_com
from forcelabel.meshes import read_checked_mesh
from forcelabel.scoring.displacement import simulation_displacement
from forcelabel.scoring.grasp_metrics import object_hull_path, score_grasp


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--results", default="results", help="a labelled run's results folder")
    ap.add_argument("--n", type=int, default=24, help="grasps to time")
    args = ap.parse_args()
    settings = default_settings()
    results = Path(args.results)
    prepared = read_prepared(results / "manifest.parquet")
    samples = prepared.samples[: args.n]
    sd = settings.metrics.sd
    limit = int(settings.decompose.object.max_ch_vertex)
    full_s, ours_s, diff, per_metric = [], [], [], {}
    for s in samples:
        path = object_hull_path(prepared.key(s.sample_id), s.object_mesh, results / "work" / "object_hulls",
                                settings.decompose.object)
        if path is None:
            print(f"{s.sample_id}: no hulls, skipped")
            continue
        hulls, _ = load_hulls(path)
        hand_v, hand_f = read_checked_mesh(s.hand_mesh)
        com = object_com(hulls)
        t0 = time.perf_counter()
        full = simulation_displacement(hand_v, hand_f, hulls, s.position, s.quaternion, com, sd)
        full_s.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        ours = simulation_displacement(hand_v, hand_f, hulls, s.position, s.quaternion, com, sd, limit)
        ours_s.append(time.perf_counter() - t0)
        diff.append(abs(full - ours) * 100)
        _, seconds = score_grasp(s, path, settings)
        for k, v in seconds.items():
            per_metric.setdefault(k, []).append(v)
        print(f"{s.sample_id:32s} SD {100 * ours:6.2f} cm ({100 * full:6.2f} on full hulls); "
              f"{full_s[-1]:6.2f} s full, {ours_s[-1]:5.2f} s reduced", flush=True)
    n = len(ours_s)
    print(f"\n{n} grasps, seconds per grasp (one core):")
    for k, v in per_metric.items():
        print(f"  {k:10s} {np.mean(v):.3f}")
    print(f"  total      {sum(np.mean(v) for v in per_metric.values()):.3f}")
    print(f"SD on full CoACD hulls {np.mean(full_s):.3f} s, reduced to {limit} vertices {np.mean(ours_s):.3f} s: "
          f"baseline / ours = {np.mean(full_s) / np.mean(ours_s):.2f}; |SD difference| median "
          f"{np.median(diff):.3f} cm, max {np.max(diff):.3f} cm")


if __name__ == "__main__":
    main()
