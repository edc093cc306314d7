"""Hands given by MANO parameters (forcelabel.hand.params): posed when the hand stage
and the maps run, the left shapedirs fix, the manifest's parameter columns. With the
fake MANO of tests/dataset_fixtures.py (derived from the procedural hand); real
MuJoCo, CoACD and Parquet."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import trimesh

from dataset_fixtures import M, fake_mano_params, procedural_hand, write_fake_mano
from forcelabel.cli import main
from forcelabel.config import default_settings
from forcelabel.datasets.manifest import ManifestError, read_manifest, validate_manifest
from forcelabel.datasets.prepare import prepare_manifest, read_prepared
from forcelabel.files import load_npz
from forcelabel.hand.mano import load_mano
from forcelabel.hand.params import ManoParams, mano_model, pose_params, rotation_onto, turn_params
from forcelabel.labelling.decompose_object import run_decompose_object
from forcelabel.labelling.label_shard import label_samples
from forcelabel.labelling.paths import sample_paths
from forcelabel.labelling.shard import run_shard
from forcelabel.learning.points import points_table, sample_maps

HEADER_MESH = ["sample_id", "hand_mesh", "hand_labels", "side", "object_id", "object_mesh",
               "obj_x", "obj_y", "obj_z", "obj_qw", "obj_qx", "obj_qy", "obj_qz"]  # fmt: skip
HEADER_MANO = ["mano_global_orient", "mano_hand_pose", "mano_transl", "mano_model", "mano_v_template"]


@pytest.fixture
def settings():
    """The complete default settings (docs/method.md's values)."""
    return default_settings()


def _flip(r):
    return -(M @ np.asarray(r))


def _mirrored_pose(go, hp, tr):
    return _flip(go), np.array([_flip(r) for r in np.reshape(hp, (15, 3))]), M @ np.asarray(tr)


# ---------------------------------------------------------------------------- the left fix


def test_left_shapedirs_fix_makes_betas_mirror_the_right_hand(fake_mano):
    stored = load_mano(fake_mano / "MANO_LEFT.pkl")
    right, left = mano_model(fake_mano, "right"), mano_model(fake_mano, "left")
    # the file keeps the right model's x components (MANO_LEFT.pkl's bug); loaded, they are mirrored
    assert np.array_equal(stored.shapedirs[:, 0], right.shapedirs[:, 0])
    assert np.array_equal(left.shapedirs[:, 0], -right.shapedirs[:, 0])
    assert np.array_equal(left.shapedirs[:, 1:], stored.shapedirs[:, 1:])
    rng = np.random.default_rng(3)
    go, hp, tr = rng.normal(size=3) * 0.5, rng.normal(size=(15, 3)) * 0.3, rng.normal(size=3) * 0.1
    betas = rng.normal(size=10)
    want = right.pose(go, hp, tr, betas=betas).vertices @ M
    got = left.pose(*_mirrored_pose(go, hp, tr), betas=betas).vertices
    assert np.abs(got - want).max() < 1e-12
    unfixed = stored.pose(*_mirrored_pose(go, hp, tr), betas=betas).vertices
    assert np.abs(unfixed - want).max() > 1e-3  # the bug is visible, the fix is needed
    # a left model already mirrored is left alone
    from forcelabel.hand.mano import left_shapedirs_fixed

    assert left_shapedirs_fixed(left, right) is None


def test_betas_on_a_left_hand_need_the_right_model(fake_mano, tmp_path):
    folder = tmp_path / "left_only"
    folder.mkdir()
    shutil.copy(fake_mano / "MANO_LEFT.pkl", folder)
    params = ManoParams("left", (0.0,) * 3, (0.0,) * 45, (0.0,) * 3, betas=(0.5,), model=folder)
    with pytest.raises(ValueError, match="MANO_RIGHT.pkl beside MANO_LEFT.pkl"):
        pose_params(params)
    no_betas = ManoParams("left", (0.0,) * 3, (0.0,) * 45, (0.0,) * 3, model=folder)
    assert pose_params(no_betas).vertices.shape == (len(procedural_hand().rest_vertices), 3)


def test_template_replaces_v_template_and_the_joints_follow(fake_mano, tmp_path):
    import trimesh

    hand = procedural_hand()
    scaled = np.asarray(hand.rest_vertices) * 1.1
    path = tmp_path / "s9_rhand.ply"
    trimesh.Trimesh(scaled, hand.faces, process=False).export(path)
    model = mano_model(fake_mano, "right", path)
    assert np.allclose(model.rest_joints, np.asarray(hand.rest_joints) * 1.1, atol=1e-6)
    with pytest.raises(ValueError, match="vertices, the MANO model"):
        trimesh.Trimesh(scaled[:100], [[0, 1, 2]], process=False).export(tmp_path / "bad.ply")
        mano_model(fake_mano, "right", tmp_path / "bad.ply")


def test_turning_a_hand_by_its_parameters_turns_its_mesh(fake_mano):
    rng = np.random.default_rng(5)
    go, hp, tr = rng.normal(size=3), rng.normal(size=(15, 3)) * 0.3, rng.normal(size=3) * 0.1
    betas = np.array([1.0, -0.5, 0.3])
    hand = mano_model(fake_mano, "right")
    hand = hand.replace(v_template=hand.v_template + [0.01, -0.02, 0.005])  # a wrist away from the origin
    q = rotation_onto(np.array([0.3, -1.0, 0.2]), np.array([0.0, 0.0, -1.0]))
    assert np.allclose(q @ np.array([0.3, -1.0, 0.2]) / np.linalg.norm([0.3, -1.0, 0.2]), [0, 0, -1])
    shift = np.array([0.1, 0.2, 0.3])
    go2, tr2 = turn_params(go, tr, hand.rest_root(betas), q, shift)
    want = hand.pose(go, hp, tr, betas=betas).vertices @ q.T + shift
    assert np.abs(hand.pose(go2, hp, tr2, betas=betas).vertices - want).max() < 1e-12
    assert np.allclose(rotation_onto(np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, -1.0])) @ [0, 0, 1], [0, 0, -1])


