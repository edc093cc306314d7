"""Seconds and peak memory per batch of 20 generated grasps (docs/method.md 8b), on CPU.

One object of a trained run (its model and the object's mesh), one batch of
``optimise.batch_size`` grasps (rotations x draws of the object) by the force-aware
method, each case in a fresh process on ``--threads`` cores: the optimisation as the
project runs it, and as the method alone specifies it (no hand-vertex penetration
term; the baseline of the ratio). Prints seconds per batch, peak resident memory, the
ratio, and the paper's figure beside them (41.7 s and 1.69 GB per batch of 20 on an
RTX 4090); the target on 2 CPU cores is 60 s.

    python bench/optimise.py --results results --object ball [--threads 2]
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def _one(results: Path, object_id: str, threads: int, extra: dict) -> dict:
    import torch

    torch.set_num_threads(threads)
    from forcelabel.config import load_settings
    from forcelabel.datasets.prepare import read_prepared
    from forcelabel.generation.optimise import optimise_object

    prepared = read_prepared(results / "manifest.parquet")
    mesh = next(s.object_mesh for s in prepared.samples if s.object_id == object_id)
    settings = load_settings({"optimise": {"rotations": 5, "draws": 4, "batch_size": 20, **extra}})
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        seconds = optimise_object(results / "model", object_id, mesh, None, out, settings, device="cpu",
                                  progress=False, label=False)
        wall = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return {"batch_s": seconds["force_aware"] * 20, "wall_s": wall, "peak_gb": peak / 2**20,
            "model_gb": before / 2**20}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--results", default="results", help="a trained run's results folder")
    ap.add_argument("--object", default="ball", help="the object's id")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--case", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.case is not None:
        print(json.dumps(_one(Path(args.results), args.object, args.threads, json.loads(args.case))))
        return
    cases = {"method's terms alone": {"w_pene_hand": 0.0}, "forcelabel (hand-vertex term)": {}}
    out = {}
    for name, extra in cases.items():
        proc = subprocess.run([sys.executable, __file__, "--results", args.results, "--object", args.object,
                               "--threads", str(args.threads), "--case", json.dumps(extra)],
                              capture_output=True, text=True, check=True)
        out[name] = json.loads(proc.stdout.strip().splitlines()[-1])
        r = out[name]
        print(f"{name:32s} {r['batch_s']:7.1f} s per batch of 20   peak {r['peak_gb']:.2f} GB "
              f"(before the optimisation {r['model_gb']:.2f} GB)")
    base, ours = out["method's terms alone"], out["forcelabel (hand-vertex term)"]
    print(f"ratio forcelabel / method alone: {ours['batch_s'] / base['batch_s']:.2f} x time, "
          f"{ours['peak_gb'] / base['peak_gb']:.2f} x peak memory")
    print(f"against the 60 s target on {args.threads} cores: {ours['batch_s'] / 60:.2f}; "
          f"the paper (RTX 4090): 41.7 s, 1.69 GB")


if __name__ == "__main__":
    main()
