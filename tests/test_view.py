"""``forcelabel view`` and the gallery's 3-D pages, on real labels.

Two samples of CI's dataset (.test/two-meshes, its reduced sweep) are labelled here
the way a shard job labels them (real CoACD, MuJoCo scenes, sweep, label, Parquet
shards). Then:

- the viewer scene reset to its keyframe ``label`` gives, after ``mj_forward``,
  the label frame's contacts of the contacts table: the same hand-object pairs,
  positions and normal forces to the bit (the scene's warm start restored);
- ``forcelabel view`` prints what it opens and exits 0, and gives one line and exit
  2 for a sample with no scene, a failed sample (naming its stage and where the
  failure is recorded) and a machine without a display;
- the report's 3-D page of each sample loads in headless Chromium with no network
  and draws one arrow per contact plus gravity (skipped only where chromium is not
  installed; CI installs it, .ci/run).
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import mujoco
import numpy as np
import pyarrow.parquet as pq
import pytest

REPO = Path(__file__).resolve().parents[1]
TWO_MESHES = REPO / ".test" / "two-meshes"
SAMPLES = ["box_power", "can_precision"]


@pytest.fixture(scope="module")
def labelled(tmp_path_factory):
    """A results folder with SAMPLES labelled (scenes/, labels/samples/, labels/contacts/)."""
    from forcelabel.config import load_settings
    from forcelabel.datasets.prepare import prepare_manifest, read_prepared
    from forcelabel.labelling.decompose_object import run_decompose_object
    from forcelabel.labelling.label_shard import label_samples
    from forcelabel.labelling.paths import sample_paths
    from forcelabel.labelling.shard import run_shard

    root = tmp_path_factory.mktemp("view")
    settings = load_settings(TWO_MESHES / "config.yaml")
    prepare_manifest(TWO_MESHES / "data" / "manifest.tsv", root / "manifest.parquet")
    prepared = read_prepared(root / "manifest.parquet")
    results = root / "results"
    for sid in SAMPLES:
        hulls = sample_paths(results, sid, prepared.key(sid))["object_hulls"]
        run_decompose_object(prepared.sample(sid).object_mesh, hulls, settings, cache_dir=root / "cache")
    labels = label_samples(prepared, SAMPLES, results, settings, nthread=1)
    run_shard(root / "manifest.parquet", labels, results / "labels" / "samples" / "part-00000.parquet",
              results / "labels" / "contacts" / "part-00000.parquet", settings)
    return results, settings


def _contacts(model: mujoco.MjModel, data: mujoco.MjData):
    """The hand-object contacts of ``data``: points (n, 3) m, normal forces (n,) N,
    (hand geom, object geom) pairs, in MuJoCo's order."""
    from forcelabel.labelling.scene import index_scene

    index = index_scene(model)
    hand = set(index.hand_geoms.tolist())
    obj = model.geom_bodyid == index.object_body
    points, forces, pairs, wrench = [], [], [], np.zeros(6)
    for c in range(data.ncon):
        con = data.contact[c]
        g1, g2 = int(con.geom[0]), int(con.geom[1])
        if con.exclude or con.efc_address < 0:
            continue
        if (g1 in hand and obj[g2]) or (g2 in hand and obj[g1]):
            mujoco.mj_contactForce(model, data, c, wrench)
            points.append(con.pos.copy())
            forces.append(wrench[0])
            pairs.append((g1, g2))
    return np.array(points).reshape(-1, 3), np.array(forces), pairs


@pytest.mark.parametrize("sample_id", SAMPLES)
def test_the_keyframe_reproduces_the_label_frames_contacts(labelled, sample_id):
    from forcelabel.hand.parts import PART_NAMES
    from forcelabel.labelling.scene import VIEWER_WARMSTART, index_scene
    from forcelabel.meshes import REFLECT
    from forcelabel.report.view import labelled_state

    results, settings = labelled
    state = labelled_state(sample_id, results)
    samples = pq.read_table(results / "labels" / "samples").to_pandas().set_index("sample_id")
    table = pq.read_table(results / "labels" / "contacts").to_pandas()
    table = table[table.sample_id == sample_id].sort_values("contact_index")
    row = samples.loc[sample_id]
    assert row.status == "labelled" and row.n_contacts == len(table) > 0

    # the keyframe is the label frame (its time) with the chosen r on the hand
    dt = settings.scene.timestep_s
    assert state.data.time == pytest.approx(int(row.label_frame) * dt, abs=1e-12)
    index = index_scene(state.model)
    assert set(state.model.geom_solref[index.hand_geoms, 1]) == {row.dampratio}
    warm = mujoco.mj_name2id(state.model, mujoco.mjtObj.mjOBJ_NUMERIC, VIEWER_WARMSTART)
    assert warm >= 0 and state.model.numeric_size[warm] == state.model.nv

    points, forces, pairs = _contacts(state.model, state.data)
    mirror = REFLECT if row.mirrored else np.ones(3)
    assert len(points) == len(table)
    # the same numbers, to the bit: the warm start restored, MuJoCo's solver takes the label stage's path
    # (without it, it converges elsewhere within its tolerance: 1e-14 N off here, 3e-6 N on a demo sample)
    np.testing.assert_array_equal(points * mirror, np.stack(table.point_world.to_numpy()))
    np.testing.assert_array_equal(forces, table.normal_force.to_numpy())
    parts = [PART_NAMES[index.hand_geom_part[list(index.hand_geoms).index(g1 if g1 in index.hand_geoms else g2)]]
             for g1, g2 in pairs]
    assert parts == table.part_name.tolist()
    # and it is the state the label stage chose, not the start: the object has moved
    start = mujoco.MjData(state.model)
    mujoco.mj_forward(state.model, start)
    assert not np.array_equal(start.qpos, state.data.qpos)