# ---------------------------------------------------------------------------- the manifest


def _tsv(path: Path, header: list[str], rows: list[list]) -> Path:
    lines = ["\t".join(header)] + ["\t".join(str(c) for c in row) for row in rows]
    path.write_text("\n".join(lines) + "\n")
    return path


def _cell(values) -> str:
    return " ".join(repr(float(v)) for v in np.ravel(values))


def test_manifest_takes_mano_columns_and_names_their_problems(fake_mano, tmp_path, settings):
    box = tmp_path / "box.ply"
    import trimesh

    trimesh.creation.box((0.05, 0.05, 0.05)).export(box)
    pose = ["0", "0", "0", "1", "0", "0", "0"]
    zero45, zero3 = _cell(np.zeros(45)), "0,0,0"
    header = ["sample_id", "side", "object_id", "object_mesh", *HEADER_MESH[6:], *HEADER_MANO[:4], "mano_betas"]
    good = _tsv(tmp_path / "good.tsv", header, [
        ["a", "right", "box", "box.ply", *pose, "[0.1, 0.2, 0.3]", zero45, zero3, str(fake_mano), "0.5 0.1"],
        ["b", "left", "box", "box.ply", *pose, zero3, zero45, zero3, str(fake_mano), ""],
    ])  # fmt: skip
    a, b = read_manifest(good)
    assert a.hand_mesh is None and a.mano.global_orient == (0.1, 0.2, 0.3) and a.mano.betas == (0.5, 0.1)
    assert b.mano.betas is None and b.mano.side == "left" and b.mano.model == fake_mano
    assert validate_manifest(good, settings) == []
    bad = _tsv(tmp_path / "bad.tsv", header + ["hand_mesh", "hand_labels"], [
        ["c", "right", "box", "box.ply", *pose, zero3, _cell(np.zeros(44)), zero3, str(fake_mano), "", "", ""],
        ["d", "right", "box", "box.ply", *pose, "0 nan 0", zero45, zero3, str(fake_mano), "", "", ""],
        ["e", "right", "box", "box.ply", *pose, zero3, zero45, zero3, str(fake_mano), "", "h.ply", "h.npy"],
        ["f", "right", "box", "box.ply", *pose, "", "", "", "", "", "", ""],
        ["g", "right", "box", "box.ply", *pose, zero3, zero45, zero3, str(tmp_path), _cell(np.ones(11)), "", ""],
    ])  # fmt: skip
    with pytest.raises(ManifestError) as err:
        read_manifest(bad)
    text = str(err.value)
    assert "LINE 2 (sample c) mano_hand_pose: 44 numbers" in text
    assert "LINE 3 (sample d) mano_global_orient: non-finite value" in text
    assert "LINE 4 (sample e) hand_mesh: both a hand mesh and MANO parameters" in text
    assert "LINE 5 (sample f) hand_mesh: no hand: give hand_mesh and hand_labels, or mano_global_orient" in text
    assert "LINE 6 (sample g) mano_betas: 11 numbers" in text
    problems = validate_manifest(bad, settings)
    assert any(p.sample_id == "g" and p.column == "mano_model" and "MANO model file not found" in p.cause
               for p in problems)


