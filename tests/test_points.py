"""Per-point maps (docs/method.md 7): the normal-fixed nearest hand point (no leak through
a thin wall), contact function, affinity sets, the spread of empty sets and their
force conservation, fitted force classes, and the stage on a small synthetic shard
with a right and a left sample."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import trimesh

from forcelabel.config import default_settings
from forcelabel.learning.points import (
    POINTS_SCHEMA,
    affinity_sets,
    capsule_contact,
    class_values,
    fit_force_edges,
    force_bin_edges,
    force_class,
    force_map,
    nearest_hand_points,
    normal_fixed_distance,
    point_maps,
    run_points,
)
from helpers import label_arrays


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
    assign, shares, n_empty = affinity_sets(pts, nrm, contact, labels, label_n, 0.1, 0.5, 0.01)
    assert n_empty >= 1
    F = force_map(shares, forces, len(pts))
    for j, (members, fraction) in enumerate(shares):
        assert len(members) >= 1 and np.all(fraction > 0)
        # each label's shares sum to its N_j
        assert np.sum(forces[j] * fraction) == pytest.approx(forces[j], abs=1e-12)
        primary = np.flatnonzero(assign == j)
        if len(primary):
            assert set(primary) == set(members)
            np.testing.assert_allclose(fraction, 1.0 / len(primary))
            assert np.all(contact[primary] > 0.5)
    assert F.sum() == pytest.approx(forces.sum(), rel=1e-12)
    assert np.all(F >= 0)
    # without crowding and with every label in the contact region, F_i of A_j sum to N_j
    top = pts[pts[:, 2] > 0.045]
    labels2 = top[:4]
    assign2, shares2, ne2 = affinity_sets(pts, nrm, contact, labels2, labels2 / 0.05, 0.1, 0.5, 0.01)
    F2 = force_map(shares2, forces[:4], len(pts))
    assert ne2 == 0
    for j in range(4):
        assert F2[assign2 == j].sum() == pytest.approx(forces[j], rel=1e-12)
    assert np.all(F2[assign2 < 0] == 0)


def test_no_labels_no_force():
    pts = np.random.default_rng(0).normal(size=(50, 3))
    assign, shares, ne = affinity_sets(pts, pts, np.ones(50), np.zeros((0, 3)), np.zeros((0, 3)), 0.1, 0.5, 0.01)
    assert np.all(assign == -1) and shares == [] and ne == 0
    assert np.all(force_map(shares, np.zeros(0), 50) == 0)


def _grid(spacing=0.004, half=0.04):
    """A flat patch of points on z = 0, normals +z (outward)."""
    xs = np.arange(-half, half + 1e-9, spacing)
    pts = np.array([[x, y, 0.0] for x in xs for y in xs])
    return pts, np.tile([0.0, 0.0, 1.0], (len(pts), 1))


def test_two_labels_1_mm_apart_spread_their_force_over_the_patch():
    """Two labels closer together than the point spacing: the one whose set is empty
    (every point of the patch is nearer the other by the normal-fixed distance) has
    its force spread over the contact patch around it, not put on one point; each
    label's force sums exactly."""
    pts, nrm = _grid()
    contact = (np.linalg.norm(pts[:, :2], axis=1) < 0.012).astype(float)  # a fingertip patch
    c = np.array([[0.001, 0.001, 0.0], [0.002, 0.001, 0.0]])  # 1 mm apart, between grid points
    tilt = np.array([0.0, np.sin(0.6), np.cos(0.6)])  # the second contact's normal, tilted
    normals = np.array([[0.0, 0.0, 1.0], tilt])
    n = np.array([2.0, 3.0])
    assign, shares, n_empty = affinity_sets(pts, nrm, contact, c, normals, 0.1, 0.5, 0.01)
    assert n_empty == 1 and not (assign == 1).any()
    members, fraction = shares[1]
    assert len(members) >= 9  # the points of the patch within 1 cm
    assert np.all(contact[members] > 0.5)
    assert fraction.sum() == pytest.approx(1.0, abs=1e-15)
    assert fraction.max() < 0.25  # no spike: the largest share is under a quarter
    # the nearest points carry the most
    d = np.linalg.norm(pts[members] - c[1], axis=1)
    assert d.max() < 0.01 and fraction[np.argmin(d)] == fraction.max()
    F = force_map(shares, n, len(pts))
    assert F.sum() == pytest.approx(5.0, rel=1e-14)
    own = force_map([shares[1]], n[1:], len(pts))
    assert own.sum() == pytest.approx(3.0, rel=1e-14)
    assert own.max() < 0.25 * 3.0


