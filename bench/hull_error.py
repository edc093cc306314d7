"""The object's decomposition error as a length, and what following the surface costs.

For each demo object (or mesh file given) and each CoACD threshold the object stage
may run (:func:`forcelabel.labelling.coacd_run.coacd_thresholds`), this runs
CoACD in this process (the config's other arguments), times it (CPU seconds), and
measures its hulls against the mesh (:func:`forcelabel.labelling.hull_error.hull_error`):
the mesh's surface buried in a hull (inside), the hulls' surface off the mesh
(outside), the mesh outside every hull (uncovered), at the config's quantile and at
the largest. The last table is what the object stage keeps under
``accuracy.max_error_m`` (:func:`forcelabel.labelling.decompose_object.kept_run`) and
what it costs against CoACD once at ``threshold``.

    python bench/hull_error.py [--objects mug,bowl] [--meshes a.obj,b.obj] [--config config.yaml]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from forcelabel.config import load_settings
from forcelabel.datasets.demo.objects import demo_objects
from forcelabel.labelling.coacd_run import coacd_hulls, coacd_params, coacd_thresholds
from forcelabel.labelling.decompose_object import kept_run
from forcelabel.labelling.hull_error import hull_error
from forcelabel.meshes import read_checked_mesh


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--objects", default="mug,bottle,can,box,ball,bowl", help="demo objects ('' for none)")
    ap.add_argument("--meshes", default="", help="mesh files, comma-separated")
    ap.add_argument("--config", default="config.yaml")
    args = ap.parse_args()

    obj = load_settings(args.config).decompose.object
    acc = obj.accuracy
    thresholds = coacd_thresholds(obj)
    meshes = {o.object_id: (np.asarray(o.mesh.vertices), np.asarray(o.mesh.faces))
              for o in demo_objects() if o.object_id in args.objects.split(",")}
    for path in filter(None, args.meshes.split(",")):
        meshes[Path(path).stem] = read_checked_mesh(path, merge=True)
    if not meshes:
        print("no objects: --objects or --meshes", file=sys.stderr)
        return 2

    q = float(acc.quantile)
    print("# CoACD's hulls against the mesh, as lengths (mm)\n")
    print(f"- CoACD arguments: {coacd_params(obj)}; thresholds {thresholds}")
    print(f"- error: quantile {q:g} of the distances at {acc.n_points} points drawn over the mesh and the hulls, "
          f"and the largest; bound max_error_m = {acc.max_error_m}\n")
    print("| object | threshold | hulls | CoACD CPU s | inside | outside | uncovered | largest inside / outside |")
    print("|---|---|---|---|---|---|---|---|")
    chosen = []
    for name, (v, f) in meshes.items():
        runs = []
        for threshold in thresholds:
            start = time.process_time()
            hulls = coacd_hulls(v, f, {**coacd_params(obj), "threshold": threshold})
            cpu = time.process_time() - start
            err = hull_error(v, f, hulls, int(acc.n_points), q)
            top = err if q == 1.0 else hull_error(v, f, hulls, int(acc.n_points), 1.0)
            runs.append((threshold, len(hulls), cpu, err))
            print(f"| {name} | {threshold:g} | {len(hulls)} | {cpu:.1f} | {err.inside_m * 1e3:.1f} | "
                  f"{err.outside_m * 1e3:.1f} | {err.uncovered_m * 1e3:.2f} | "
                  f"{top.inside_m * 1e3:.1f} / {top.outside_m * 1e3:.1f} |", flush=True)
        chosen.append((name, runs, kept_run([r[3] for r in runs], acc.max_error_m)))

    print("\n| object | kept threshold | hulls | error (mm) | CoACD CPU s, all runs | x CoACD once |")
    print("|---|---|---|---|---|---|")
    for name, runs, kept in chosen:
        spent = sum(r[2] for r in runs[: kept + 1])
        print(f"| {name} | {runs[kept][0]:g} | {runs[kept][1]} | {runs[kept][3].worst_m * 1e3:.1f} | "
              f"{spent:.1f} | {spent / max(runs[0][2], 1e-9):.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