def test_a_run_fails_a_bad_mano_row_alone_and_keeps_the_parameters(fake_mano, tmp_path, settings):
    """What a run reads (read_rows, prepare): a MANO row's table problems are its own
    failed row, stage manifest, worded as validate words them; a model that does not
    load fails at the hand stage with validate's cause; the prepared manifest carries
    the MANO columns and the problems, and a changed pose changes its row key alone."""
    import trimesh

    from forcelabel.datasets.manifest import read_rows
    from forcelabel.datasets.prepare import prepare
    from forcelabel.labelling.decompose_hand import run_decompose_hand

    trimesh.creation.box((0.05, 0.05, 0.05)).export(tmp_path / "box.ply")
    pose = ["0", "0", "0", "1", "0", "0", "0"]
    zero45, zero3 = _cell(np.zeros(45)), "0,0,0"
    header = ["sample_id", "side", "object_id", "object_mesh", *HEADER_MESH[6:], *HEADER_MANO[:4], "mano_betas",
              "hand_mesh", "hand_labels"]  # fmt: skip
    rows = [
        ["a", "right", "box", "box.ply", *pose, "0.1 0.2 0.3", zero45, zero3, str(fake_mano), "0.5 0.1", "", ""],
        ["c", "right", "box", "box.ply", *pose, zero3, _cell(np.zeros(44)), zero3, str(fake_mano), "", "", ""],
        ["d", "right", "box", "box.ply", *pose, "0 nan 0", zero45, zero3, str(fake_mano), "", "", ""],
        ["e", "right", "box", "box.ply", *pose, zero3, zero45, zero3, str(fake_mano), "", "h.ply", "h.npy"],
        ["f", "right", "box", "box.ply", *pose, "", "", "", "", "", "", ""],
        ["g", "left", "box", "box.ply", *pose, zero3, zero45, zero3, str(tmp_path), "", "", ""],
        ["h", "left", "box", "box.ply", *pose, zero3, "x y", zero3, str(fake_mano), "", "", ""],
    ]  # fmt: skip
    path = _tsv(tmp_path / "m.tsv", header, rows)
    samples, reasons = read_rows(path)
    assert [s.sample_id for s in samples] == list("acdefgh")
    assert sorted(reasons) == list("cdefh")
    assert samples[0].mano.global_orient == (0.1, 0.2, 0.3) and samples[0].hand_mesh is None
    assert samples[1].mano.hand_pose == (0.0,) * 44 and samples[6].mano.hand_pose is None  # kept, or None
    assert samples[4].mano is None and samples[4].hand_mesh is None
    prepared = prepare(path)
    validated = validate_manifest(path, settings)
    for sid in "cdefh":
        mine = [f"manifest row {p.row}, {p.column}: {p.cause}" for p in validated if p.sample_id == sid]
        if sid == "e":  # validate names its missing hand files too: the hand stage's to find
            mine = [m for m in mine if "file not found" not in m]
        assert prepared.problem(sid) == "; ".join(mine)
    assert "44 numbers" in prepared.problem("c") and "both a hand mesh and MANO" in prepared.problem("e")
    # g: a model folder without MANO files is the hand stage's failure, in validate's words
    (model_problem,) = [p for p in validated if p.sample_id == "g"]
    assert prepared.problem("g") is None and model_problem.column == "mano_model"
    failure = run_decompose_hand(None, None, "left", tmp_path / "g.npz", settings, mano=prepared.sample("g").mano)
    assert failure.stage == "decompose_hand" and model_problem.cause in failure.reason
    # the first stage records a row's problem as its failure, stage manifest, posing nothing
    failure = run_decompose_hand(None, None, "right", tmp_path / "c.npz", settings, problem=prepared.problem("c"),
                                 mano=prepared.sample("c").mano)  # fmt: skip
    assert (failure.stage, failure.reason) == ("manifest", prepared.problem("c"))
    # the prepared manifest: MANO columns, problems and row keys as prepared
    prepare_manifest(path, tmp_path / "prepared.parquet")
    table = pq.read_table(tmp_path / "prepared.parquet")
    assert table.column("mano_global_orient").to_pylist()[0] == [0.1, 0.2, 0.3]
    assert table.column("mano_betas").to_pylist()[0] == [0.5, 0.1]
    assert table.column("mano_model").to_pylist()[0] == str(fake_mano)
    again = read_prepared(tmp_path / "prepared.parquet")
    assert again.problems == prepared.problems
    assert again.sample("a") == prepared.sample("a")
    assert [again.row_key(s) for s in "acdefgh"] == [prepared.row_key(s) for s in "acdefgh"]
    rows[0][11] = _cell(np.full(45, 0.01))  # a's hand pose changed
    moved = prepare(_tsv(tmp_path / "moved.tsv", header, rows))
    assert [s for s in "acdefgh" if moved.row_key(s) != prepared.row_key(s)] == ["a"]


