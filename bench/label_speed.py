"""How fast forcelabel labels, against the plain way and against MuJoCo's own limit.

On the same demo samples, the same machine and in one run it times

- baseline: the method as its authors' code does it: for each candidate a reset and
  a Python loop of ``mj_step``, then a rerun of the chosen candidate that reads every
  step's contacts in Python;
- ours: forcelabel's stages as the Snakemake rules run them, both ways:
  ``execution.jobs: shard`` (one ``forcelabel label-shard`` process for all the
  samples) and ``execution.jobs: sample`` (one ``forcelabel`` command per stage and
  sample: decompose-hand, scene, sweep, label; the shard command's time shared);
- limit: raw stepping of the same models and candidates in one
  ``mujoco.batch.Batch`` on the same threads, in the sweep's order (greatest r
  first), recording nothing but qpos; and once more least r first, to show what
  the order gains;

and prints per-sample seconds, the ratios baseline/ours and ours/limit, the share of
a sample's time that is not physics, the shard job's wall time over its own sweeps' (from
its last log line: one process at one moment, free of the drift between two timings),
the sweeps over the limit (each sample's sweep and its raw stepping timed one after the
other), their product (ours / limit, drift-free), CoACD calls against distinct objects,
and the peak resident memory of a labelling job (CoACD's child excluded).

    python bench/label_speed.py [--samples 24] [--per-sample-jobs 6] [--threads 2] [--seed 0] [--repeat 3]
                                [--idle-helper]

"ours" is the default ``execution.jobs: shard``: one ``forcelabel label-shard``
process for all the samples (a shard of them; real shards hold
``shard.samples_per_shard`` = 64), run with ``keep_intermediate`` so that the limit
and the baseline step the candidates it chose (that skips deleting two small files a
sample). The per-stage jobs run for the first ``--per-sample-jobs`` samples.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

# Jobs are started by a small launcher process, started before this script imports
# anything large: a child forked from a large process counts the parent's pages in
# its peak resident memory.
_LAUNCHER_CODE = """
import json, os, subprocess, sys, time
for line in sys.stdin:
    cmd = json.loads(line)
    start = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    err = proc.stderr.read()
    _, status, usage = os.wait4(proc.pid, 0)
    print(json.dumps([time.perf_counter() - start, usage.ru_maxrss / 1024.0,
                      os.waitstatus_to_exitcode(status), err.decode(errors='replace')[-2000:]]), flush=True)
