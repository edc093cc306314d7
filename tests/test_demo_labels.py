"""The built-in demo labelled end to end (``snakemake -j2``, the default config, up to
the run's summary: the labels; the report and grasp metrics of a run are
tests/test_workflow.py's): the labels are the appendix's, checked on every sample
against what physics fixes.

- every stable sample's labelled forces hold the object: they balance gravity in
  force and in moment about its centre of mass (the label carries the whole wrench);
- a left hand's labels are in the frames of the manifest: its contact points lie on
  the object as given (within the contact margin), not on its mirror image;
- every sample's scene in ``results/scenes/`` replays its label in MuJoCo: simulated
  from the file as the viewer does, the object ends where the label says.
"""

from __future__ import annotations

import subprocess
import sys

import mujoco
import numpy as np
import pyarrow.dataset as ds
import pytest
import trimesh
import yaml

from forcelabel.config import default_settings
from forcelabel.datasets.prepare import read_prepared
from forcelabel.meshes import quat_to_matrix, read_mesh
from projects import REPO, RUN_TIMEOUT_S, run_env

pytestmark = pytest.mark.slow

CONFIG = default_settings()
G = 9.81 * CONFIG.decompose.object_mass_kg


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    """The demo, labelled by ``snakemake -j2`` with the default config, into a folder of
    its own: the demo's rule, CoACD, every sample's shard job and the summary."""
    root = tmp_path_factory.mktemp("demo")
    config = root / "here.yaml"
    config.write_text(yaml.safe_dump({"results": str(root / "results"),
                                      "decompose": {"object": {"cache": str(root / "cache")}}}))
    proc = subprocess.run(
        [sys.executable, "-m", "snakemake", "-s", str(REPO / "Snakefile"), "-d", str(root / "wd"), "-j2",
         str(root / "results" / "summary.md"), "--configfile", str(REPO / "config.yaml"), str(config)],
        cwd=root, env=run_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=2 * RUN_TIMEOUT_S,
    )
    assert proc.returncode == 0, proc.stdout[-6000:]
    results = root / "results"
    samples = ds.dataset(results / "labels" / "samples").to_table().to_pylist()
    contacts = ds.dataset(results / "labels" / "contacts").to_table().to_pylist()
    # the prepared manifest's paths are relative to its folder: read_prepared resolves them
    manifest = {s.sample_id: {"object_mesh": s.object_mesh}
                for s in read_prepared(results / "manifest.parquet").samples}
    by_sample: dict[str, list[dict]] = {}
    for c in contacts:
        by_sample.setdefault(c["sample_id"], []).append(c)
    return results, samples, by_sample, manifest


def _object(manifest_row) -> trimesh.Trimesh:
    return trimesh.Trimesh(*read_mesh(manifest_row["object_mesh"]), process=False)


def _size(mesh: trimesh.Trimesh, com: np.ndarray) -> float:
    """l: the rms distance of the object's surface from its centre of mass, m."""
    points, _ = trimesh.sample.sample_surface(mesh, 4000, seed=0)
    return float(np.sqrt(((points - com) ** 2).sum(axis=1).mean()))


def test_every_stable_demo_sample_balances_gravity_in_force_and_moment(demo):
    """Every stable, unflagged sample's labelled contact forces and torques balance
    gravity, in force and in moment about the centre of mass, to 2 % of the weight (and
    of weight x size); a flagged one is flagged for its normal forces alone; none starts
    jammed into the object's hulls."""
    results, samples, contacts, manifest = demo
    stable = [r for r in samples if r["status"] == "labelled" and r["stable"]]
    assert not [r["sample_id"] for r in stable if "hull_penetration" in r["flags"]]
    assert len(stable) >= 8
    # a label the sanity checks flag is one they do not trust (training leaves it out):
    # the demo's one, a box precision grasp, squeezes 19 kN through the 1 kg box
    # (normal_force), balanced to 0.25 N and 0.47 N m, which no absolute bound on the
    # weight can judge
    for row in [r for r in stable if r["flagged"]]:
        assert set(row["flags"]) <= {"normal_force"}, row["sample_id"]
        assert row["normal_force_ratio"] > CONFIG.sanity.max_normal_force_ratio, row["sample_id"]
    for row in [r for r in stable if not r["flagged"]]:
        c = contacts[row["sample_id"]]
        rot = quat_to_matrix(np.array(row["object_quaternion"]))
        com = rot @ np.array(row["com_object"]) + np.array(row["object_position"])
        points = np.array([x["point_world"] for x in c])
        forces = np.array([x["force_world"] for x in c])
        torques = np.array([x["torque_world"] for x in c])
        net = forces.sum(axis=0) + np.array(CONFIG.world.gravity_m_s2) * CONFIG.decompose.object_mass_kg
        moment = np.cross(points - com, forces).sum(axis=0) + torques.sum(axis=0)
        size = _size(_object(manifest[row["sample_id"]]), np.array(row["com_object"]))
        assert np.linalg.norm(net) < 0.02 * G, row["sample_id"]
        assert np.linalg.norm(moment) < 0.02 * G * size, (row["sample_id"], np.linalg.norm(moment) / (G * size))