def _slab_scene(thickness=0.003, n_points=3000):
    """A 6 x 6 cm slab (its two large faces at z = 0 and z = -thickness) and a
    fingertip cube pressed onto the top face: points, normals, hand mesh."""
    slab = trimesh.creation.box(extents=[0.06, 0.06, thickness])
    slab.apply_translation([0.0, 0.0, -thickness / 2])
    pts, face = trimesh.sample.sample_surface(slab, n_points, seed=1)
    finger = trimesh.creation.box(extents=[0.014, 0.014, 0.014])
    finger.apply_translation([0.0, 0.0, 0.007 - 0.0005])  # 0.5 mm into the top face
    return np.asarray(pts), np.asarray(slab.face_normals[face]), finger


@pytest.fixture
def settings():
    """The default settings (docs/method.md's values)."""
    return default_settings()


def test_a_fingertip_on_a_thin_wall_puts_no_force_on_its_far_face(settings):
    """The normal-fixed distance: the far face of a 3 mm slab is not in contact and
    gets no force, though the fingertip is 3 mm from it (Euclidean nearness would
    mark it as contact and put force there)."""
    pts, nrm, finger = _slab_scene()
    top = nrm[:, 2] > 0.9
    far = nrm[:, 2] < -0.9
    under = np.linalg.norm(pts[:, :2], axis=1) < 0.006
    labels = np.array([[0.0, 0.0, 0.0], [0.003, 0.002, 0.0]])
    normals = np.tile([0.0, 0.0, 1.0], (2, 1))
    maps = point_maps(pts, nrm, finger.vertices, finger.faces, np.full(len(finger.vertices), 15),
                      labels, normals, np.array([2.0, 1.0]), settings.points)
    assert (maps.contact[top & under] > 0.99).all()
    assert (maps.contact[far] <= settings.points.contact_threshold).all()
    assert maps.force[far].sum() == 0.0
    assert maps.force[top].sum() == pytest.approx(3.0, rel=1e-12)
    # the far face's nearest hand point is the fingertip's far side, not through the wall
    assert maps.hand_distance[far & under].min() > 0.01
    # plain Euclidean nearness (w = 0) would mark the far face as contact
    euclid = point_maps(pts, nrm, finger.vertices, finger.faces, np.full(len(finger.vertices), 15),
                        labels, normals, np.array([2.0, 1.0]),
                        settings.updated({"points": {"normal_weight": 0.0}}).points)
    assert (euclid.contact[far & under] > 0.5).sum() > 10


def test_nearest_hand_point_is_exact_by_the_normal_fixed_distance():
    """Against brute force over the mesh's triangles: the least |p - q| + w (1 + n_p.n_f)
    over every triangle's closest point."""
    rng = np.random.default_rng(5)
    hand = trimesh.creation.icosphere(subdivisions=2, radius=0.02)
    hand.apply_translation([0.0, 0.0, 0.03])
    query = rng.normal(scale=0.02, size=(60, 3))
    qn = rng.normal(size=(60, 3))
    qn /= np.linalg.norm(qn, axis=1, keepdims=True)
    w = 0.1
    closest, dist, _ = nearest_hand_points(query, qn, hand.vertices, hand.faces, np.zeros(len(hand.vertices), int),
                                           w, n_samples=2000, exact_within=1.0, seed=0)
    tris = hand.triangles
    for i in range(len(query)):
        on = trimesh.triangles.closest_point(tris, np.repeat(query[i][None], len(tris), axis=0))
        cost = np.linalg.norm(on - query[i], axis=1) + w * (1 + hand.face_normals @ qn[i])
        # the point found may lie on an edge: its best face there
        on_q = trimesh.triangles.closest_point(tris, np.repeat(closest[i][None], len(tris), axis=0))
        faces_at_q = np.linalg.norm(on_q - closest[i], axis=1) < 1e-9
        got = np.linalg.norm(closest[i] - query[i]) + w * (1 + (hand.face_normals[faces_at_q] @ qn[i]).min())
        assert got == pytest.approx(cost.min(), abs=1e-9)
        assert dist[i] == pytest.approx(np.linalg.norm(closest[i] - query[i]))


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