"""
_LAUNCHER = subprocess.Popen([sys.executable, "-c", _LAUNCHER_CODE], stdin=subprocess.PIPE,
                             stdout=subprocess.PIPE, text=True)

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from mujoco import batch  # noqa: E402

from forcelabel.config import Settings, default_settings  # noqa: E402
from forcelabel.datasets.demo.dataset import write_demo  # noqa: E402
from forcelabel.datasets.prepare import prepare_manifest, read_prepared  # noqa: E402
from forcelabel.files import load_npz  # noqa: E402
from forcelabel.labelling.decompose_object import run_decompose_object  # noqa: E402
from forcelabel.labelling.paths import SAMPLE_FILES, sample_paths  # noqa: E402
from forcelabel.labelling.scene import index_scene, load_model, n_steps  # noqa: E402
from forcelabel.labelling.sweep import batch_order, set_dampratio, sweep_dampratio  # noqa: E402


def run_job(cmd: list[str], stderr: list[str] | None = None) -> tuple[float, float]:
    """Run one command (through the launcher); its wall seconds and peak resident MB
    (``stderr``: the tail of its stderr appended to it)."""
    _LAUNCHER.stdin.write(json.dumps(cmd) + "\n")
    _LAUNCHER.stdin.flush()
    seconds, mb, rc, err = json.loads(_LAUNCHER.stdout.readline())
    if rc != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed: {err}")
    if stderr is not None:
        stderr.append(err)
    return seconds, mb


def ours(prepared, sample_id: str, work: Path, config_json: str, threads: int) -> tuple[float, float, dict]:
    """The rules' commands for one sample: seconds, peak MB, and seconds per stage."""
    fl = [sys.executable, "-m", "forcelabel.cli"]
    paths = sample_paths(work, sample_id, prepared.key(sample_id))
    manifest = str(work / "manifest.parquet")
    cfg = ["--config-json", config_json]
    jobs = {
        "decompose_hand": fl + ["decompose-hand", "--manifest", manifest, "--sample", sample_id,
                                "--out", str(paths["hand_hulls"])] + cfg,
        "scene": fl + ["scene", "--manifest", manifest, "--sample", sample_id, "--hand-hulls", str(paths["hand_hulls"]),
                      "--object-hulls", str(paths["object_hulls"]), "--out", str(paths["work_scene"])] + cfg,
        "sweep": fl + ["sweep", "--scene", str(paths["work_scene"]), "--out", str(paths["sweep"]),
                       "--threads", str(threads)] + cfg,
        "label": fl + ["label", "--manifest", manifest, "--sample", sample_id, "--scene", str(paths["work_scene"]),
                        "--sweep", str(paths["sweep"]), "--object-hulls", str(paths["object_hulls"]),
                        "--out", str(paths["labels"]),
                        "--viewer-scene", str(paths["scene"])] + cfg,
    }
    stages, peak = {}, 0.0
    for stage, cmd in jobs.items():
        seconds, mb = run_job(cmd)
        stages[stage] = seconds
        peak = max(peak, mb)
    return sum(stages.values()), peak, stages


def baseline(model, index, settings: Settings) -> tuple[float, float]:
    """The plain way for one sample: seconds, and the chosen damping ratio."""
    nstep = n_steps(settings.scene)
    start = time.perf_counter()
    chosen = sweep_dampratio(model, index, settings.sweep, settings.scene, plain=True).dampratio
    # the rerun of the chosen candidate, reading every step's contacts in Python
    set_dampratio(model, index, chosen)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    force = np.zeros(6)
    record = []
    for _ in range(nstep):
        mujoco.mj_step(model, data)
        step = []
        for c in range(data.ncon):
            mujoco.mj_contactForce(model, data, c, force)
            con = data.contact[c]
            step.append((con.pos.copy(), con.frame.copy(), force[:3].copy(), int(con.geom[0]), int(con.geom[1])))
        record.append((data.xipos[index.object_body].copy(), step))
    return time.perf_counter() - start, chosen


def limit(model, index, candidates: list[np.ndarray], nstep: int, threads: int, ordered: bool = True) -> float:
    """Raw stepping of the same candidates (each stage's damping ratios) in one
    Batch per stage, recording only qpos: seconds. ``ordered``: handed to the
    threads in the sweep's order (greatest r first, ``batch_order``); otherwise in
    the candidates' own order (least r first)."""
    seconds = 0.0
    for dampratios in candidates:
        n = len(dampratios)
        sims = batch.Batch(model, n, nthread=threads)
        solref = sims.expand("geom_solref")
        order = batch_order(dampratios) if ordered else np.arange(n)
        solref[:, index.hand_geoms, 1] = np.asarray(dampratios)[order, None]
        sims.reset()
        out = np.empty((n, nstep, model.nq))
        start = time.perf_counter()
        sims.rollout(nstep, record=("qpos",), out={"qpos": out})
        seconds += time.perf_counter() - start
    return seconds


