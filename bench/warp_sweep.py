"""The warp backend's search against the CPU's, and its speed.

Agreement: on a labelled run's samples (``results``: the CPU backend's labels and the
scenes users open, whose models are the sweep's), MuJoCo Warp searches every
sample's damping ratio in tiles of ``--tile``; for each ``sweep.warp.cpu_candidates``
M up to ``--cpu-candidates`` the bench prints the share of samples where the backend
chose the CPU's r and, where it did not, whether the CPU's displacement at its choice
lies within 1 mm or 2 % of the CPU's best.

Speed: samples a second of the Warp search for tiles of each ``--speed-tiles`` size
against ``mujoco.batch`` on ``--threads`` CPU threads, the same candidates and steps
(``--speed-steps`` of each candidate's 1 000, both sides, each timed over its stepping
alone: the CPU's models and Warp's tile are built and compiled before the clock), with
the device's memory and the seconds Warp's tile took to build and compile (its kernels
the first time: Warp caches them);
a K whose geoms make more pairs than ``sweep.warp.max_geom_pairs`` is skipped, saying so.
Where Warp sees no GPU it runs on its CPU device, and the figure is that device's:
no GPU figure.

    python bench/warp_sweep.py results [--samples 48] [--tile 16] [--cpu-candidates 5] [--speed-tiles 16,64]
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
from forcelabel.labelling.sweep_warp import (
    TiledSimulator,
    geom_pairs,
    require_warp,
    scene_geoms,
    search_scenes,
    tile_groups,
    tile_scenes,
    warp_device,
)


def _samples(results: Path) -> dict[str, dict]:
    rows = {}
    for path in sorted(glob.glob(str(results / "labels" / "samples" / "*.parquet"))):
        for row in pq.read_table(path).to_pylist():
            if row["status"] == "labelled" and (results / "scenes" / row["sample_id"]).is_dir():
                rows[row["sample_id"]] = row
    return rows


def agreement(results: Path, settings, n: int, tile: int, threads: int, most: int) -> None:
    """The Warp search of ``n`` labelled samples in tiles of ``tile``, against the CPU's
    labels; for each ``cpu_candidates`` M of 1..``most``: the share of samples whose r is
    the CPU's, and the CPU's displacement at the r chosen elsewhere."""
    rows = _samples(results)
    ids = sorted(rows)[:n]
    dirs = [results / "scenes" / sid for sid in ids]
    settings = settings.updated({"sweep": {"warp": {"tile_samples": tile}}})
    start = time.perf_counter()
    found = search_scenes(dirs, settings)
    seconds = time.perf_counter() - start
    print(f"Warp search of {len(ids)} samples in tiles of {tile}: {seconds:.1f} s ({len(ids) / seconds:.3f} samples/s)")
    coarse_same = sum(f.best_coarse == int(np.argmin(rows[sid]["coarse_displacements"])) for sid, f in zip(ids, found))
    print(f"  the CPU's best coarse candidate: {coarse_same} of {len(ids)}")
    # the CPU's scores of Warp's `most` best fine candidates, once for every M
    ranked = []
    for sid, d, f in zip(ids, dirs, found):
        finite = np.flatnonzero(np.isfinite(f.fine_score))
        best = finite[np.argsort(f.fine_score[finite], kind="stable")][:most]
        model = load_model(d)
        scores = simulate(model, index_scene(model), f.fine_r[best], n_steps(settings.scene), nthread=threads).scores
        ranked.append((f.fine_r[best], scores))
    for m in range(1, most + 1):
        same, near, far = 0, 0, []
        for sid, (r, scores) in zip(ids, ranked):
            k = int(np.argmin(scores[:m]))
            cpu_r, cpu_best = rows[sid]["dampratio"], rows[sid]["displacement_norm"]
            if r[k] == cpu_r:
                same += 1
            elif scores[k] - cpu_best <= max(0.001, 0.02 * cpu_best):
                near += 1
            else:
                far.append(f"{sid} ({cpu_best * 1000:.2f} mm at the CPU's r, {scores[k] * 1000:.2f} mm at Warp's)")
        print(f"  cpu_candidates {m}: the CPU's r in {same} of {len(ids)} ({100 * same / len(ids):.1f} %); "
              f"elsewhere within 1 mm or 2 % of the CPU's displacement: {near} of {len(ids) - same}"
              + (f"; beyond: {', '.join(far)}" if far else ""))


def speed(results: Path, settings, sizes: list[int], steps: int, threads: int) -> None:
    warp, _ = require_warp()
    rows = _samples(results)
    ids = sorted(rows)
    device = warp_device(settings.sweep.warp.device)
    n_cand = settings.sweep.coarse.n
    r = coarse_candidates(n_cand, settings.sweep.coarse.log_r_min, settings.sweep.coarse.log_r_max)
    print(f"device {device}; one stage ({n_cand} candidates) of {steps} steps a candidate, both sides")
    for k in sizes:
        dirs = [results / "scenes" / ids[i % len(ids)] for i in range(k)]
        ngeoms = scene_geoms(dirs)
        ngeom = sum(ngeoms)
        if len(tile_groups(ngeoms, k, settings.sweep.warp.max_geom_pairs)) > 1:  # the search would split it
            print(f"  K = {k:5d}: skipped: {ngeom} geoms make {geom_pairs(ngeom) / 1e6:.0f} M pairs, over "
                  f"sweep.warp.max_geom_pairs ({settings.sweep.warp.max_geom_pairs / 1e6:.0f} M; MuJoCo Warp lists "
                  f"every pair as it builds the model; raise it with --max-geom-pairs where memory allows)")
            continue
        start = time.perf_counter()
        model, tiles = tile_scenes(dirs, settings.sweep.warp.tile_gap_m)
        sim = TiledSimulator(model, tiles, n_cand, settings.sweep.warp.contacts_per_sample, device)
        sim.rollout(np.tile(r, (k, 1)), 1)  # compile
        built = time.perf_counter() - start
        start = time.perf_counter()
        sim.rollout(np.tile(r, (k, 1)), steps)
        w = time.perf_counter() - start
        mem = ""
        if device.startswith("cuda"):
            mem = f", GPU memory {warp.get_device(device).total_memory - warp.get_device(device).free_memory >> 20} MB"
        models = [load_model(d) for d in dirs]  # compiled before the clock, as Warp's tile is built before it
        start = time.perf_counter()
        for m in models:
            simulate(m, index_scene(m), r, steps, nthread=threads)
        c = time.perf_counter() - start
        print(f"  K = {k:5d} ({ngeom} geoms): Warp {k / w:8.3f} samples/s, CPU ({threads} threads) {k / c:8.3f} "
              f"samples/s, Warp/CPU {c / w:.2f}{mem}; the tile built and its kernels compiled in {built:.1f} s")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("results", type=Path)
    parser.add_argument("--config", default="config.yaml")
    parser.add_argument("--samples", type=int, default=48)
    parser.add_argument("--tile", type=int, default=16)
    parser.add_argument("--cpu-candidates", type=int, default=5, help="agreement for each cpu_candidates up to this")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--speed-tiles", default="16,64", help="tile sizes K to time (comma-separated; '' none)")
    parser.add_argument("--speed-steps", type=int, default=100)
    parser.add_argument("--no-agreement", action="store_true")
    parser.add_argument("--max-geom-pairs", type=int, default=None,
                        help="sweep.warp.max_geom_pairs for this run (a larger K in one model, where memory allows)")
    args = parser.parse_args()
    settings = load_settings(args.config)
    if args.max_geom_pairs is not None:
        settings = settings.updated({"sweep": {"warp": {"max_geom_pairs": args.max_geom_pairs}}})
    require_warp()
    if not args.no_agreement:
        agreement(args.results, settings, args.samples, args.tile, args.threads, args.cpu_candidates)
    if args.speed_tiles:
        speed(args.results, settings, [int(k) for k in args.speed_tiles.split(",")], args.speed_steps, args.threads)


if __name__ == "__main__":
    main()
