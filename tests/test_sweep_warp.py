"""The warp backend of the sweep (``sweep.backend: warp``): tiles that do not meet, a
search that agrees with the CPU's, labels that are the CPU's. The MuJoCo Warp runs use
Warp's CPU device where there is no GPU (``pip install -r environment-warp.txt``)."""

import math
import sys

import mujoco
import numpy as np
import pytest

from forcelabel.config import default_settings
from forcelabel.files import load_npz
from forcelabel.labelling.label_shard import label_samples
from forcelabel.labelling.paths import sample_paths
from forcelabel.labelling.scene import index_scene, load_model, n_steps
from forcelabel.labelling.sweep import _com_from_qpos, simulate
from forcelabel.labelling.sweep_warp import WarpMissing, require_warp, tile_groups, tile_offsets, tile_scenes
from helpers import two_boxes
from projects import TEST_CONFIG

#: CI's reduced sweep and duration (.test/two-meshes): the same identities, fewer Warp steps
REDUCED = {k: TEST_CONFIG[k] for k in ("scene", "sweep")}
SEARCH_KEYS = ("coarse_dampratios", "coarse_displacements", "fine_dampratios", "fine_displacements")


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    """The two boxes' sweep scenes (rest, fall), as the scene stage writes them."""
    from forcelabel.labelling.decompose_hand import run_decompose_hand
    from forcelabel.labelling.scene import run_scene

    settings = default_settings()
    folder = tmp_path_factory.mktemp("warp_scenes")
    prepared, results = two_boxes(settings, folder)
    dirs = {}
    for sid in ("rest", "fall"):
        sample = prepared.sample(sid)
        paths = sample_paths(results, sid, prepared.key(sid))
        run_decompose_hand(sample.hand_mesh, sample.hand_labels, sample.side, paths["hand_hulls"], settings)
        run_scene(sample, paths["hand_hulls"], paths["object_hulls"], paths["work_scene"], settings)
        dirs[sid] = paths["work_scene"]
    return dirs


def test_tile_offsets_leave_the_gap_between_scenes():
    offsets = tile_offsets(np.array([[0.2, 0.1], [0.3, 0.25], [0.1, 0.1]]), gap_m=0.5)
    assert offsets.shape == (3, 3)
    np.testing.assert_allclose(offsets, [[-0.4, -0.4, 0], [0.4, -0.4, 0], [-0.4, 0.4, 0]])


def test_a_tile_holds_fewer_samples_where_their_geom_pairs_pass_the_limit():
    """Tiles of at most tile_samples samples, fewer where the tile's n geoms make more
    than max_geom_pairs pairs, n (n - 1) / 2; a sample over the limit alone is a tile."""
    def sizes(ngeoms, per_tile, max_pairs):
        groups = tile_groups(ngeoms, per_tile, max_pairs)
        assert [i for g in groups for i in g] == list(range(len(ngeoms)))  # in order, each once
        return [len(g) for g in groups]

    assert sizes([10] * 10, 4, 10**9) == [4, 4, 2]
    assert sizes([10] * 10, 4, 435) == [3, 3, 3, 1]  # 30 geoms: 435 pairs; 40: 780
    assert sizes([10] * 10, 4, 434) == [2, 2, 2, 2, 2]
    assert sizes([100, 10, 10], 64, 200) == [1, 2]  # 100 geoms: 4 950 pairs, alone
    assert sizes([], 4, 100) == []
    # the default's limit holds 277 of the demo's 36-geom samples: the default tile of 64 is far within it
    settings = default_settings().sweep.warp
    assert sizes([36] * 300, 300, settings.max_geom_pairs)[0] == 277
    assert sizes([36] * 300, settings.tile_samples, settings.max_geom_pairs)[0] == settings.tile_samples