def test_the_viewer_looks_at_the_object_with_the_gallerys_arrow_scale(labelled):
    from forcelabel.report.view import labelled_state, view_settings

    results, settings = labelled
    report = settings.report
    for sid in SAMPLES:
        state = labelled_state(sid, results)
        view = view_settings(state, report)
        table = pq.read_table(results / "labels" / "contacts").to_pandas()
        largest = float(np.linalg.norm(np.stack(table[table.sample_id == sid].force_world), axis=1).max())
        # the largest labelled force's arrow is arrow_size_fraction of the object's size
        assert largest * view.force_m_per_n == pytest.approx(report.arrow_size_fraction * view.size_m)
        # the object's size: its hulls' bounding boxes' extent, at least that of the hulls themselves
        m, d = state.model, state.data
        world = []
        for g in view.object_geoms:
            k = m.geom_dataid[g]
            v = m.mesh_vert[m.mesh_vertadr[k]: m.mesh_vertadr[k] + m.mesh_vertnum[k]]
            world.append(d.geom_xpos[g] + v @ d.geom_xmat[g].reshape(3, 3).T)
        world = np.concatenate(world)
        extent = float((world.max(axis=0) - world.min(axis=0)).max())
        assert extent - 1e-9 <= view.size_m < 2 * extent and 0.03 < extent < 0.3
        np.testing.assert_allclose(view.lookat, state.data.xipos[state.model.geom_bodyid[view.object_geoms[0]]])
        assert view.distance == pytest.approx(report.view_distance_sizes * view.size_m)


def _view(*args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "forcelabel.cli", "view", *args], capture_output=True, text=True,
                          env=env, timeout=120)


def test_view_prints_what_it_opens(labelled):
    results, _ = labelled
    run = _view(SAMPLES[0], "--results", str(results), "--print")
    assert run.returncode == 0, run.stderr
    scene = results / "scenes" / SAMPLES[0] / "scene.xml"
    assert run.stdout.startswith(f"{scene}: keyframe 'label' at t = ")


def _one_line_exit_2(run: subprocess.CompletedProcess) -> str:
    assert run.returncode == 2, (run.stdout, run.stderr)
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("forcelabel view: "), run.stderr
    return lines[0]


def test_view_errors_are_one_line_and_exit_2(labelled, tmp_path):
    from forcelabel.failures import Failure
    from forcelabel.labelling.scene import write_scene_failure

    results, _ = labelled
    line = _one_line_exit_2(_view("no_such_sample", "--results", str(results)))
    assert "no_such_sample" in line and str(results / "scenes") in line
    line = _one_line_exit_2(_view(SAMPLES[0], "--results", str(tmp_path / "nowhere")))
    assert "no scenes folder" in line

    # a failed sample: its scene folder holds only the failure record
    shutil.copytree(results / "scenes", tmp_path / "results" / "scenes")
    write_scene_failure(tmp_path / "results" / "scenes" / "broken", Failure("sweep", "the simulation went unstable"))
    line = _one_line_exit_2(_view("broken", "--results", str(tmp_path / "results")))
    assert "failed at stage sweep (the simulation went unstable)" in line
    assert "failure.json" in line and "failed_reason" in line

    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    if sys.platform.startswith("linux"):
        line = _one_line_exit_2(_view(SAMPLES[0], "--results", str(results), env=env))
        assert "needs a display" in line


def test_help_has_an_example_and_every_argument_helped():
    run = _view("--help")
    assert run.returncode == 0
    assert "forcelabel view demo_007" in run.stdout
    from forcelabel.cli import build_parser

    parser = build_parser()
    view = parser._subparsers._group_actions[0].choices["view"]
    for action in view._actions:
        assert action.help, action.dest


CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


def dump_dom(page: Path) -> str:
    """The DOM of ``page`` after its scripts ran, in headless Chromium with every host
    name unresolvable and a proxy to nowhere (no network)."""
    run = subprocess.run(
        [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--host-resolver-rules=MAP * ~NOTFOUND",
         "--proxy-server=127.0.0.1:9", "--virtual-time-budget=10000", "--dump-dom", page.resolve().as_uri()],
        capture_output=True, text=True, timeout=120,
    )
    assert run.returncode == 0, run.stderr[-2000:]
    return run.stdout


@pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed (apt-get install chromium; CI does)")
def test_3d_pages_draw_every_contact_and_gravity_in_headless_chromium(labelled, tmp_path):
    from forcelabel.report import run_report

    results, settings = labelled
    page = run_report(results / "labels", tmp_path / "report", scenes_dir=results / "scenes", settings=settings)
    text = page.read_text()
    table = pq.read_table(results / "labels" / "contacts").to_pandas()
    for sid in SAMPLES:
        view = page.parent / "gallery" / f"{sid}.html"
        assert f'href="gallery/{sid}.html"' in text
        html = view.read_text()
        for remote in ("http://", "https://", "<link", " src="):
            assert remote not in html, remote
        body = re.search(r"<body[^>]*>", dump_dom(view)).group(0)
        attrs = dict(re.findall(r'data-([a-z-]+)="([^"]*)"', body))
        assert attrs["drawn"] == "true", body
        assert int(attrs["force-arrows"]) == (table.sample_id == sid).sum() > 0
        assert attrs["gravity-arrows"] == "1"
        assert int(attrs["triangles"]) > 100  # hand and object hulls
        # the viewer command, once, short: the results folder is not the default one
        assert text.count(f"forcelabel view {sid} --results {results}") == 1
