"""The oracle benchmark of grasp generation (docs/method.md 8b): the methods fed the true maps.

Learning is taken out: each held-out labelled grasp's own maps (contact, part and force,
its points shard's row) are what the model would ideally predict. From the same maps,
three ways to start and fit the hand (forcelabel.generation.optimise):

- ``force_aware``: keypoints chosen by the true force map, the keypoint term on;
- ``uniform``: the same, with each grasp's total force spread evenly over its contact
  points (what the force map's shape adds, the total kept);
- ``baseline``: the contact and part maps alone (the paper's baseline).

The grasps are the stable, unflagged samples of the held-out objects (the training split
of the config: ``train.test_fraction``, ``split_seed``, or ``train.test_objects``), each
posed as it was labelled (gravity -z), at most ``--grasps`` of them (sample-id order).
Each generated hand is scored by the field's metrics (forcelabel.scoring: SD, PD, IV),
and the methods are compared pair by pair over the same grasps: the mean difference of
SD with a 95 % bootstrap interval, the grasps where the first moves less, and the
Wilcoxon signed-rank test. Penetration (PD, IV) stands beside every SD; the dataset's
own grasps' metrics are the reference row.

    python bench/oracle.py --results results/demo-large [--config .test/demo-large/config.yaml]
                           [--grasps 120] [--threads 2] [--batch-size 120] [--out oracle.json]
                           [--methods force_aware,baseline] [--set optimise.w_kp=20 ...]
                           [--against oracle.json]

A setting of the force branch is measured by ``--set`` (a dotted config key and a YAML
value, applied to every method this run fits) with ``--methods force_aware`` and
``--against`` an earlier run's JSON (``--out``): the methods this run does not fit are
read from it, grasp by grasp (the same held-out grasps, checked), so a variant of
force_aware costs one method's time, paired against the baseline of the defaults.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import pyarrow.dataset as ds
import torch

METHODS = ("force_aware", "uniform", "baseline")
PAIRS = (("force_aware", "baseline"), ("force_aware", "uniform"), ("uniform", "baseline"))
_BOOTSTRAP = 10_000


def held_out_rows(points_dir: Path, settings, n_max: int) -> list[dict]:
    """The stable, unflagged points rows of the held-out objects, in sample-id order, at
    most ``n_max``."""
    from forcelabel.learning.dataset import split_objects

    table = ds.dataset(points_dir).to_table(columns=["object_id"])
    t = settings.train
    _, test = split_objects(table.column("object_id").to_pylist(), float(t.test_fraction), int(t.split_seed),
                            t.test_objects)
    keep = (ds.field("stable") & ~ds.field("flagged")) & ds.field("object_id").isin(test)
    rows = ds.dataset(points_dir).to_table(filter=keep).to_pylist()
    rows.sort(key=lambda r: r["sample_id"])
    return rows[:n_max]


def true_grasp(k: int, row: dict):
    """The :class:`~forcelabel.generation.optimise.Grasp` of a points row: its object as
    labelled (world = R (p - com), gravity -z) and its true maps."""
    from forcelabel.generation.optimise import Grasp

    rot = np.asarray(row["rotation"], dtype=np.float64).reshape(3, 3)
    com = np.asarray(row["com"], dtype=np.float64)
    points = np.asarray(row["points"], dtype=np.float64)
    normals = np.asarray(row["normals"], dtype=np.float64)
    force = np.asarray(row["force"], dtype=np.float64)
    maps = {"contact": np.asarray(row["contact"], dtype=np.float64), "part": np.asarray(row["part"], dtype=np.int64),
            "force": force, "force_class": (force > 0).astype(np.int64)}
    return Grasp(k, 0, rot, (points - com) @ rot.T, normals @ rot.T, maps)


def uniform_force(grasp, contact_threshold: float):
    """The grasp with its total force spread evenly over its contact points (C_i > C_th)."""
    from dataclasses import replace

    maps = dict(grasp.maps)
    on = maps["contact"] > contact_threshold
    force = np.zeros_like(maps["force"])
    if on.any():
        force[on] = maps["force"].sum() / on.sum()
    maps["force"] = force
    return replace(grasp, maps=maps)


def _plain(value):
    """A metrics row's numpy value as JSON's (a number or a list)."""
    return value.tolist() if hasattr(value, "tolist") else str(value)


def parse_set(items: list[str]) -> dict:
    """``["optimise.w_kp=20", ...]`` as a nested mapping of config changes (each value
    read as YAML: ``20`` a number, ``force`` a string, ``[1, 3]`` a list)."""
    import yaml

    changes: dict = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise SystemExit(f"--set {item!r}: expected KEY=VALUE, for example optimise.w_kp=20")
        *parents, leaf = key.split(".")
        node = changes
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = yaml.safe_load(value)
    return changes


def paired(a: np.ndarray, b: np.ndarray, seed: int = 0) -> dict:
    """SD of method a against method b over the same grasps (cm, (n,) each): the mean
    difference a - b with its 95 % bootstrap interval, the share where a moves less, and
    the Wilcoxon signed-rank test's two-sided p."""
    from scipy.stats import wilcoxon

    d = np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64)
    rng = np.random.default_rng(seed)
    means = d[rng.integers(0, len(d), size=(_BOOTSTRAP, len(d)))].mean(axis=1)
    lo, hi = np.quantile(means, [0.025, 0.975])
    p = float(wilcoxon(d).pvalue) if np.any(d != 0) else 1.0
    return {"n": int(len(d)), "mean_diff_cm": float(d.mean()), "ci95_cm": [float(lo), float(hi)],
            "a_better": float(np.mean(d < 0)), "wilcoxon_p": p}