def test_tiled_scenes_meet_nothing_of_each_other(scenes):
    """Four tiles (rest, fall, rest, fall) in one model, stepped on the CPU: each tile's
    contacts are its own scene's, and each object moves as in its scene alone (to 1 nm
    after 0.2 s: MuJoCo solves each island of constraints on its own)."""
    order = ["rest", "fall", "rest", "fall"]
    model, tiles = tile_scenes([scenes[s] for s in order], gap_m=0.5)
    alone = {s: load_model(scenes[s]) for s in ("rest", "fall")}
    assert model.ngeom == sum(alone[s].ngeom for s in order)
    colours = [int(model.geom_contype[t.hand_geoms[0]]) for t in tiles]
    assert len(set(colours)) == 4 and all(bin(c).count("1") == 1 for c in colours)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    tile_of = np.full(model.ngeom, -1)
    for k, t in enumerate(tiles):
        tile_of[t.hand_geoms] = k
        first = model.body_geomadr[t.object_body]
        tile_of[first: first + model.body_geomnum[t.object_body]] = k
    pairs = [(tile_of[c.geom[0]], tile_of[c.geom[1]]) for c in data.contact[: data.ncon]]
    assert all(a == b for a, b in pairs)
    rest = mujoco.MjData(alone["rest"])
    mujoco.mj_forward(alone["rest"], rest)
    assert rest.ncon > 0 and data.ncon == 2 * rest.ncon
    steps = 200
    for _ in range(steps):
        mujoco.mj_step(model, data)
    for k, s in enumerate(order):
        index = index_scene(alone[s])
        one = simulate(alone[s], index, np.array([alone[s].geom_solref[index.hand_geoms[0], 1]]), steps)
        qpos = data.qpos[tiles[k].free_qpos: tiles[k].free_qpos + 7]
        moved = _com_from_qpos(qpos, tiles[k].ipos)[0] - tiles[k].offset
        np.testing.assert_allclose(moved, one.com[0, -1], atol=1e-9)


def test_warp_missing_says_how_to_install(monkeypatch):
    from forcelabel.cli import user_error

    monkeypatch.setitem(sys.modules, "mujoco_warp", None)  # as if not installed
    with pytest.raises(WarpMissing) as err:
        require_warp()
    assert "pip install -r environment-warp.txt" in str(err.value)
    assert user_error(err.value) == str(err.value) and "\n" not in str(err.value)


warp_installed = pytest.mark.skipif(
    "mujoco_warp" not in sys.modules and __import__("importlib").util.find_spec("mujoco_warp") is None,
    reason="MuJoCo Warp not installed (pip install -r environment-warp.txt)",
)


@pytest.mark.slow  # MuJoCo Warp on its CPU device: its kernels compile, then 16 tiles step
@warp_installed
def test_a_sample_alone_and_in_a_tile_of_16_scores_the_same(scenes):
    """The coarse stage of 50 steps: the rest box's scores alone and as the first of 16
    tiles agree within float32 tolerance (5 um: a tile's positions, up to 1.2 m from the
    origin, are resolved to 0.1 um, and 50 steps of contact amplify that), and the Warp scores are the CPU's (float64)
    within 2 %, or 0.1 mm where they are small."""
    from forcelabel.labelling.sweep_warp import search_tiles

    settings = default_settings().updated({"scene": {"duration_s": 0.05}})
    order = ["rest"] + ["fall", "rest"] * 7 + ["fall"]
    one = search_tiles(*tile_scenes([scenes["rest"]], 0.5), settings.sweep, settings.scene, [scenes["rest"]],
                       device="cpu")[0]
    dirs = [scenes[s] for s in order]
    many = search_tiles(*tile_scenes(dirs, 0.5), settings.sweep, settings.scene, dirs, device="cpu")
    for k in range(0, 16, 2):
        np.testing.assert_allclose(many[k].coarse_score, one.coarse_score, rtol=1e-4, atol=5e-6)
    model = load_model(scenes["rest"])
    cpu = simulate(model, index_scene(model), one.coarse_r, n_steps(settings.scene)).scores
    np.testing.assert_allclose(one.coarse_score, cpu, rtol=0.02, atol=1e-4)
    # the falling boxes: nothing holds them, the same fall in every world, the CPU's
    model = load_model(scenes["fall"])
    cpu_fall = simulate(model, index_scene(model), np.array([1.0]), n_steps(settings.scene)).scores[0]
    fall = np.array([many[k].coarse_score for k in range(1, 16, 2)])
    assert cpu_fall == pytest.approx(0.0123, abs=1e-4)  # 1/2 g t^2 (t = 50 dt), less the damping's
    np.testing.assert_allclose(fall, cpu_fall, rtol=1e-5)


