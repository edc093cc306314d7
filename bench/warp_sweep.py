"""The warp backend's search against the CPU's, and its speed.

Agreement: on a labelled run's samples (``results``: the CPU backend's labels and the
scenes users open, whose models are the sweep's), MuJoCo Warp searches every
sample's damping ratio in tiles of ``--tile``; the bench prints the share of samples
where it chose the CPU's r and, where it did not, how far the CPU's displacement at
Warp's choice lies from the CPU's best (the issue's bound: 1 mm or 2 %).

Speed: samples a second of the Warp search for tiles of each ``--speed-tiles`` size
against ``mujoco.batch`` on ``--threads`` CPU threads, the same candidates and steps
(``--speed-steps`` of each candidate's 1 000, both sides), with the device's memory.
Where Warp sees no GPU it runs on its CPU device, and the figure is that device's:
no GPU figure.

    python bench/warp_sweep.py results [--samples 48] [--tile 48] [--speed-tiles 16,64] [--speed-steps 100]
"""

from __future__ import annotations

import argparse
import glob
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from forcelabel.config import load_settings
from forcelabel.labelling.scene import index_scene, load_model, n_steps
from forcelabel.labelling.sweep import coarse_candidates, simulate
from forcelabel.labelling.sweep_warp import TiledSimulator, require_warp, search_scenes, tile_scenes


def _samples(results: Path) -> dict[str, dict]:
    rows = {}
    for path in sorted(glob.glob(str(results / "labels" / "samples" / "*.parquet"))):
        for row in pq.read_table(path).to_pylist():
            if row["status"] == "labelled" and (results / "scenes" / row["sample_id"]).is_dir():
                rows[row["sample_id"]] = row
    return rows


def agreement(results: Path, settings, n: int, tile: int, threads: int) -> None:
    rows = _samples(results)
    ids = sorted(rows)[:n]
    dirs = [results / "scenes" / sid for sid in ids]
    config = settings.as_dict()
    config["sweep"]["warp"]["tile_samples"] = tile
    settings = load_settings(config)
    start = time.perf_counter()
    found = search_scenes(dirs, settings)
    seconds = time.perf_counter() - start
    same, near, far = 0, 0, []
    for sid, d, f in zip(ids, dirs, found):
        cpu_r = rows[sid]["dampratio"]
        cpu_best = rows[sid]["displacement_norm"]
        if f.dampratio == cpu_r:
            same += 1
            continue
        model = load_model(d)
        index = index_scene(model)
        at = simulate(model, index, np.array([f.dampratio]), n_steps(settings.scene)).scores[0]
        gap = at - cpu_best
        ok = gap <= max(0.001, 0.02 * cpu_best)
        near += ok
        if not ok:
            far.append((sid, cpu_r, f.dampratio, cpu_best, at))
    print(f"Warp search of {len(ids)} samples in tiles of {tile}: {seconds:.1f} s ({len(ids) / seconds:.3f} samples/s)")
    print(f"  chose the CPU's r: {same} of {len(ids)} ({100 * same / len(ids):.1f} %)")
    print(f"  elsewhere, the CPU's displacement at Warp's r within 1 mm or 2 % of its best: "
          f"{near} of {len(ids) - same}")
    for sid, cr, wr, best, at in far:
        print(f"    {sid}: CPU r {cr:.4g} ({best * 1000:.2f} mm), Warp r {wr:.4g} (CPU {at * 1000:.2f} mm there)")


def speed(results: Path, settings, sizes: list[int], steps: int, threads: int) -> None:
    warp, _ = require_warp()
    from mujoco import batch

    rows = _samples(results)
    ids = sorted(rows)
    device = settings.sweep.warp.device or ("cuda:0" if warp.get_cuda_device_count() > 0 else "cpu")
    n_cand = settings.sweep.coarse.n
    r = coarse_candidates(n_cand, settings.sweep.coarse.log_r_min, settings.sweep.coarse.log_r_max)
    print(f"device {device}; one stage ({n_cand} candidates) of {steps} steps a candidate, both sides")
    for k in sizes:
        dirs = [results / "scenes" / ids[i % len(ids)] for i in range(k)]
        model, tiles = tile_scenes(dirs, settings.sweep.warp.tile_gap_m)
        sim = TiledSimulator(model, tiles, n_cand, settings.sweep.warp.contacts_per_sample, device)
        sim.rollout(np.tile(r, (k, 1)), 1)  # compile
        start = time.perf_counter()
        sim.rollout(np.tile(r, (k, 1)), steps)
        w = time.perf_counter() - start
        mem = ""
        if device.startswith("cuda"):
            mem = f", GPU memory {warp.get_device(device).total_memory - warp.get_device(device).free_memory >> 20} MB"
        start = time.perf_counter()
        for d in dirs:
            m = load_model(d)
            index = index_scene(m)
            sims = batch.Batch(m, n_cand, nthread=threads)
            solref = sims.expand("geom_solref")
            solref[:, index.hand_geoms, 1] = r[:, None]
            sims.reset()
            sims.rollout(steps)
        c = time.perf_counter() - start
        print(f"  K = {k:5d}: Warp {k / w:8.3f} samples/s, CPU ({threads} threads) {k / c:8.3f} samples/s,"
              f" Warp/CPU {c / w:.2f}{mem}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("results", type=Path)
    parser.add_argument("--config", default="config.yaml")
    parser.add_argument("--samples", type=int, default=48)
    parser.add_argument("--tile", type=int, default=48)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--speed-tiles", default="16,64", help="tile sizes K to time (comma-separated; '' none)")
    parser.add_argument("--speed-steps", type=int, default=100)
    parser.add_argument("--no-agreement", action="store_true")
    args = parser.parse_args()
    settings = load_settings(args.config)
    require_warp()
    if not args.no_agreement:
        agreement(args.results, settings, args.samples, args.tile, args.threads)
    if args.speed_tiles:
        speed(args.results, settings, [int(k) for k in args.speed_tiles.split(",")], args.speed_steps, args.threads)


if __name__ == "__main__":
    main()