def test_force_edges_fitted_to_a_known_log_normal():
    """log F ~ N(mu, sigma): 15 edges from exp(mu - 3 sigma) to exp(mu + 3 sigma), 14
    intervals of one ratio exp(6 sigma / 14); the authors' GRAB edges (2.19e-3 to
    12.27 N) are such a fit, of ratio 1.852. Zeros (no force) are left out."""
    rng = np.random.default_rng(0)
    mu, sigma = np.log(0.164), 0.6166 * 14 / 6  # the GRAB edges' centre and spread
    forces = np.concatenate([np.exp(rng.normal(mu, sigma, 200_000)), np.zeros(50_000)])
    edges = fit_force_edges(forces, 16, 3.0)
    assert len(edges) == 15
    assert edges[0] == pytest.approx(2.19e-3, rel=0.02)
    assert edges[-1] == pytest.approx(12.27, rel=0.02)
    np.testing.assert_allclose(edges[1:] / edges[:-1], 1.852, rtol=0.005)
    # within the edges: 99.73 % of the forces above 0 (three sigmas)
    inside = (forces > edges[0]) & (forces < edges[-1])
    assert inside.sum() / (forces > 0).sum() == pytest.approx(0.9973, abs=0.001)
    with pytest.raises(ValueError):
        fit_force_edges(np.zeros(10), 16)


# ---------------------------------------------------------------------------- the stage


def _write_mesh(path, mesh):
    mesh.export(str(path))
    return path


@pytest.fixture
def shard(tmp_path, settings):
    """Prepared manifest, samples and contacts tables of two samples of one box,
    right and left, each touched on its face x = 0.06 by a small cube 'hand' (every
    vertex Thumb3); the labels, as the label stage writes them, in the frames of the
    manifest."""
    from forcelabel.datasets.prepare import prepare_manifest
    from forcelabel.labelling.shard import SampleRecord, tables

    # an object off-centre in x, so that mirroring moves it
    box = trimesh.creation.box(extents=[0.06, 0.04, 0.08])
    box.apply_translation([0.03, 0.0, 0.04])  # x in [0, 0.06]
    obj = _write_mesh(tmp_path / "box.ply", box)
    # the hand cube just beyond the face x = 0.06, touching it (as a right or a left hand)
    hand = trimesh.creation.box(extents=[0.02, 0.02, 0.02])
    hand.apply_translation([0.06 + 0.01 + 0.0005, 0.0, 0.04])
    rows = []
    for sid, side in (("r0", "right"), ("l0", "left")):
        hp = _write_mesh(tmp_path / f"{sid}.ply", hand)
        np.save(tmp_path / f"{sid}.labels.npy", np.full(len(hand.vertices), 15, dtype=np.int64))
        rows.append([sid, hp.name, f"{sid}.labels.npy", side, "box", obj.name, 0, 0, 0, 1, 0, 0, 0])
    header = ("sample_id hand_mesh hand_labels side object_id object_mesh "
              "obj_x obj_y obj_z obj_qw obj_qx obj_qy obj_qz").split()
    (tmp_path / "manifest.tsv").write_text(
        "\n".join("\t".join(map(str, r)) for r in [header, *rows]) + "\n"
    )
    prepare_manifest(tmp_path / "manifest.tsv", tmp_path / "manifest.parquet")

    def labels(side):
        pts = np.array([[0.06, y, z] for y in (-0.005, 0.005) for z in (0.035, 0.045)])
        # normals point from the hand into the object: -x
        frame = np.tile(np.array([[-1.0, 0, 0], [0, 1, 0], [0, 0, -1.0]]), (4, 1, 1))
        force = np.array([[2.0, 0.1, 0.0], [1.0, 0.0, 0.0], [0.5, 0.0, 0.0], [0.0, 0.0, 0.0]])
        return label_arrays(
            dampratio=np.array(1.0), displacement=np.zeros(3), displacement_norm=np.array(0.001),
            label_frame=np.array(10), label_time=np.array(0.01), stable=np.array(True),
            weight=np.array(1.0), coarse_dampratios=np.ones(2), coarse_displacements=np.ones(2),
            fine_dampratios=np.ones(2), fine_displacements=np.ones(2),
            point_world=pts, point_object=pts, frame=frame, force_local=force,
            force_world=np.einsum("jki,jk->ji", frame, force), part=np.full(4, 15), dist=np.zeros(4),
            mirrored=np.array(side == "left"), com_object=np.array([0.03, 0.0, 0.04]),
        )

    recs = [SampleRecord("r0", "box", "right"), SampleRecord("l0", "box", "left")]
    samples, contacts = tables(recs, [labels("right"), labels("left")], [None, None], settings)
    pq.write_table(samples, tmp_path / "samples.parquet")
    pq.write_table(contacts, tmp_path / "contacts.parquet")
    return tmp_path