@pytest.mark.slow  # both backends label the two boxes; Warp on its CPU device
@warp_installed
def test_warp_backend_labels_are_the_cpus_where_r_agrees(tmp_path):
    """The same two samples through ``label_samples`` on each backend (CI's reduced sweep
    and duration, .test/two-meshes): where Warp chose the CPU's r every label array is
    the CPU's, bit for bit, but the search's scores; where it did not, the CPU's
    displacement at Warp's r is within 1 mm or 2 % of its best."""
    cpu_settings = default_settings().updated(REDUCED)
    warp_settings = cpu_settings.updated({"sweep": {"backend": "warp", "warp": {"device": "cpu"}}})
    prepared, results = two_boxes(cpu_settings, tmp_path)
    ids = ["rest", "fall"]
    cpu = [load_npz(p) for p in label_samples(prepared, ids, results, cpu_settings, nthread=2)]
    warp_results = tmp_path / "warp_results"
    import shutil

    shutil.copytree(results / "work" / "object_hulls", warp_results / "work" / "object_hulls")
    warp = [load_npz(p) for p in label_samples(prepared, ids, warp_results, warp_settings, nthread=2)]
    agreed = 0
    for sid, c, w in zip(ids, cpu, warp):
        assert "failed_stage" not in w, sid
        if float(w["dampratio"]) == float(c["dampratio"]):
            agreed += 1
            assert set(w) == set(c)
            for key in set(c) - set(SEARCH_KEYS):
                np.testing.assert_array_equal(w[key], c[key], err_msg=f"{sid}: {key}")
            assert np.isfinite(w["fine_displacements"]).all()
        else:
            best = float(np.linalg.norm(c["displacement"]))
            at = float(np.linalg.norm(w["displacement"]))
            assert at - best <= max(0.001, 0.02 * best), sid
    # nothing holds the falling box: every candidate ties, both choose the first fine one
    assert float(warp[1]["dampratio"]) == float(cpu[1]["dampratio"]) and agreed >= 1
    b, t = cpu_settings.scene.free_joint_damping, cpu_settings.scene.duration_s
    assert float(np.linalg.norm(warp[1]["displacement"])) == pytest.approx(
        9.81 / b * (t - (1 - math.exp(-b * t)) / b), rel=0.01)


@pytest.mark.slow  # the two-meshes set through Snakemake, its sweeps on Warp's CPU device
@warp_installed
def test_the_workflow_labels_the_two_meshes_on_warp_as_on_the_cpu(two_meshes_run, tmp_path):
    """``snakemake -j2`` with ``sweep.backend: warp`` (shard jobs, tiles of 4 and 2 samples):
    each job asks for a GPU; where Warp chose the CPU run's r the sample's label columns
    and contacts are the CPU's; elsewhere the CPU's displacement at Warp's r is within
    1 mm or 2 % of the CPU run's."""
    from projects import LABEL_COLUMNS, job_messages, make_project, read_table, shard_jobs_file

    project = make_project(tmp_path, cache=two_meshes_run.cache)
    extra = shard_jobs_file(tmp_path, sweep={"backend": "warp", "warp": {"device": "cpu"}})
    proc = project.snakemake("-j2", configfiles=(extra,))
    assert proc.returncode == 0, proc.stdout[-6000:]
    asks = [fields for rule, _, fields in job_messages(proc.stdout) if rule == "label_shard"]
    assert asks and all(fields.get("gpu") == "1" for fields in asks)
    cpu = {r["sample_id"]: r for r in read_table(two_meshes_run.results, "samples").to_pylist()}
    warp = {r["sample_id"]: r for r in read_table(project.results, "samples").to_pylist()}
    assert set(warp) == set(cpu)
    cpu_contacts = read_table(two_meshes_run.results, "contacts").to_pylist()
    warp_contacts = read_table(project.results, "contacts").to_pylist()
    agreed = []
    for sid, c in cpu.items():
        w = warp[sid]
        assert w["status"] == c["status"] == "labelled", sid
        if w["dampratio"] == c["dampratio"]:
            agreed.append(sid)
            assert {k: w[k] for k in LABEL_COLUMNS} == {k: c[k] for k in LABEL_COLUMNS}, sid
            assert [x for x in warp_contacts if x["sample_id"] == sid] == \
                [x for x in cpu_contacts if x["sample_id"] == sid], sid
        else:
            best = c["displacement_norm"]
            assert w["displacement_norm"] - best <= max(0.001, 0.02 * best), sid
    print(f"Warp chose the CPU's r in {len(agreed)} of {len(cpu)} samples: {agreed}")
    assert agreed  # 4 of 6 measured (docs/performance.md): the identity above was checked