def test_a_prepared_manifest_of_mano_hands_is_read_as_columns(fake_mano, tmp_path, monkeypatch):
    """A clean manifest of MANO and mesh hands, and its prepared manifest, are read as
    columns (a dataset of 10^6 GRAB frames: no Sample per row until asked): the same
    samples, row keys, hand files and prepared bytes as read row by row; a shard's key
    follows a pose changed in it alone."""
    from forcelabel.datasets.prepare import prepare, prepare_manifest, read_prepared

    trimesh.creation.box((0.05, 0.05, 0.05)).export(tmp_path / "box.ply")
    pose = ["0", "0", "0", "1", "0", "0", "0"]
    zero45, zero3 = _cell(np.zeros(45)), "0,0,0"
    header = ["sample_id", "side", "object_id", "object_mesh", *HEADER_MESH[6:], *HEADER_MANO, "mano_betas",
              "hand_mesh", "hand_labels"]  # fmt: skip
    rows = [
        ["a", "right", "box", "box.ply", *pose, "0.1 0.2 0.3", zero45, zero3, str(fake_mano), "", "0.5 0.1", "", ""],
        ["b", "left", "box", "box.ply", *pose, zero3, _cell(np.full(45, 0.2)), "0 0 0.1", "", "t.ply", "", "", ""],
        ["c", "right", "box", "box.ply", *pose, "", "", "", "", "", "", "h.ply", "h.npy"],
        ["d", "left", "box", "box.ply", *pose, zero3, zero45, zero3, str(fake_mano), "", "", "", ""],
    ]  # fmt: skip
    path = _tsv(tmp_path / "m.tsv", header, rows)
    prepared = prepare(path)
    assert prepared.rows is not None and prepared.problems == {}
    with monkeypatch.context() as patch:  # the rows one by one, as a manifest with a problem is read
        patch.setattr("forcelabel.datasets.prepare.read_row_columns", lambda path: None)
        by_rows = prepare(path)
        prepare_manifest(path, tmp_path / "by_rows.parquet")
    assert by_rows.rows is None and prepared.samples == by_rows.samples
    assert [prepared.row_key(s) for s in "abcd"] == [by_rows.row_key(s) for s in "abcd"]
    prepare_manifest(path, tmp_path / "prepared.parquet")
    assert (tmp_path / "prepared.parquet").read_bytes() == (tmp_path / "by_rows.parquet").read_bytes()
    prepared = by_rows
    again = read_prepared(tmp_path / "prepared.parquet")
    assert again.rows is not None and again.rows.mano is not None
    assert again.samples == prepared.samples and again.samples[1].mano.v_template == tmp_path / "t.ply"
    assert [again.row_key(s) for s in "abcd"] == [prepared.row_key(s) for s in "abcd"]
    for model in (None, fake_mano):
        assert [again.hand_files(s, model) for s in "abcd"] == [prepared.hand_files(s, model) for s in "abcd"]
    rows[3][12] = _cell(np.full(45, 0.01))  # d's hand pose changed
    prepare_manifest(_tsv(tmp_path / "moved.tsv", header, rows), tmp_path / "moved.parquet")
    moved = read_prepared(tmp_path / "moved.parquet")
    assert moved.rows_key(list("ab")) == again.rows_key(list("ab"))
    assert moved.rows_key(list("cd")) != again.rows_key(list("cd"))