def generate_and_score(method: str, grasps_by_object: dict, manifest_rows: dict, results: Path, settings,
                       out_dir: Path, threads: int) -> dict[str, dict]:
    """Fit the hands of ``method`` to every grasp and score them: sample id (the labelled
    grasp's) -> metrics row."""
    from forcelabel.datasets.prepare import prepare
    from forcelabel.generation.fit import term_weights
    from forcelabel.generation.optimise import HandFit, method_keypoints, optimise_method, write_method
    from forcelabel.hand import make_hand
    from forcelabel.scoring.grasp_metrics import score_grasps

    o = settings.optimise
    meta = {"points": settings.points.as_dict(), "gravity_m_s2": list(settings.world.gravity_m_s2),
            "object_mass_kg": float(settings.decompose.object_mass_kg), "train": settings.train.as_dict()}
    hand = make_hand(settings)
    fit = HandFit(hand)
    fit_as = "baseline" if method == "baseline" else "force_aware"
    items = [item for _, group in sorted(grasps_by_object.items()) for item in group]
    grasps = [g for _, g in items]
    if method == "uniform":
        grasps = [uniform_force(g, float(settings.points.contact_threshold)) for g in grasps]
    keypoints = method_keypoints(fit_as, grasps, o, meta)
    poses, terms, _ = optimise_method(fit_as, grasps, keypoints, fit, o, torch.device("cpu"), False,
                                      float(settings.points.contact_threshold))
    weights = term_weights(o, use_keypoints=fit_as == "force_aware")
    weighted = {k: float(np.median([w * t[k] for t in terms])) for k, w in weights.items() if k in terms[0]}
    print(f"  {method}: each loss term at the end, weighted, median over the grasps: "
          + ", ".join(f"{k} {v:.3g}" for k, v in weighted.items()))
    out, failed = {}, []
    start = 0
    for object_id, group in sorted(grasps_by_object.items()):
        span = slice(start, start + len(group))
        start += len(group)
        rows = [r for r, _ in group]
        first = manifest_rows[rows[0]["sample_id"]]
        com = np.asarray(rows[0]["com"], dtype=np.float64)
        manifest, written = write_method(out_dir / method, method, object_id, results / first["object_mesh"], hand,
                                         com, grasps[span], keypoints[span], poses[span], terms[span], 0.0)
        samples = prepare(manifest).samples
        hulls = [results / "work" / "object_hulls" / f"{rows[0]['object_key']}.npz"] * len(samples)
        scored, _ = score_grasps(samples, hulls, settings, threads=threads, progress=False)
        by_id = {s["sample_id"]: s for s in scored}
        for r, w in zip(rows, written):
            out[r["sample_id"]] = {**by_id[w["sample_id"]], "start": w["start"]}
            if by_id[w["sample_id"]]["status"] != "scored":
                failed.append(f"{r['sample_id']}: {by_id[w['sample_id']]['failed_reason']}")
    for line in failed:
        print(f"  {method}: not scored: {line}")
    return out