@pytest.mark.slow  # one sweep on Warp's CPU device
@warp_installed
def test_forcelabel_sweep_on_warp_writes_the_cpus_trajectory(scenes, tmp_path):
    """``forcelabel sweep --backend warp`` (the per-sample rule's command, with CI's reduced
    sweep and duration) on the falling box: every candidate ties, so its r is the CPU's,
    and its trajectory the CPU's bit for bit."""
    import json

    from forcelabel.cli import main
    from forcelabel.labelling.sweep import sweep_dampratio

    out = tmp_path / "sweep.npz"
    assert main(["sweep", "--scene", str(scenes["fall"]), "--out", str(out), "--backend", "warp",
                 "--warp-device", "cpu", "--warp-cpu-candidates", "1", "--config-json", json.dumps(REDUCED)]) == 0
    warp = load_npz(out)
    settings = default_settings().updated(REDUCED)
    model = load_model(scenes["fall"])
    cpu = sweep_dampratio(model, index_scene(model), settings.sweep, settings.scene)
    assert float(warp["dampratio"]) == cpu.dampratio
    np.testing.assert_array_equal(warp["state"], cpu.state)
    np.testing.assert_allclose(warp["coarse_displacements"], cpu.coarse_score, rtol=1e-4)


@pytest.mark.slow  # MuJoCo Warp on its CPU device
@warp_installed
def test_a_tile_that_blows_up_leaves_the_others_their_scores(tmp_path):
    """A box sunk 2.5 cm into a slab and a box resting on one, at damping ratios from
    1e-9 (where the CPU warns of a bad acceleration) to 5: at 1e-9 both are unstable,
    as on the CPU, though float32 ends with an object that does not move; at the other
    ratios each tile scores as alone, the CPU's scores within 2 %."""
    import trimesh

    from forcelabel.labelling.scene import build_spec
    from forcelabel.labelling.sweep_warp import TiledSimulator

    settings = default_settings()
    slab = trimesh.creation.box([0.1, 0.1, 0.02])
    dirs = {}
    for name, height, z in (("sunk", 0.05, 0.0), ("rest", 0.03, 0.0245)):
        box = trimesh.creation.box([0.05, 0.05, height])
        spec = build_spec([(slab.vertices, slab.faces)], [0], [(box.vertices, box.faces)], np.array([0.0, 0.0, z]),
                          np.array([1.0, 0, 0, 0]), settings.scene, settings.world, 1.0)
        dirs[name] = tmp_path / name
        dirs[name].mkdir()
        (dirs[name] / "scene.xml").write_text(spec.to_xml())
    r = np.array([1e-9, 1e-3, 0.1, 1.0, 5.0])
    model, tiles = tile_scenes([dirs["rest"], dirs["sunk"]], 0.5)
    scores, suspect = TiledSimulator(model, tiles, len(r), 128, "cpu").rollout(np.tile(r, (2, 1)), 200)
    for k, name in enumerate(("rest", "sunk")):
        own = load_model(dirs[name])
        cpu = simulate(own, index_scene(own), r, 200)
        assert cpu.unstable[0] and not cpu.unstable[1:].any()
        assert scores[k, 0] == np.inf or suspect[k, 0], name  # unstable, or to be simulated again
        np.testing.assert_allclose(scores[k, 1:], cpu.scores[1:], rtol=0.02)
        assert not suspect[k, 1:].any()
