"""How the object's CoACD decomposition sets the cost of a step, and what it changes.

Contact-rich steps dominate the labelling time, and their cost follows the object's
hull count and hull vertex count, which the CoACD settings of ``decompose.object``
decide. For a few demo objects and a few settings

- default: docs/method.md's values (threshold 0.05, no hull limit, max_ch_vertex 256);
- threshold 0.1 and 0.2: a coarser concavity threshold, fewer hulls;
- max_convex_hull 8: at most 8 hulls (CoACD merges down to it);
- max_ch_vertex 32 with decimate true: fewer vertices per hull;

this runs CoACD in this process (:func:`forcelabel.labelling.coacd_run.coacd_hulls`, the
config's other parameters unchanged, timed), builds the scene of the same seeded
demo power grasps for every setting, times a contact-rich simulation on one thread
(dampratio 1, ``--steps`` steps after a warm-up, best of ``--repeats``) in microseconds per step,
and runs the damping-ratio sweep (``sweep_dampratio``) and the label
(``label.label_frame``, ``label.contact_labels``) to report the chosen
dampratio, the final displacement and the sum of the normal forces N_j at the
label frame, each against the default setting's value for the same grasp.

The sweep is reduced by default (coarse n 9, fine n 5, the same log range and end
factors) to keep the run cheap; ``--full-sweep`` runs docs/method.md's 25 + 20.

    python bench/hull_cost.py [--objects mug,bowl] [--grasps 2] [--threads 1]
                              [--steps 300] [--repeats 5] [--full-sweep] [--seed 0]
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import sys
import time

import mujoco
import numpy as np

from forcelabel.config import Settings, default_settings
from forcelabel.datasets.demo.grasps import GraspPlanner, plan_grasp
from forcelabel.datasets.demo.objects import demo_objects
from forcelabel.hand import make_hand
from forcelabel.labelling.coacd_run import coacd_hulls, coacd_params
from forcelabel.labelling.decompose_hand import hand_part_hulls
from forcelabel.labelling.label import contact_labels, label_frame
from forcelabel.labelling.scene import build_spec, index_scene
from forcelabel.labelling.sweep import simulate, sweep_dampratio

#: name -> overrides of decompose.object; the first is the reference.
CASES: list[tuple[str, dict]] = [
    ("default", {}),
    ("threshold 0.1", {"threshold": 0.1}),
    ("threshold 0.2", {"threshold": 0.2}),
    ("max_convex_hull 8", {"max_convex_hull": 8}),
    ("max_ch_vertex 32 + decimate", {"max_ch_vertex": 32, "decimate": True}),
]


def plan_power_grasps(
    settings: Settings, obj, n: int, seed: int
) -> tuple[list[tuple[np.ndarray, np.ndarray, np.ndarray]], object]:
    """n seeded power grasps of ``obj`` placed at the origin with a seeded yaw:
    (object position, object quaternion, posed hand vertices) for each, and the hand."""
    rng = np.random.default_rng([seed, sum(map(ord, obj.object_id))])
    hand = make_hand(settings.updated({"hand": {"model": "procedural"}}))
    demo = settings.demo
    grasps = []
    for _ in range(n):
        yaw = rng.uniform(0.0, 2.0 * math.pi)
        pos = np.zeros(3)
        quat = np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])
        planner = GraspPlanner(hand, obj, pos, quat, hand.flexion_limits)
        grasp = plan_grasp(planner, rng, "power", tuple(demo.squeeze_m), demo.standoff_m, pos, quat)
        grasps.append((pos, quat, grasp.vertices))
    return grasps, hand


def us_per_step(model, index, nstep: int, repeats: int) -> float:
    """Best-of-``repeats`` microseconds per step of one simulation on one thread."""
    simulate(model, index, np.array([1.0]), min(nstep, 50), nthread=1)  # warm-up
    best = math.inf
    for _ in range(repeats):
        start = time.perf_counter()
        simulate(model, index, np.array([1.0]), nstep, nthread=1)
        best = min(best, time.perf_counter() - start)
    return best / nstep * 1e6


def contacts_at_start(model, index) -> int:
    """Hand-object contacts of the initial state (how contact-rich the scene is)."""
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    hand = set(index.hand_geoms.tolist())
    n = 0
    for c in range(data.ncon):
        g1, g2 = int(data.contact[c].geom[0]), int(data.contact[c].geom[1])
        body1, body2 = model.geom_bodyid[g1], model.geom_bodyid[g2]
        if (g1 in hand and body2 == index.object_body) or (g2 in hand and body1 == index.object_body):
            n += 1
    return n


def fmt_change(value: float, ref: float, kind: str) -> str:
    if not (math.isfinite(value) and math.isfinite(ref)):
        return "-"
    if kind == "ratio":
        return f"x{value / ref:.2f}" if ref else "-"
    return f"{value - ref:+.2f}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--objects", default="mug,bowl", help="comma-separated demo object ids (e.g. mug,bowl,can)")
    ap.add_argument("--grasps", type=int, default=2, help="power grasps per object")
    ap.add_argument("--threads", type=int, default=1, help="threads of the sweep (the us/step timing uses one)")
    ap.add_argument("--steps", type=int, default=300, help="steps of the us/step timing")
    ap.add_argument("--repeats", type=int, default=5, help="timings per scene, best kept")
    ap.add_argument("--full-sweep", action="store_true", help="docs/method.md's 25 + 20 candidates")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    base = default_settings()
    if not args.full_sweep:
        base = base.updated({"sweep": {"coarse": {"n": 9}, "fine": {"n": 5}}})
    d_th = base.label.d_th_m
    objects = {o.object_id: o for o in demo_objects()}
    wanted = [s.strip() for s in args.objects.split(",") if s.strip()]
    unknown = [w for w in wanted if w not in objects]
    if unknown:
        print(f"unknown demo objects {unknown}; known: {sorted(objects)}", file=sys.stderr)
        return 2

    print("# CoACD hull count and vertices against step cost and labels\n")
    print(f"- machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs; "
          f"MuJoCo {mujoco.__version__}")
    print(f"- sweep: coarse n {base.sweep.coarse.n}, fine n {base.sweep.fine.n}"
          + ("" if args.full_sweep else " (reduced; docs/method.md: 25 + 20, --full-sweep)")
          + f", {args.threads} thread(s); us/step: {args.steps} steps at dampratio 1 on one thread, "
          f"best of {args.repeats}")
    print(f"- grasps: {args.grasps} seeded power grasp(s) per object (seed {args.seed}), "
          "the same for every setting")
    print(f"- default CoACD arguments: {coacd_params(base.decompose.object)}\n")

    rows = []
    coacd_rows = []
    for oid in wanted:
        obj = objects[oid]
        grasps, hand = plan_power_grasps(base, obj, args.grasps, args.seed)
        n_parts = int(base.hand.n_parts)
        min_v = int(base.decompose.hand.min_part_vertices)
        hand_hulls = []
        for _, _, verts in grasps:
            hulls, problems = hand_part_hulls(verts, hand.part_labels, n_parts, min_v)
            if problems:
                raise RuntimeError(f"{oid}: hand hulls: {problems}")
            hand_hulls.append(hulls)
        ref: dict[int, dict] = {}
        for name, overrides in CASES:
            settings = base.updated({"decompose": {"object": overrides}})
            start = time.perf_counter()
            hulls = coacd_hulls(np.asarray(obj.mesh.vertices), np.asarray(obj.mesh.faces),
                                coacd_params(settings.decompose.object))
            seconds = time.perf_counter() - start
            n_verts = sum(len(v) for v, _ in hulls)
            coacd_rows.append((oid, name, len(hulls), n_verts, seconds))
            for g, (pos, quat, _) in enumerate(grasps):
                model = build_spec(hand_hulls[g], list(range(n_parts)), hulls, pos, quat, settings.scene,
                                   settings.world, settings.decompose.object_mass_kg).compile()
                index = index_scene(model)
                cost = us_per_step(model, index, args.steps, args.repeats)
                ncon = contacts_at_start(model, index)
                result = sweep_dampratio(model, index, settings.sweep, settings.scene, nthread=args.threads)
                if result.unstable_reason:
                    r = disp = force = math.nan
                    nlab = 0
                else:
                    r = result.dampratio
                    disp = float(np.linalg.norm(result.com[-1] - result.com[0])) * 100.0
                    frame = label_frame(result.com, d_th)
                    labels = contact_labels(model, index, r, result.state[frame])
                    force = float(labels.force_local[:, 0].sum())
                    nlab = len(labels)
                row = dict(obj=oid, grasp=g, setting=name, hulls=len(hulls), verts=n_verts, us=cost,
                           ncon=ncon, r=r, disp=disp, force=force, nlab=nlab)
                if name == CASES[0][0]:
                    ref[g] = row
                rows.append((row, ref[g]))
                print(f"  .. {oid} grasp {g} {name}: {len(hulls)} hulls, {cost:.0f} us/step, "
                      f"r {r:.3g}, {disp:.2f} cm, sum N {force:.2f} N", file=sys.stderr, flush=True)

    print("| object | grasp | setting | hulls | hull vertices | contacts (t=0) | us/step | "
          "dampratio | displacement (cm) | sum N_j (N) | contacts labelled | "
          "us/step vs default | dampratio vs default | displacement vs default (cm) | "
          "sum N_j vs default (N) |")
    print("|" + "---|" * 15)
    for row, r0 in rows:
        print(f"| {row['obj']} | {row['grasp']} | {row['setting']} | {row['hulls']} | {row['verts']} | "
              f"{row['ncon']} | {row['us']:.0f} | {row['r']:.3g} | {row['disp']:.2f} | "
              f"{row['force']:.2f} | {row['nlab']} | {fmt_change(row['us'], r0['us'], 'ratio')} | "
              f"{fmt_change(row['r'], r0['r'], 'ratio')} | {fmt_change(row['disp'], r0['disp'], 'diff')} | "
              f"{fmt_change(row['force'], r0['force'], 'diff')} |")

    print("\nus/step is wall time on a possibly shared core: settings that give the same hulls "
          "(e.g. the can's) show its noise. Changes are against the default setting, same object "
          "and grasp (ratio for us/step and dampratio, difference for the others).")
    print("\n| object | setting | hulls | hull vertices | CoACD (s) |")
    print("|---|---|---|---|---|")
    for oid, name, n_hulls, n_verts, seconds in coacd_rows:
        print(f"| {oid} | {name} | {n_hulls} | {n_verts} | {seconds:.1f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