def label_shard(manifest: Path, results: Path, object_hulls: Path, config_json: str, n: int, threads: int,
                keep_intermediate: bool, idle_helper: bool) -> tuple[float, float, float]:
    """One ``forcelabel label-shard`` process for the manifest's first ``n`` samples
    (one shard of n; ``idle_helper``: its execution.idle_helper): seconds, peak MB, and
    the seconds of its sweeps (its own last log line)."""
    import shutil

    from forcelabel.labelling.label_shard import read_summary_lines

    shutil.copytree(object_hulls, results / "work" / "object_hulls")
    cfg = json.loads(config_json) | {"shard": {"samples_per_shard": n, "keep_intermediate": keep_intermediate}}
    err: list[str] = []
    seconds, mb = run_job([sys.executable, "-m", "forcelabel.cli", "label-shard", "--manifest", str(manifest),
                           "--shard", "0", "--results", str(results), "--threads", str(threads),
                           "--samples-out", str(results / "s.parquet"), "--contacts-out", str(results / "c.parquet"),
                           "--config-json", json.dumps(cfg), "--idle-helper", str(int(idle_helper))], err)
    found = read_summary_lines(err[0])
    return seconds, mb, found[-1].sweeps_s if found else float("nan")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=24, help="demo samples (4 per object for 24)")
    parser.add_argument("--per-sample-jobs", type=int, default=6,
                        help="of which the first this many also run as a process per stage")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", default=None, help="also write the figures to this JSON file")
    parser.add_argument("--repeat", type=int, default=3,
                        help="turns of limit, ours, limit; the median of their ratios counts")
    parser.add_argument("--idle-helper", action="store_true",
                        help="the shard jobs with execution.idle_helper: true (default: false, the config's)")
    args = parser.parse_args()

    settings = default_settings().updated({"demo": {"seed": args.seed, "n_grasps": args.samples}})
    config_json = json.dumps(settings.as_dict("world", "hand", "decompose", "scene", "sweep", "label"))
    with tempfile.TemporaryDirectory(prefix="forcelabel-bench-") as tmp:
        work = Path(tmp)
        manifest = write_demo(work / "demo", settings)
        prepare_manifest(manifest, work / "manifest.parquet")
        prepared = read_prepared(work / "manifest.parquet")
        meshes = prepared.mesh_of_key()
        coacd_calls = 0
        cached = settings.updated({"decompose": {"object": {"cache": str(work / "cache")}}})
        for key, mesh in meshes.items():
            result = run_decompose_object(mesh, work / SAMPLE_FILES["object_hulls"].format(key=key), cached)
            coacd_calls += not result.cache_hit
        # a second pass over every sample's object: the cache must answer all of them
        for sample in prepared.samples:
            result = run_decompose_object(sample.object_mesh, work / "cache-check.npz", cached)
            coacd_calls += not result.cache_hit
        object_hulls = work / "work" / "object_hulls"
        samples = prepared.samples
        n, k = len(samples), min(args.per_sample_jobs, len(samples))

        # ours, execution.jobs: shard (the default): one process labels all the samples
        # as one shard (its sweeps kept, to give the limit and the check their candidates)
        # ours and the limit take turns: each turn times the limit, then ours, then the
        # limit again, and its ratio is ours over the mean of the two limits beside it (a
        # shared machine's speed drifts by 10-40 % over minutes: a ratio of neighbours
        # stays put where the fastest of each does not); the median of the turns counts
        shard_dir = work / "shard-mode"
        t_one, mb_one, _ = label_shard(work / "manifest.parquet", shard_dir, object_hulls, config_json, n,
                                       args.threads, keep_intermediate=True, idle_helper=args.idle_helper)
        models = {}
        for sample in samples:
            model = load_model(shard_dir / "work" / "scenes" / sample.sample_id)
            sweep = load_npz(shard_dir / "work" / "sweep" / f"{sample.sample_id}.npz")
            models[sample.sample_id] = (model, index_scene(model), [sweep["coarse_dampratios"],
                                                                    sweep["fine_dampratios"]], sweep)

        nstep = n_steps(settings.scene)

        def limits_now(ordered: bool = True) -> dict[str, float]:
            return {sid: limit(model, index, candidates, nstep, args.threads, ordered)
                    for sid, (model, index, candidates, _) in models.items()}

        before = limits_now()
        limits = dict(before)  # each sample's fastest limit over every timing, for the table
        turns, order_gain, own = [], [], []
        for turn in range(args.repeat):
            again = work / f"shard-mode-{turn + 1}"
            t, mb, swept = label_shard(work / "manifest.parquet", again, object_hulls, config_json, n, args.threads,
                                       keep_intermediate=True, idle_helper=args.idle_helper)
            own.append(t / swept)  # the job over its own sweeps: one process, one moment, no drift between
            after = limits_now()
            unordered = limits_now(ordered=False)
            turns.append(t / n / ((sum(before.values()) + sum(after.values())) / 2 / n))
            order_gain.append(sum(unordered.values()) / sum(after.values()))
            print(f"turn {turn + 1}: ours {t / n:.2f} s a sample, limit {sum(before.values()) / n:.2f} before "
                  f"and {sum(after.values()) / n:.2f} after: ours / limit {turns[-1]:.3f}; the job over its own "
                  f"sweeps {own[-1]:.3f}", flush=True)
            t_one, mb_one = min(t_one, t), max(mb_one, mb)
            limits = {sid: min(limits[sid], after[sid]) for sid in limits}
            if turn + 1 < args.repeat:
                before = limits_now()  # the limit timed just before the next turn's ours
                limits = {sid: min(limits[sid], before[sid]) for sid in limits}
        ratio, gain = float(np.median(turns)), float(np.median(order_gain))

        # the sweeps over the limit, paired: each sample's sweep (forcelabel's, recording
        # every step's state) and its raw stepping timed one after the other, seconds
        # apart, the order alternating; with the job over its own sweeps (one process, one
        # moment) this gives ours / limit as two factors that the machine's drift between
        # timings minutes apart does not reach
        paired_sweep, paired_limit = 0.0, 0.0
        for rnd in range(2):
            for k_sample, (model, index, candidates, _) in enumerate(models.values()):
                for run in (("sweep", "limit") if (rnd + k_sample) % 2 == 0 else ("limit", "sweep")):
                    if run == "sweep":
                        start = time.perf_counter()
                        sweep_dampratio(model, index, settings.sweep, settings.scene, nthread=args.threads)
                        paired_sweep += time.perf_counter() - start
                    else:
                        paired_limit += limit(model, index, candidates, nstep, args.threads)
        sweeps_over_limit = paired_sweep / paired_limit
        drift_free = float(np.median(own)) * sweeps_over_limit

        rows = []
        for sample in samples:
            scene = shard_dir / "work" / "scenes" / sample.sample_id
            _, index, _, sweep = models[sample.sample_id]
            t_limit = limits[sample.sample_id]
            t_base, chosen = baseline(load_model(scene), index, settings)
            same = chosen == float(sweep["dampratio"])
            rows.append((sample.sample_id, t_base, t_limit, same))
            print(f"{sample.sample_id:34s} baseline {t_base:7.2f} s  limit {t_limit:6.2f} s  same r: {same}",
                  flush=True)

        # ours, execution.jobs: sample: a process per stage, for the first k samples,
        # then the shard command; and the same k samples as one shard job, to compare bytes
        per_job, peak = [], mb_one
        for sample in samples[:k]:
            t_ours, mb, stages = ours(prepared, sample.sample_id, work, config_json, args.threads)
            per_job.append((t_ours, stages))
            peak = max(peak, mb)
        labels = [str(work / "work" / "labels" / f"{s.sample_id}.npz") for s in samples[:k]]
        t_shard, mb_shard = run_job([sys.executable, "-m", "forcelabel.cli", "shard",
                                     "--manifest", str(work / "manifest.parquet"),
                                     "--labels", *labels, "--samples-out", str(work / "s.parquet"),
                                     "--contacts-out", str(work / "c.parquet"), "--config-json", config_json])
        check = work / "check"
        label_shard(work / "manifest.parquet", check, object_hulls, config_json, k, args.threads,
                    keep_intermediate=False, idle_helper=args.idle_helper)
        same_bytes = all((check / f).read_bytes() == (work / f).read_bytes() for f in ("s.parquet", "c.parquet"))

    base = sum(r[1] for r in rows) / n
    lim = sum(r[2] for r in rows) / n
    our = t_one / n
    base_k = sum(r[1] for r in rows[:k]) / k
    lim_k = sum(r[2] for r in rows[:k]) / k
    per_sample = sum(t for t, _ in per_job) / k + t_shard / k
    peak = max(peak, mb_shard)
    stage_mean = {s: sum(st[s] for _, st in per_job) / k for s in per_job[0][1]}
    print()
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"threads {args.threads}, MuJoCo {mujoco.__version__}; {n} samples ({k} of them also as per-stage jobs)")
    print("| per sample | seconds |")
    print("|---|---|")
    print(f"| baseline (mj_step loops, Python contact reads) | {base:.2f} |")
    print(f"| ours, execution.jobs: shard (default; one process, {n} samples; fastest of {args.repeat + 1}) "
          f"| {our:.2f} |")
    print(f"| limit (raw Batch stepping, same candidates, greatest r first; fastest of {args.repeat + 1}) "
          f"| {lim:.2f} |")
    print(f"| first {k} samples: baseline | {base_k:.2f} |")
    print(f"| first {k} samples: ours, execution.jobs: sample (a process per stage) | {per_sample:.2f} |")
    for stage, seconds in stage_mean.items():
        print(f"| - {stage} | {seconds:.2f} |")
    print(f"| - shard (shared) | {t_shard / k:.2f} |")
    print(f"| first {k} samples: limit | {lim_k:.2f} |")
    print(f"baseline / ours = {base / our:.2f}   (target >= 1.8; per-stage jobs: {base_k / per_sample:.2f})")
    print(f"ours / limit    = {ratio:.2f}   (target <= 1.10; the median of {args.repeat} turns, "
          f"{min(turns):.2f} to {max(turns):.2f}; the fastest of each: {our / lim:.2f}; "
          f"per-stage jobs: {per_sample / lim_k:.2f})")
    print(f"not physics     = {100 * (1 - 1 / ratio):.0f} % of a sample's time")
    print(f"the job over its own sweeps = {float(np.median(own)):.3f}   (the median of the turns: the process's whole "
          f"wall time over its sweeps', in one process, so no drift between two timings; its sweeps record every "
          f"step's state, which the limit does not)")
    print(f"the sweeps over the limit = {sweeps_over_limit:.3f}   (each sample's sweep and its raw stepping timed "
          f"one after the other in this process, twice, the order alternating)")
    print(f"ours / limit, drift-free = {drift_free:.3f}   (target <= 1.10; the job over its own sweeps times the "
          f"sweeps over the limit: two factors each timed at one moment)")
    print(f"greatest r first: raw stepping {gain:.2f} x as fast as least r first (the median of the turns)")
    print(f"CoACD calls     = {coacd_calls} for {len(meshes)} distinct objects and {n} samples")
    print(f"peak RSS of a labelling job = {peak:.0f} MB   (target <= 400)")
    print(f"same chosen damping ratio as the baseline: {sum(r[3] for r in rows)} of {n}")
    print(f"shard-mode tables byte-identical to the per-stage jobs': {same_bytes}")
    if args.json:
        Path(args.json).write_text(json.dumps({
            "baseline_s": base, "ours_s": our, "limit_s": lim, "ours_over_limit": ratio, "turns": turns,
            "job_over_own_sweeps": own, "sweeps_over_limit": sweeps_over_limit,
            "ours_over_limit_drift_free": drift_free,
            "order_gain": gain, "per_stage_jobs_s": per_sample,
            "per_stage_baseline_s": base_k, "per_stage_limit_s": lim_k, "stages_s": stage_mean,
            "shard_s": t_shard / k, "coacd_calls": coacd_calls, "distinct_objects": len(meshes),
            "peak_rss_mb": peak, "samples": n, "per_stage_samples": k,
        }, indent=2))


if __name__ == "__main__":
    main()