def main() -> None:
    from forcelabel.config import load_settings
    from forcelabel.scoring.grasp_metrics import summarise

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--results", default="results", help="a labelled run's results folder, with its points")
    ap.add_argument("--points", default=None, help="its points shards (default: RESULTS/labels/points)")
    ap.add_argument("--config", default=None, help="the run's config file (default: the defaults)")
    ap.add_argument("--grasps", type=int, default=120, help="at most this many held-out grasps")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--batch-size", type=int, default=120,
                    help="grasps optimised at once (optimise.batch_size for the oracle alone: a job of "
                         "`snakemake optimise` keeps the config's, for its memory)")
    ap.add_argument("--out", default=None, help="write the results as JSON here (with each grasp's metrics)")
    ap.add_argument("--methods", default=",".join(METHODS),
                    help=f"the methods this run fits, comma-separated (default: {','.join(METHODS)})")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="a config change for this run's methods, e.g. optimise.w_kp=20 (repeatable)")
    ap.add_argument("--against", default=None,
                    help="an earlier run's --out JSON: the methods not fitted here are read from it")
    args = ap.parse_args()
    run_methods = [m for m in args.methods.split(",") if m]
    unknown = sorted(set(run_methods) - set(METHODS))
    if unknown:
        raise SystemExit(f"--methods: unknown {unknown}; the methods are {', '.join(METHODS)}")
    torch.set_num_threads(args.threads)
    results = Path(args.results)
    changes = parse_set(args.set)
    # the grasps of a batch are optimised independently: a larger batch only costs memory
    settings = load_settings(args.config).updated(changes).updated({"optimise": {"batch_size": args.batch_size}})
    points_dir = Path(args.points) if args.points else results / "labels" / "points"
    t0 = time.perf_counter()
    rows = held_out_rows(points_dir, settings, args.grasps)
    if not rows:
        raise SystemExit(f"no stable, unflagged grasp of a held-out object in {points_dir}")
    manifest_rows = {r["sample_id"]: r for r in ds.dataset(results / "manifest.parquet").to_table(
        columns=["sample_id", "object_mesh"]).to_pylist()}
    by_object = defaultdict(list)
    for k, row in enumerate(rows):
        by_object[row["object_id"]].append((row, true_grasp(k, row)))
    print(f"{len(rows)} held-out grasps of {len(by_object)} objects ({', '.join(sorted(by_object))})")

    scored, source = {}, {m: "this run" for m in run_methods}
    if args.against:
        earlier = json.loads(Path(args.against).read_text())
        for method, by_id in earlier.get("per_grasp", {}).items():
            if method in METHODS and method not in run_methods:
                missing = [r["sample_id"] for r in rows if r["sample_id"] not in by_id]
                if missing:
                    raise SystemExit(f"--against {args.against}: {method} lacks {len(missing)} of these grasps "
                                     f"(first {missing[0]}); run it with the same --grasps and points")
                scored[method] = by_id
                source[method] = f"{args.against} ({earlier.get('set') or 'the defaults'})"
    methods = [m for m in METHODS if m in scored or m in run_methods]
    with tempfile.TemporaryDirectory() as tmp:
        for method in run_methods:
            start = time.perf_counter()
            scored[method] = generate_and_score(method, by_object, manifest_rows, results, settings, Path(tmp),
                                                args.threads)
            print(f"  {method}: {time.perf_counter() - start:.0f} s")
    dataset_dir = results / "metrics" / "dataset" / "grasps"
    dataset_rows = ({r["sample_id"]: r for r in ds.dataset(dataset_dir).to_table().to_pylist()}
                    if dataset_dir.is_dir() else {})
    ids = [r["sample_id"] for r in rows
           if all(scored[m][r["sample_id"]].get("sd_cm") is not None for m in methods)]
    report = {"n_grasps": len(rows), "n_paired": len(ids), "objects": sorted(by_object),
              "seconds": time.perf_counter() - t0, "set": args.set, "source": source, "methods": {}, "pairs": {},
              "per_grasp": {m: scored[m] for m in run_methods}}  # each grasp's metrics row, for --against
    low = settings.metrics.low_pd_cm
    print(f"\n{len(ids)} grasps scored by every method" + (f"; changed: {' '.join(args.set)}" if args.set else ""))
    for method in methods:
        print(f"  {method}: {source[method]}")
    print(f"\n| method | SD (cm) mean +- std | SD under {settings.metrics.sd.stable_cm:g} cm | PD (cm) | IV (cm^3) "
          f"| SD of those under {low:g} cm PD (their share) | starts |\n|---|---|---|---|---|---|---|")

    def summary(rows: list[dict]) -> dict:
        s = summarise(rows, settings.metrics)
        return {k: s[k] for k in ("sd_cm", "sd_share_stable", "pd_cm", "iv_cm3", "sd_cm_low_pd", "low_pd_share")}

    def line(name: str, s: dict, starts: str) -> str:
        low_sd = (f"{s['sd_cm_low_pd']['mean']:.2f} ({100 * s['low_pd_share']:.0f} %)"
                  if s["sd_cm_low_pd"]["mean"] is not None else "n/a")
        return (f"| {name} | {s['sd_cm']['mean']:.2f} +- {s['sd_cm']['std']:.2f} | {100 * s['sd_share_stable']:.0f} % "
                f"| {s['pd_cm']['mean']:.2f} | {s['iv_cm3']['mean']:.2f} | {low_sd} | {starts} |")

    for method in methods:
        s = summary([scored[method][i] for i in ids])
        starts = defaultdict(int)
        for i in ids:
            starts[scored[method][i]["start"]] += 1
        report["methods"][method] = {**s, "starts": dict(starts)}
        print(line(method, s, ", ".join(f"{k}: {v}" for k, v in sorted(starts.items()))))
    if dataset_rows:
        s = summary([dataset_rows[i] for i in ids if i in dataset_rows])
        report["methods"]["dataset"] = s
        print(line("the dataset's own", s, ""))
    print("\n| a against b | mean SD a - b (cm) [95 % CI] | a moves less | Wilcoxon p |\n|---|---|---|---|")
    for a, b in (pair for pair in PAIRS if set(pair) <= set(methods)):
        p = paired([scored[a][i]["sd_cm"] for i in ids], [scored[b][i]["sd_cm"] for i in ids])
        report["pairs"][f"{a} - {b}"] = p
        print(f"| {a} against {b} | {p['mean_diff_cm']:+.2f} [{p['ci95_cm'][0]:+.2f}, {p['ci95_cm'][1]:+.2f}] | "
              f"{100 * p['a_better']:.0f} % | {p['wilcoxon_p']:.3g} |")
    print(f"\n{report['seconds']:.0f} s in all")
    if args.out:
        Path(args.out).write_text(json.dumps(report, indent=2, sort_keys=True, default=_plain) + "\n")


if __name__ == "__main__":
    main()