def test_left_demo_samples_lie_on_the_object_as_given(demo):
    results, samples, contacts, manifest = demo
    margin = CONFIG.scene.margin_m
    left = [r for r in samples if r["side"] == "left" and r["status"] == "labelled" and contacts.get(r["sample_id"])]
    assert len(left) >= 3 and all(r["mirrored"] for r in left)
    assert not any(r["mirrored"] for r in samples if r["side"] == "right")
    for row in left:
        mesh = _object(manifest[row["sample_id"]])
        c = contacts[row["sample_id"]]
        assert all(x["mirrored"] and x["side"] == "left" for x in c)
        _, d_object, _ = trimesh.proximity.closest_point(mesh, np.array([x["point_object"] for x in c]))
        assert d_object.max() < margin, row["sample_id"]
        rot = quat_to_matrix(np.array(row["object_quaternion"]))
        placed = trimesh.Trimesh(mesh.vertices @ rot.T + np.array(row["object_position"]), mesh.faces, process=False)
        _, d_world, _ = trimesh.proximity.closest_point(placed, np.array([x["point_world"] for x in c]))
        assert d_world.max() < margin, row["sample_id"]
        frames = np.array([x["o_local"] for x in c]).reshape(-1, 3, 3)
        np.testing.assert_allclose(np.linalg.det(frames), 1.0, atol=1e-9)
        f = np.einsum("jki,jk->ji", frames, np.array([x["f_local"] for x in c]))
        np.testing.assert_allclose(f, np.array([x["force_world"] for x in c]), atol=1e-12)


def test_every_demo_scene_replays_its_label(demo):
    """``results/scenes/<sample>/scene.xml``, simulated from its reset state for the
    label's duration (what MuJoCo's viewer shows on play), moves the object by the
    labelled displacement (in the simulation's frame: a left hand's is mirrored).
    The states are the sweep's bit for bit; the labels' centre of mass carries the
    body's inertial offset (MuJoCo's mesh inertia puts it ~1e-9 m from the hulls'),
    which MuJoCo's own ``xipos`` leaves out: 0.1 um of tolerance."""
    results, samples, _, _ = demo
    steps = int(round(CONFIG.scene.duration_s / CONFIG.scene.timestep_s))
    for row in samples:
        if row["status"] != "labelled":
            continue
        model = mujoco.MjModel.from_xml_path(str(results / "scenes" / row["sample_id"] / "scene.xml"))
        data = mujoco.MjData(model)
        body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "object")
        mujoco.mj_forward(model, data)
        start = data.xipos[body].copy()
        for _ in range(steps):
            mujoco.mj_step(model, data)
        mujoco.mj_kinematics(model, data)
        moved = data.xipos[body] - start
        if row["mirrored"]:
            moved = moved * np.array([-1.0, 1.0, 1.0])
        np.testing.assert_allclose(moved, row["displacement"], rtol=0, atol=1e-7, err_msg=row["sample_id"])


def test_demo_grasps_do_what_their_kinds_say(demo):
    """The labelled demo by grasp kind (forcelabel.datasets.demo.measure, the README's
    table): power grasps wrap the object with most of the five fingers at the label
    frame and hold it at least 80 % of the time (measured 83.3 %; 36.7 % with the
    earlier 1-2 mm planner), precision tripods bring two or more fingers onto it and
    hold at least 40 % (70 %; 0 %), weak grasps touch it with a finger and never hold
    it; at most 2 of the 48 samples are flagged (1)."""
    from forcelabel.datasets.demo.measure import measure_results

    results = demo[0]
    table = measure_results(results, CONFIG)
    power, precision, weak = (table["kinds"][k] for k in ("power", "precision", "weak"))
    assert power["fingers_in_contact"] >= 4.0 and power["stable_share"] >= 0.8
    assert precision["fingers_in_contact"] >= 2.0 and precision["stable_share"] >= 0.4
    assert weak["fingers_in_contact"] >= 1.0 and weak["stable_share"] == 0.0
    assert sum(s["flagged"] for s in demo[1]) <= 2


def test_demo_contacts_lie_on_the_object_mesh(demo):
    """Every labelled contact point (the object's frame) that carries force (0.05 N or
    more) lies within 3 mm, half the contact softness, of its object's mesh, and every
    contact within 3.2 mm (measured: 3.13 mm, 2 of 2 209 beyond 3 mm, both within
    MuJoCo's contact margin and at most 0.01 N): the planner presses no hand part deeper
    than 5 mm, the object's hulls are within 1.5 mm of the mesh, and a contact lies
    midway in the overlap, or in the gap up to the 3 mm margin."""
    _, samples, by_sample, manifest = demo
    far, far_loaded = {}, {}
    for sample in samples:
        contacts = by_sample.get(sample["sample_id"], [])
        if not contacts:
            continue
        mesh = _object(manifest[sample["sample_id"]])
        _, distance, _ = trimesh.proximity.closest_point(mesh, np.asarray([c["point_object"] for c in contacts]))
        loaded = np.array([c["normal_force"] >= 0.05 for c in contacts])
        far[sample["sample_id"]] = float(distance.max())
        far_loaded[sample["sample_id"]] = float(distance[loaded].max()) if loaded.any() else 0.0
    assert len(far) >= 40
    assert max(far_loaded.values()) <= 0.003, sorted(far_loaded.items(), key=lambda kv: -kv[1])[:3]
    assert max(far.values()) <= 0.0032, sorted(far.items(), key=lambda kv: -kv[1])[:3]