def test_a_mano_hands_label_inputs_are_its_parameters_and_model_contents(fake_mano, tmp_path, settings):
    """A label file records what its label was made from: for a MANO hand its parameters
    (a changed pose relabels) and its model files' content (not their folder)."""
    from forcelabel.datasets.manifest import Sample
    from forcelabel.labelling.settings import label_inputs

    params = ManoParams("left", (0.1, 0.2, 0.3), (0.0,) * 45, (0.0, 0.0, 0.1), betas=(0.5,), model=fake_mano)
    sample = Sample("s", None, None, "left", "box", tmp_path / "box.ply", 0, 0, 0, 1, 0, 0, 0, mano=params)
    inputs = label_inputs(sample, "k", None, settings)
    recorded = json.loads(inputs)["mano"]
    assert recorded["global_orient"] == [0.1, 0.2, 0.3] and recorded["betas"] == [0.5]
    assert len(recorded["model"]) == 2 and "missing" not in recorded["model"]  # the left and the right model
    copied = tmp_path / "copied"
    shutil.copytree(fake_mano, copied)
    assert label_inputs(replace(sample, mano=replace(params, model=copied)), "k", None, settings) == inputs
    changed = [replace(params, hand_pose=(0.0,) * 44 + (1e-9,)), replace(params, transl=(0.0, 0.0, 0.1000001)),
               replace(params, betas=None), replace(params, model=tmp_path / "nowhere")]  # fmt: skip
    for other in changed:
        assert label_inputs(replace(sample, mano=other), "k", None, settings) != inputs
    (copied / "MANO_RIGHT.pkl").write_bytes((copied / "MANO_RIGHT.pkl").read_bytes() + b"\0")
    assert label_inputs(replace(sample, mano=replace(params, model=copied)), "k", None, settings) != inputs


# ---------------------------------------------------------------------------- labels


