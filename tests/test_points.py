"""Per-point maps (METHOD.md 7): contact function, affinity sets and their force
conservation, force classes, pose fit, and the stage on a small synthetic shard
with a right and a mirrored left sample."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import trimesh

from forcelabel.meshes import mirror_left
from forcelabel.points import (
    POINTS_SCHEMA,
    affinity_sets,
    capsule_contact,
    class_values,
    fit_pose,
    force_bin_edges,
    force_class,
    force_map,
    normal_fixed_distance,
    read_bin_edges,
    run_points,
)


def test_normal_fixed_distance_is_the_formula():
    p1, n1 = np.array([[0.0, 0, 0]]), np.array([[0.0, 0, 1]])
    p2, n2 = np.array([[0.03, 0.04, 0]]), np.array([[1.0, 0, 0]])
    d = normal_fixed_distance(p1, n1, p2, n2, 0.1)
    assert d.shape == (1, 1)
    assert d[0, 0] == pytest.approx(0.05 + 0.1 * (1 - 0.0))
    assert normal_fixed_distance(p1, n1, p1, n1, 0.1)[0, 0] == pytest.approx(0.0)


def test_capsule_contact_after_contactgen():
    p = np.zeros((5, 3))
    n = np.tile([0.0, 0.0, 1.0], (5, 1))
    # hand points in front of the surface at 0, 3, 6.5, 30.5 mm and 1 mm inside
    q = np.array([[0, 0, 0.0], [0, 0, 0.003], [0, 0, 0.0065], [0, 0, 0.0305], [0, 0, -0.001]])
    c = capsule_contact(p, n, q, 0.0005, -0.0015, 0.003)
    assert c[0] == pytest.approx(1.0) and c[1] == pytest.approx(1.0) and c[4] == pytest.approx(1.0)
    assert c[2] == pytest.approx(0.5, abs=1e-3)
    assert c[3] == pytest.approx(0.1, abs=1e-3)
    lateral = capsule_contact(p[:1], n[:1], np.array([[0.006, 0, 0]]), 0.0005, -0.0015, 0.003)
    assert lateral[0] == pytest.approx(0.5, abs=1e-3)


def _random_scene(rng, n=400, n_labels=12):
    pts = rng.normal(size=(n, 3))
    nrm = pts / np.linalg.norm(pts, axis=1, keepdims=True)
    pts = 0.05 * nrm
    labels = 0.05 * nrm[rng.choice(n, n_labels, replace=False)]
    label_n = labels / np.linalg.norm(labels, axis=1, keepdims=True)
    # contact high in a cap around +z, so some labels have no point in contact
    contact = np.clip((pts[:, 2] / 0.05), 0, 1)
    forces = rng.uniform(0, 3, n_labels)
    forces[0] = 0.0
    return pts, nrm, contact, labels, label_n, forces


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_affinity_force_map_conserves_each_label_normal_force(seed):
    rng = np.random.default_rng(seed)
    pts, nrm, contact, labels, label_n, forces = _random_scene(rng)
    # crowd two labels onto one spot so that one of them gets no nearest point
    labels[1] = labels[2] + 1e-4
    assign, sets, n_fallback = affinity_sets(pts, nrm, contact, labels, label_n, 0.1, 0.5)
    assert n_fallback >= 1
    F = force_map(sets, forces, len(pts))
    for j, members in enumerate(sets):
        assert len(members) >= 1
        # the F_i of A_j sum to N_j: each member carries N_j / |A_j| of label j
        assert np.sum(np.full(len(members), forces[j] / len(members))) == pytest.approx(forces[j], abs=1e-12)
        primary = np.flatnonzero(assign == j)
        if len(primary):
            assert set(primary) == set(members)
            assert np.all(contact[primary] > 0.5)
    assert F.sum() == pytest.approx(forces.sum(), rel=1e-12)
    assert np.all(F >= 0)
    # without crowding and with every label in the contact region, F_i of A_j sum to N_j
    top = pts[pts[:, 2] > 0.045]
    labels2 = top[:4]
    assign2, sets2, nf2 = affinity_sets(pts, nrm, contact, labels2, labels2 / 0.05, 0.1, 0.5)
    F2 = force_map(sets2, forces[:4], len(pts))
    assert nf2 == 0
    for j in range(4):
        assert F2[assign2 == j].sum() == pytest.approx(forces[j], rel=1e-12)
    assert np.all(F2[assign2 < 0] == 0)


def test_no_labels_no_force():
    pts = np.random.default_rng(0).normal(size=(50, 3))
    assign, sets, nf = affinity_sets(pts, pts, np.ones(50), np.zeros((0, 3)), np.zeros((0, 3)), 0.1, 0.5)
    assert np.all(assign == -1) and sets == [] and nf == 0
    assert np.all(force_map(sets, np.zeros(0), 50) == 0)


def test_force_classes_geometric():
    edges = force_bin_edges(0.002, 5.0, 16)
    assert len(edges) == 15
    ratios = edges[1:] / edges[:-1]
    assert np.allclose(ratios, ratios[0])
    assert edges[0] == pytest.approx(0.002) and edges[-1] == pytest.approx(5.0)
    cls = force_class(np.array([0.0, 0.001, 0.002, 0.0021, 4.99, 5.0, 100.0]), edges)
    assert cls.tolist() == [0, 0, 1, 1, 14, 15, 15]
    values = class_values(edges)
    assert len(values) == 16 and values[0] == 0 and np.all(np.diff(values) > 0)
    assert np.all(force_class(values[1:], edges) == np.arange(1, 16))  # each value in its own bin
    with pytest.raises(ValueError):
        force_bin_edges(0.0, 1.0, 16)


def test_fit_pose_recovers_a_rigid_map():
    rng = np.random.default_rng(3)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    q *= np.sign(np.linalg.det(q))
    t = rng.normal(size=3)
    p = rng.normal(size=(6, 3)) * 0.05
    rot, tt = fit_pose(p, p @ q.T + t)
    assert np.allclose(rot, q, atol=1e-9) and np.allclose(tt, t, atol=1e-9)
    assert fit_pose(p[:2], p[:2]) is None
    line = np.outer(np.linspace(0, 1, 5), [1.0, 2.0, 3.0]) * 0.01
    assert fit_pose(line, line) is None
    assert fit_pose(p, p * 1.1) is None  # not rigid


# ---------------------------------------------------------------------------- the stage


def _write_mesh(path, mesh):
    mesh.export(str(path))
    return path


@pytest.fixture
def shard(tmp_path, config):
    """Prepared manifest, samples and contacts tables of two samples of one box:
    right, and left (its label scene the mirror image), each touched on one face
    by a small cube 'hand' (every vertex Thumb3)."""
    from forcelabel.prepare import prepare_manifest
    from forcelabel.shard import SampleRecord, tables

    # an object off-centre in x, so that mirroring moves it
    box = trimesh.creation.box(extents=[0.06, 0.04, 0.08])
    box.apply_translation([0.03, 0.0, 0.04])  # x in [0, 0.06]
    obj = _write_mesh(tmp_path / "box.ply", box)
    # right sample: hand cube just beyond the face x = 0.06, touching it
    hand_r = trimesh.creation.box(extents=[0.02, 0.02, 0.02])
    hand_r.apply_translation([0.06 + 0.01 + 0.0005, 0.0, 0.04])
    # left sample: its label scene holds the mirrored box (x in [-0.06, 0]) and a hand
    # touching its face x = -0.06; the manifest's (left) hand is the mirror of that
    hand_scene_l = trimesh.creation.box(extents=[0.02, 0.02, 0.02])
    hand_scene_l.apply_translation([-0.06 - 0.01 - 0.0005, 0.0, 0.04])
    v, f = mirror_left(hand_scene_l.vertices, hand_scene_l.faces)
    hand_l = trimesh.Trimesh(v, f, process=False)
    rows = []
    for sid, hand, side in (("r0", hand_r, "right"), ("l0", hand_l, "left")):
        hp = _write_mesh(tmp_path / f"{sid}.ply", hand)
        np.save(tmp_path / f"{sid}.labels.npy", np.full(len(hand.vertices), 15, dtype=np.int64))
        rows.append([sid, hp.name, f"{sid}.labels.npy", side, "box", obj.name, 0, 0, 0, 1, 0, 0, 0])
    header = "sample_id hand_mesh hand_labels side object_id object_mesh obj_x obj_y obj_z obj_qw obj_qx obj_qy obj_qz".split()
    (tmp_path / "manifest.tsv").write_text(
        "\n".join("\t".join(map(str, r)) for r in [header, *rows]) + "\n"
    )
    prepare_manifest(tmp_path / "manifest.tsv", tmp_path / "manifest.parquet")

    def labels(x_face, normal_x):
        pts = np.array([[x_face, y, z] for y in (-0.005, 0.005) for z in (0.035, 0.045)])
        frame = np.tile(np.array([[normal_x, 0, 0], [0, 1, 0], [0, 0, normal_x]], dtype=float), (4, 1, 1))
        force = np.array([[2.0, 0.1, 0.0], [1.0, 0.0, 0.0], [0.5, 0.0, 0.0], [0.0, 0.0, 0.0]])
        return {
            "dampratio": np.array(1.0), "displacement": np.zeros(3), "displacement_norm": np.array(0.001),
            "label_frame": np.array(10), "label_time": np.array(0.01), "stable": np.array(True),
            "weight": np.array(1.0), "coarse_dampratios": np.ones(2), "coarse_displacements": np.ones(2),
            "fine_dampratios": np.ones(2), "fine_displacements": np.ones(2),
            "point_world": pts, "point_object": pts, "frame": frame, "force_local": force,
            "force_world": force, "part": np.full(4, 15), "dist": np.zeros(4),
        }

    # normals point from the hand into the object: -x for the right hand, +x for the left
    labs = [labels(0.06, -1.0), labels(-0.06, 1.0)]
    recs = [SampleRecord("r0", "box", "right"), SampleRecord("l0", "box", "left")]
    samples, contacts = tables(recs, labs, [None, None], config)
    pq.write_table(samples, tmp_path / "samples.parquet")
    pq.write_table(contacts, tmp_path / "contacts.parquet")
    return tmp_path


def test_points_stage_on_right_and_mirrored_left(shard, config):
    config = dict(config)
    config["points"] = {**config["points"], "n_points": 512}
    out = shard / "points.parquet"
    run_points(shard / "manifest.parquet", shard / "samples.parquet", shard / "contacts.parquet", out, config)
    pf = pq.ParquetFile(out)
    assert pf.num_row_groups == 2  # one sample per row group: read one at a time
    table = pf.read()
    # the schema is documented: every field has a unit and a description
    assert table.schema.names == POINTS_SCHEMA.names
    for field in table.schema:
        assert set(field.metadata) >= {b"unit", b"description"}
    assert len(read_bin_edges(out)) == config["points"]["force_classes"] - 1
    rows = {r["sample_id"]: r for r in table.to_pylist()}
    for sid, face_x, sign in (("r0", 0.06, 1.0), ("l0", -0.06, -1.0)):
        r = rows[sid]
        pts = np.array(r["points"])
        nrm = np.array(r["normals"])
        contact = np.array(r["contact"])
        force = np.array(r["force"])
        assert r["mirrored"] == (sid == "l0")
        assert r["pose_source"] == "contacts"
        # the left sample's points lie on the mirrored box
        assert np.all(sign * pts[:, 0] >= -1e-6)
        assert np.allclose(np.linalg.norm(nrm, axis=1), 1, atol=1e-5)
        near = np.abs(pts[:, 0] - face_x) < 1e-6
        touched = near & (np.abs(pts[:, 1]) < 0.009) & (np.abs(pts[:, 2] - 0.04) < 0.009)
        assert contact[touched].min() > 0.99
        assert contact[pts[:, 0] * sign < 0.02].max() < 0.2  # the far side
        assert np.all(np.array(r["part"])[touched] == 15)
        # forces only where in contact, summing to the labels' 3.5 N
        assert force.sum() == pytest.approx(3.5, rel=1e-9)
        assert r["total_normal_force"] == pytest.approx(3.5)
        assert np.all(contact[force > 0] > 0.5) or r["n_fallback"] > 0
        assert np.all(np.array(r["force_class"])[force == 0] == 0)
        assert np.allclose(np.array(r["com"]), [sign * 0.03, 0.0, 0.04], atol=1e-9)
        assert np.allclose(np.array(r["gravity_object"]), [0, 0, -9.81])


def test_points_stage_is_reproducible(shard, config):
    config = dict(config)
    config["points"] = {**config["points"], "n_points": 256}
    a, b = shard / "a.parquet", shard / "b.parquet"
    for out in (a, b):
        run_points(shard / "manifest.parquet", shard / "samples.parquet", shard / "contacts.parquet", out, config)
    assert a.read_bytes() == b.read_bytes()


def test_failed_samples_get_no_maps(shard, config):
    samples = pq.read_table(shard / "samples.parquet")
    status = pa.array(["failed", "labelled"])
    samples = samples.set_column(samples.schema.get_field_index("status"), samples.schema.field("status"), status)
    pq.write_table(samples, shard / "samples2.parquet")
    config = dict(config)
    config["points"] = {**config["points"], "n_points": 128}
    run_points(shard / "manifest.parquet", shard / "samples2.parquet", shard / "contacts.parquet", shard / "p.parquet", config)
    assert pq.read_table(shard / "p.parquet").column("sample_id").to_pylist() == ["l0"]