def test_points_stage_on_right_and_mirrored_left(shard, settings):
    """The maps are made in the manifest's frames; the left sample's row is then the
    mirror image (its points on the mirrored box, x in [-0.06, 0]), the right hand's
    grasp the model learns."""
    settings = settings.updated({"points": {"n_points": 512}})
    out = shard / "points.parquet"
    run_points(shard / "manifest.parquet", shard / "samples.parquet", shard / "contacts.parquet", out, settings)
    pf = pq.ParquetFile(out)
    assert pf.num_row_groups == 2  # one sample per row group: read one at a time
    table = pf.read()
    # the schema is documented: every field has a unit and a description
    assert table.schema.names == POINTS_SCHEMA.names
    for field in table.schema:
        assert set(field.metadata) >= {b"unit", b"description"}
    rows = {r["sample_id"]: r for r in table.to_pylist()}
    for sid, face_x, sign in (("r0", 0.06, 1.0), ("l0", -0.06, -1.0)):
        r = rows[sid]
        pts = np.array(r["points"])
        nrm = np.array(r["normals"])
        contact = np.array(r["contact"])
        force = np.array(r["force"])
        assert r["mirrored"] == (sid == "l0")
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
        assert np.all(contact[force > 0] > 0.5)
        assert np.all(np.abs(pts[force > 0, 0] - face_x) < 1e-6)  # on the touched face
        # the samples table's centre of mass (the hulls'), mirrored with the row
        assert np.allclose(np.array(r["com"]), [sign * 0.03, 0.0, 0.04], atol=1e-12)
        assert np.allclose(np.array(r["gravity_object"]), [0, 0, -9.81])
        np.testing.assert_allclose(np.linalg.det(np.array(r["rotation"]).reshape(3, 3)), 1.0)


def test_points_stage_is_reproducible(shard, settings):
    settings = settings.updated({"points": {"n_points": 256}})
    a, b = shard / "a.parquet", shard / "b.parquet"
    for out in (a, b):
        run_points(shard / "manifest.parquet", shard / "samples.parquet", shard / "contacts.parquet", out, settings)
    assert a.read_bytes() == b.read_bytes()


def test_failed_samples_get_no_maps(shard, settings):
    samples = pq.read_table(shard / "samples.parquet")
    status = pa.array(["failed", "labelled"])
    samples = samples.set_column(samples.schema.get_field_index("status"), samples.schema.field("status"), status)
    pq.write_table(samples, shard / "samples2.parquet")
    settings = settings.updated({"points": {"n_points": 128}})
    run_points(shard / "manifest.parquet", shard / "samples2.parquet", shard / "contacts.parquet", shard / "p.parquet",
               settings)
    assert pq.read_table(shard / "p.parquet").column("sample_id").to_pylist() == ["l0"]
