"""How the workflow's DAG scales: `snakemake -n` on a synthetic manifest of N samples.

The manifest names a few small object meshes (files with real content, since objects
are keyed by content) and one stand-in hand file per sample; nothing is simulated.
It times the dry-run of the whole DAG and of one `--batch` slice of it, with a job
per sample and stage or a job per shard (``execution.jobs``; docs/scaling.md),
and their peak resident memory, against the aim of 2 minutes and 2 GB. The objects
take turns row by row, so that every shard needs every object (a real dataset's
consecutive rows share an object: fewer inputs a shard).

    python bench/dag_scale.py [--samples 100000] [--objects 50] [--jobs shard] [--batches 20] [--hands mano]
"""

from __future__ import annotations

import argparse
import os
import random
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: The aim for a dry-run of the whole plan (issue 27, on 2 cores): 2 minutes, 2 GB.
AIM_S, AIM_MB = 120.0, 2048.0
HEADER = ("sample_id", "hand_mesh", "hand_labels", "side", "object_id", "object_mesh",
          "obj_x", "obj_y", "obj_z", "obj_qw", "obj_qx", "obj_qy", "obj_qz")


MANO_HEADER = ("mano_global_orient", "mano_hand_pose", "mano_transl", "mano_betas")


def write_manifest(folder: Path, n_samples: int, n_objects: int, hands: str = "mesh") -> Path:
    """A manifest of n_samples rows over n_objects distinct object files; hands "mesh"
    (a stand-in file each) or "mano" (MANO parameters, as GRAB's frames: no hand file)."""
    (folder / "objects").mkdir(parents=True)
    (folder / "hands").mkdir()
    for k in range(n_objects):
        (folder / "objects" / f"object{k:03d}.ply").write_text(f"stand-in object {k}\n")
    (folder / "hands" / "hand.labels.txt").write_text("0\n")
    if hands == "mano":
        lines = ["\t".join(("sample_id", "side", "object_id", "object_mesh", *HEADER[6:], *MANO_HEADER))]
        rng = random.Random(0)
        for i in range(n_samples):
            k = i % n_objects
            pose = " ".join(f"{rng.uniform(-0.5, 0.5):.6f}" for _ in range(45))
            lines.append("\t".join([f"s{i:07d}", "right", f"object{k:03d}", f"objects/object{k:03d}.ply",
                                    "0.0", "0.0", "0.0", "1.0", "0.0", "0.0", "0.0",
                                    "0.1 0.2 0.3", pose, "0.0 0.0 0.1", "0.5 -0.2"]))
        manifest = folder / "manifest.tsv"
        manifest.write_text("\n".join(lines) + "\n")
        return manifest
    lines = ["\t".join(HEADER)]
    for i in range(n_samples):
        hand = folder / "hands" / f"s{i:06d}.ply"
        hand.write_bytes(b"")
        k = i % n_objects
        lines.append("\t".join([f"s{i:06d}", f"hands/s{i:06d}.ply", "hands/hand.labels.txt", "right",
                                f"object{k:03d}", f"objects/object{k:03d}.ply",
                                "0.0", "0.0", "0.0", "1.0", "0.0", "0.0", "0.0"]))
    manifest = folder / "manifest.tsv"
    manifest.write_text("\n".join(lines) + "\n")
    return manifest


def dry_run(manifest: Path, results: Path, jobs: str, extra: list[str]) -> tuple[float, float, str]:
    """`snakemake -n` of the manifest: seconds, peak MB, and its job-count table."""
    configfile = results.parent / f"{jobs}.yaml"
    configfile.write_text(f"dataset: {manifest}\nresults: {results}\nexecution:\n  jobs: {jobs}\n")
    cmd = [sys.executable, "-m", "snakemake", "-s", str(ROOT / "Snakefile"), "-d", str(results.parent),
           "-n", "-j2", "--quiet", "rules", "--configfile", str(configfile), *extra]
    start = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    out = proc.stdout.read()
    _, status, usage = os.wait4(proc.pid, 0)
    seconds = time.perf_counter() - start
    if os.waitstatus_to_exitcode(status) != 0:
        raise RuntimeError(out[-3000:])
    return seconds, usage.ru_maxrss / 1024.0, out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=100_000)
    parser.add_argument("--objects", type=int, default=50)
    parser.add_argument("--batches", type=int, default=20, help="--batch slices of the large-dataset way")
    parser.add_argument("--skip-whole", action="store_true", help="skip the dry-run of the whole DAG")
    parser.add_argument("--jobs", choices=["sample", "shard"], default="shard", help="execution.jobs")
    parser.add_argument("--hands", choices=["mesh", "mano"], default="mesh",
                        help="hands as mesh files, or as MANO parameters (GRAB's frames)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="forcelabel-dag-") as tmp:
        tmp = Path(tmp)
        manifest = write_manifest(tmp / "data", args.samples, args.objects, args.hands)
        results = tmp / "wd" / "results"
        results.mkdir(parents=True)
        print(f"{args.samples} samples, {args.objects} objects, {args.hands} hands, execution.jobs: {args.jobs}")
        rows = []
        if not args.skip_whole:
            rows.append(("whole DAG", *dry_run(manifest, results, args.jobs, [])))
        if args.batches > 1:
            rows.append((f"--batch report=1/{args.batches}",
                         *dry_run(manifest, results, args.jobs, ["--batch", f"report=1/{args.batches}"])))
        for name, seconds, mb, out in rows:
            jobs = [line for line in out.splitlines() if line.startswith("total")]
            total = jobs[-1].split()[-1] if jobs else "?"
            within = seconds <= AIM_S and mb <= AIM_MB
            print(f"| {name} | {total} jobs | {seconds:.1f} s | {mb:.0f} MB | "
                  f"{'within' if within else 'beyond'} the aim of {AIM_S:.0f} s and {AIM_MB:.0f} MB |")


if __name__ == "__main__":
    main()