def _write_ply_f8(path: Path, vertices: np.ndarray, faces: np.ndarray) -> None:
    """A binary PLY with double-precision vertices, so the mesh holds the posed hand exactly."""
    header = (
        f"ply\nformat binary_little_endian 1.0\nelement vertex {len(vertices)}\n"
        "property double x\nproperty double y\nproperty double z\n"
        f"element face {len(faces)}\nproperty list uchar int vertex_indices\nend_header\n"
    )
    face = np.zeros(len(faces), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    face["n"], face["i"] = 3, faces
    path.write_bytes(header.encode() + np.asarray(vertices, "<f8").tobytes() + face.tobytes())


@pytest.fixture(scope="module")
def twin_manifest(grab_fixture, fake_mano, tmp_path_factory):
    """Two imported GRAB frames (a right and a left hand), each twice: by its MANO
    parameters and as the posed hand's mesh (double-precision PLY + labels)."""
    root, _ = grab_fixture
    folder = tmp_path_factory.mktemp("twins")
    imported = folder / "imported.parquet"
    assert main(["import", "grab", "--root", str(root), "--mano", str(fake_mano), "--out", str(imported)]) == 0
    rows = pq.read_table(imported).to_pylist()
    picked = [next(r for r in rows if r["side"] == side) for side in ("right", "left")]
    out = []
    for r in picked:
        sample = next(s for s in read_manifest(imported) if s.sample_id == r["sample_id"])
        posed = pose_params(sample.mano)
        mesh = folder / f"{r['sample_id']}.ply"
        _write_ply_f8(mesh, posed.vertices, posed.faces)
        np.save(folder / "labels.npy", posed.part_labels)
        pose = [repr(float(r[c])) for c in HEADER_MESH[6:]]
        common = [r["side"], r["object_id"], r["object_mesh"], *pose]
        out.append([f"{r['sample_id']}_mesh", mesh.name, "labels.npy", *common, "", "", "", "", ""])
        out.append([f"{r['sample_id']}_mano", "", "", *common, _cell(r["mano_global_orient"]),
                    _cell(r["mano_hand_pose"]), _cell(r["mano_transl"]), r["mano_model"], r["mano_v_template"]])
    return _tsv(folder / "manifest.tsv", HEADER_MESH + HEADER_MANO, out)


def test_a_hand_from_parameters_labels_as_the_same_hand_given_as_a_mesh(twin_manifest, settings, tmp_path):
    settings = settings.updated({"scene": {"duration_s": 0.3}, "sweep": {"coarse": {"n": 5}, "fine": {"n": 4}},
                                 "decompose": {"object": {"cache": str(tmp_path / "cache")}}})
    prepared_path = tmp_path / "manifest.parquet"
    prepare_manifest(twin_manifest, prepared_path)
    prepared = read_prepared(prepared_path)
    assert [s.mano is None for s in prepared.samples] == [True, False, True, False]
    for key, mesh in prepared.mesh_of_key().items():
        assert run_decompose_object(mesh, tmp_path / "work" / "object_hulls" / f"{key}.npz", settings).failure is None
    ids = [s.sample_id for s in prepared.samples]
    labels = label_samples(prepared, ids, tmp_path, settings, keep_scenes=False)
    hulls = []
    for mesh_id, mano_id in (ids[0:2], ids[2:4]):
        a, b = (load_npz(sample_paths(tmp_path, s, "x")["labels"]) for s in (mesh_id, mano_id))
        assert "part" in a and len(a["part"]) > 0  # labelled, with contacts
        assert sorted(a) == sorted(b)
        for k in a:
            if k == "inputs":  # what made the label: a mesh's content keys, the twin's parameters
                ia, ib = json.loads(str(a[k])), json.loads(str(b[k]))
                assert "hand_mesh" in ia and "mano" not in ia and "mano" in ib and "hand_mesh" not in ib
                assert {k: v for k, v in ia.items() if k not in ("hand_mesh", "hand_labels")} == {
                    k: v for k, v in ib.items() if k != "mano"}
                continue
            assert np.array_equal(a[k], b[k]), k  # label for label, bit for bit
        hulls.append(a)
    assert bool(hulls[1]["mirrored"]) and not bool(hulls[0]["mirrored"])
    # and the maps, which pose the hand again (the mesh twin's id: the same surface points)
    run_shard(prepared_path, labels, tmp_path / "s.parquet", tmp_path / "c.parquet", settings)
    samples = {r["sample_id"]: r for r in pq.read_table(tmp_path / "s.parquet").to_pylist()}
    contacts = pq.read_table(tmp_path / "c.parquet").to_pylist()
    assert len(points_table(prepared, pq.read_table(tmp_path / "s.parquet"), pq.read_table(tmp_path / "c.parquet"),
                            settings)) == 4
    for mesh_id, mano_id in (ids[0:2], ids[2:4]):
        maps = []
        for sid in (mesh_id, mano_id):
            mine = sorted((c for c in contacts if c["sample_id"] == sid), key=lambda c: c["contact_index"])
            cols = {k: [c[k] for c in mine] for k in ("point_object", "o_local", "normal_force")}
            sample = replace(prepared.sample(sid), sample_id=mesh_id)
            maps.append(sample_maps(sample, samples[sid], cols, settings)[0])
        for k in ("points", "hand_distance", "contact", "part", "force", "affinity"):
            assert np.array_equal(getattr(maps[0], k), getattr(maps[1], k)), k
        assert maps[0].contact.max() > 0.5
    # and the grasp metrics, which pose it once more: the same scores, metric for metric
    from forcelabel.scoring.grasp_metrics import score_grasp

    key_of = {mesh: key for key, mesh in prepared.mesh_of_key().items()}
    for mesh_id, mano_id in (ids[0:2], ids[2:4]):
        rows = []
        for sid in (mesh_id, mano_id):
            sample = prepared.sample(sid)
            hulls = tmp_path / "work" / "object_hulls" / f"{key_of[sample.object_mesh]}.npz"
            rows.append(score_grasp(sample, hulls, settings)[0])
        assert rows[0]["status"] == "scored" and rows[0]["sd_cm"] >= 0, rows[0]["failed_reason"]
        assert {k: v for k, v in rows[0].items() if k != "sample_id"} == {
            k: v for k, v in rows[1].items() if k != "sample_id"}


def test_a_missing_mano_model_fails_the_hand_alone(tmp_path, settings):
    from forcelabel.failures import read_failure
    from forcelabel.labelling.decompose_hand import run_decompose_hand

    params = ManoParams("right", (0.0,) * 3, (0.0,) * 45, (0.0,) * 3, model=tmp_path / "nowhere")
    out = tmp_path / "hand.npz"
    failure = run_decompose_hand(None, None, "right", out, settings, mano=params)
    assert failure is not None and failure.stage == "decompose_hand"
    assert failure.reason.startswith("cannot pose the MANO hand: MANO model file not found")
    assert read_failure(load_npz(out)) == failure
    no_model = ManoParams("right", (0.0,) * 3, (0.0,) * 45, (0.0,) * 3)
    failure = run_decompose_hand(None, None, "right", out, settings, mano=no_model)
    assert "set hand.mano_path" in failure.reason


def test_fake_mano_is_the_procedural_hand(fake_mano):
    hand = procedural_hand()
    rng = np.random.default_rng(1)
    go, hp, tr = rng.normal(size=3), rng.normal(size=(15, 3)) * 0.4, rng.normal(size=3) * 0.1
    right = mano_model(fake_mano, "right")
    assert np.abs(right.pose(go, hp, tr).vertices - hand.pose(go, hp, tr).vertices).max() < 1e-12
    assert np.array_equal(right.part_labels, hand.part_labels)
    assert fake_mano_params(hand, "right")["weights"].sum(axis=1).tolist() == [1.0] * len(hand.rest_vertices)
    again = write_fake_mano(fake_mano.parent / "again")
    assert (again / "MANO_RIGHT.pkl").read_bytes() == (fake_mano / "MANO_RIGHT.pkl").read_bytes()
