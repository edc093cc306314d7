"""The sample manifest: reading, validation of the table and its files, mirroring."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import trimesh

from forcelabel.config import MANIFEST_SCHEMA, default_settings
from forcelabel.datasets import manifest as manifest_mod
from forcelabel.datasets.manifest import (
    COLUMNS,
    ManifestError,
    Problem,
    format_problems,
    read_manifest,
    read_rows,
    validate_manifest,
)
from forcelabel.meshes import (
    mirror_left,
    mirror_pose,
    object_key,
    quat_to_matrix,
    read_mesh,
    transform,
)

CONFIG = default_settings()
N_PARTS = CONFIG.hand.n_parts


def write_tsv(path: Path, rows: list[dict], columns=COLUMNS) -> Path:
    lines = ["\t".join(columns)]
    lines += ["\t".join(str(row.get(c, "")) for c in columns) for row in rows]
    path.write_text("\n".join(lines) + "\n")
    return path


def row(
    sample_id,
    hand="hand.ply",
    labels="hand_labels.npy",
    side="right",
    oid="mug",
    obj="mug.obj",
    pos=(0.0, 0.0, 0.1),
    quat=(1.0, 0.0, 0.0, 0.0),
):
    return dict(
        sample_id=sample_id,
        hand_mesh=hand,
        hand_labels=labels,
        side=side,
        object_id=oid,
        object_mesh=obj,
        obj_x=pos[0],
        obj_y=pos[1],
        obj_z=pos[2],
        obj_qw=quat[0],
        obj_qx=quat[1],
        obj_qy=quat[2],
        obj_qz=quat[3],
    )


@pytest.fixture
def data(tmp_path: Path) -> Path:
    """A hand stand-in (icosphere, 162 vertices, 16 labelled parts) and two objects."""
    hand = trimesh.creation.icosphere(subdivisions=2, radius=0.05)
    hand.export(tmp_path / "hand.ply")
    n = len(hand.vertices)
    labels = np.arange(n, dtype=np.int64) % N_PARTS
    np.save(tmp_path / "hand_labels.npy", labels)
    (tmp_path / "hand_labels.txt").write_text("\n".join(map(str, labels)) + "\n")
    (tmp_path / "sub").mkdir()
    trimesh.creation.box(extents=(0.08, 0.06, 0.1)).export(tmp_path / "sub" / "mug.obj")
    trimesh.creation.icosphere(subdivisions=1, radius=0.03).export(tmp_path / "ball.stl")
    # broken files
    bad = hand.vertices.copy()
    bad[7, 1] = np.nan
    trimesh.Trimesh(bad, hand.faces, process=False).export(tmp_path / "hand_nan.ply")
    (tmp_path / "empty.obj").write_text("# no vertices, no faces\n")
    np.save(tmp_path / "labels_short.npy", labels[:-2])
    out_of_range = labels.copy()
    out_of_range[[3, 5]] = [N_PARTS, -1]
    np.save(tmp_path / "labels_range.npy", out_of_range)
    return tmp_path


def good_rows():
    return [
        row("s01", obj="sub/mug.obj"),
        row(
            "s02",
            labels="hand_labels.txt",
            side="left",
            obj="sub/mug.obj",
            quat=(0.5, 0.5, 0.5, 0.5),
        ),
        row("s03", oid="ball", obj="ball.stl", pos=(0.01, -0.02, 0.03)),
    ]


def test_valid_manifest_has_no_problems_and_reads(data: Path):
    path = write_tsv(data / "manifest.tsv", good_rows())
    assert validate_manifest(path, CONFIG) == []
    samples = read_manifest(path)
    assert [s.sample_id for s in samples] == ["s01", "s02", "s03"]
    s2 = samples[1]
    assert s2.side == "left"
    assert s2.hand_mesh == data / "hand.ply"
    assert s2.hand_labels == data / "hand_labels.txt"
    assert s2.object_mesh == data / "sub" / "mug.obj"
    assert s2.hand_mesh.is_absolute()
    np.testing.assert_array_equal(s2.quaternion, [0.5, 0.5, 0.5, 0.5])
    np.testing.assert_array_equal(samples[2].position, [0.01, -0.02, 0.03])
    with pytest.raises(AttributeError):
        s2.side = "right"  # frozen


def test_parquet_manifest_reads_like_tsv(data: Path):
    tsv = write_tsv(data / "manifest.tsv", good_rows())
    rows = good_rows()
    table = pa.Table.from_pylist(rows)
    pq.write_table(table, data / "manifest.parquet")
    assert validate_manifest(data / "manifest.parquet", CONFIG) == []
    assert read_manifest(data / "manifest.parquet") == read_manifest(tsv)


def test_every_problem_is_reported(data: Path, monkeypatch):
    rows = good_rows() + [
        row("s04", hand="missing_hand.ply"),  # 4 missing file
        row("s05", hand="hand_nan.ply"),  # 5 NaN vertex
        row("s06", oid="nothing", obj="empty.obj"),  # 6 empty mesh
        row("s07", labels="labels_short.npy"),  # 7 label count
        row("s01", obj="sub/mug.obj"),  # 8 duplicate id
        row("s09", oid="mug", obj="ball.stl"),  # 9 mug: other mesh
        row("s10", labels="labels_range.npy"),  # 10 labels range
        row("s11", side="up"),  # 11 bad side
        row("s12", quat=(1.0, 0.1, 0.0, 0.0)),  # 12 non-unit quat
        row("s13", pos=("nan", 0.0, 0.0)),  # 13 NaN position
        row("s/14"),  # 14 unsafe id
        row("s15", labels="missing_labels.npy", obj="missing_obj.ply", oid="gone"),  # 15
        row("s16", oid="nothing", obj="empty.obj"),  # 16 empty again
    ]
    for r in rows:
        if r["object_mesh"] == "mug.obj":
            r["object_mesh"] = "sub/mug.obj"
    path = write_tsv(data / "manifest.tsv", rows)

    # spy on mesh reading: each distinct object mesh is read once
    reads: list[Path] = []
    real = manifest_mod.read_mesh

    def counting(p, **kw):
        reads.append(Path(p))
        return real(p, **kw)

    monkeypatch.setattr(manifest_mod, "read_mesh", counting)
    problems = validate_manifest(path, CONFIG)
    assert all(isinstance(p, Problem) for p in problems)
    got = {(p.row, p.column) for p in problems}
    expected = {
        (4, "hand_mesh"),
        (5, "hand_mesh"),
        (6, "object_mesh"),
        (7, "hand_labels"),
        (8, "sample_id"),
        (9, "object_mesh"),
        (10, "hand_labels"),
        (11, "side"),
        (12, "obj_qw"),
        (13, "obj_x"),
        (14, "sample_id"),
        (15, "hand_labels"),
        (15, "object_mesh"),
        (16, "object_mesh"),
    }
    assert got == expected, format_problems(problems, path)

    def cause(r, c):
        (p,) = [p for p in problems if (p.row, p.column) == (r, c)]
        return p.cause

    assert cause(4, "hand_mesh") == f"file not found: {data / 'missing_hand.ply'}"
    assert "non-finite" in cause(5, "hand_mesh") and "first vertex 7" in cause(5, "hand_mesh")
    assert str(data / "hand_nan.ply") in cause(5, "hand_mesh")
    assert "empty mesh" in cause(6, "object_mesh") and "empty.obj" in cause(6, "object_mesh")
    assert "160 labels for a hand mesh of 162 vertices" in cause(7, "hand_labels")
    assert "duplicate sample id (first on row 1)" == cause(8, "sample_id")
    assert "'mug' names a different mesh than on row 1" in cause(9, "object_mesh")
    assert "2 labels outside 0..15" in cause(10, "hand_labels")
    assert "'up'" in cause(11, "side")
    assert "not a unit quaternion" in cause(12, "obj_qw")
    assert "non-finite" in cause(13, "obj_x")
    assert "s/14" in cause(14, "sample_id")
    assert cause(15, "object_mesh") == f"file not found: {data / 'missing_obj.ply'}"
    # no vertex or label checks on a missing file; sample ids carried
    assert {p.sample_id for p in problems if p.row == 8} == {"s01"}

    hand_reads = [p for p in reads if "hand" in p.name]
    object_reads = [p for p in reads if "hand" not in p.name]
    assert sorted(p.name for p in object_reads) == ["ball.stl", "empty.obj", "mug.obj"]
    assert sorted(p.name for p in hand_reads) == ["hand.ply", "hand_nan.ply", "missing_hand.ply"]

    text = format_problems(problems, path)
    lines = text.splitlines()
    assert len(lines) == len(problems) + 1
    # a TSV's rows by the file's lines: the header is line 1, data row 4 line 5
    assert f"LINE 5 (sample s04) hand_mesh: file not found: {data / 'missing_hand.ply'}" in lines
    assert lines[-1] == f"{path}: {len(problems)} problems in 13 rows"

    with pytest.raises(ManifestError) as err:
        read_manifest(path)  # table problems only: rows 8, 11-14
    for r in (8, 11, 12, 13, 14):
        assert f"LINE {r + 1} " in str(err.value)
    assert "LINE 5 " not in str(err.value)


def test_missing_column_and_unparsable_file(data: Path):
    cols = [c for c in COLUMNS if c != "side"]
    path = write_tsv(data / "manifest.tsv", good_rows(), columns=cols)
    problems = validate_manifest(path, CONFIG)
    assert [(p.row, p.column, p.cause) for p in problems] == [(0, "side", "missing column")]
    assert format_problems(problems, path).splitlines()[0] == "HEADER side: missing column"
    with pytest.raises(ManifestError, match="missing column"):
        read_manifest(path)

    junk = data / "junk.parquet"
    junk.write_bytes(b"PAR1 this is not parquet")
    (p,) = validate_manifest(junk, CONFIG)
    assert p.row == 0 and "cannot read the manifest as Parquet" in p.cause
    with pytest.raises(ManifestError, match="cannot read the manifest as Parquet"):
        read_manifest(junk)
    with pytest.raises(ManifestError, match="manifest not found"):
        read_manifest(data / "nope.tsv")


def test_schema_is_snakemake_compatible(data: Path):
    from snakemake.exceptions import WorkflowError
    from snakemake.utils import validate

    good = row("s01")
    validate(dict(good), str(MANIFEST_SCHEMA), set_default=False)
    for bad in (
        dict(good, side="up"),
        dict(good, sample_id="a b"),
        dict(good, obj_x="x"),
        {k: v for k, v in good.items() if k != "object_id"},
    ):
        with pytest.raises(WorkflowError):
            validate(bad, str(MANIFEST_SCHEMA), set_default=False)


def test_cli_validate_exit_status_names_every_row(data: Path):
    rows = good_rows() + [
        row("s04", hand="missing_hand.ply"),
        row("s05", hand="hand_nan.ply"),
        row("s06", oid="nothing", obj="empty.obj"),
        row("s07", labels="labels_short.npy"),
    ]
    path = write_tsv(data / "manifest.tsv", rows)
    res = subprocess.run(
        [sys.executable, "-m", "forcelabel.cli", "validate", str(path)],
        capture_output=True,
        text=True,
    )
    assert res.returncode != 0
    lines = path.read_text().splitlines()
    for r, sid in [(4, "s04"), (5, "s05"), (6, "s06"), (7, "s07")]:
        line = r + 1  # the file's line: the header is line 1
        assert f"LINE {line} (sample {sid})" in res.stderr and lines[line - 1].startswith(f"{sid}\t")
    assert "LINE 2 " not in res.stderr
    good = write_tsv(data / "good.tsv", good_rows())
    res = subprocess.run(
        [sys.executable, "-m", "forcelabel.cli", "validate", str(good)],
        capture_output=True,
        text=True,
    )
    assert res.returncode == 0, res.stderr


def test_object_key_is_by_content(data: Path):
    shutil.copy(data / "ball.stl", data / "renamed.stl")
    assert object_key(data / "ball.stl") == object_key(data / "renamed.stl")
    assert len(object_key(data / "ball.stl")) == 16
    assert object_key(data / "ball.stl") != object_key(data / "sub" / "mug.obj")


def test_mirror_left_keeps_a_closed_outward_mesh(data: Path):
    v, f = read_mesh(data / "hand.ply")
    mv, mf = mirror_left(v, f)
    np.testing.assert_array_equal(mv[:, 0], -v[:, 0])
    np.testing.assert_array_equal(mv[:, 1:], v[:, 1:])
    m = trimesh.Trimesh(mv, mf, process=False)
    assert m.is_winding_consistent and m.is_watertight
    original = trimesh.Trimesh(v, f, process=False).volume
    assert m.volume == pytest.approx(original, rel=1e-12) and m.volume > 0
    # face normals are the mirrored originals (outward stays outward)
    n0 = trimesh.Trimesh(v, f, process=False).face_normals * [-1, 1, 1]
    np.testing.assert_allclose(m.face_normals, n0, atol=1e-12)


def test_mirror_pose_equals_mirroring_world_vertices():
    rng = np.random.default_rng(3)
    box = trimesh.creation.box(extents=(0.1, 0.05, 0.02))
    # an asymmetric object, so that a wrong mirror shows
    u = box.vertices * [1.0, 1.0, 1.0] + [0.03, 0.01, -0.02]
    u[0] += [0.01, 0.02, 0.005]
    for _ in range(5):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        p = rng.normal(size=3) * 0.1
        world = transform(u, p, q)
        mirrored_world = world * [-1, 1, 1]
        mu, _ = mirror_left(u, box.faces)
        mp, mq = mirror_pose(p, q)
        np.testing.assert_allclose(transform(mu, mp, mq), mirrored_world, atol=1e-12)
        R = quat_to_matrix(mq)
        assert np.linalg.det(R) == pytest.approx(1.0)
        np.testing.assert_allclose(
            R, np.diag([-1, 1, 1]) @ quat_to_matrix(q) @ np.diag([-1, 1, 1]), atol=1e-12
        )


def test_sample_ids_starting_with_a_dash_are_rejected(data: Path):
    """'-rf' passed the id pattern and then broke the per-stage commands' arguments."""
    path = write_tsv(data / "manifest.tsv", good_rows() + [row("-rf", obj="sub/mug.obj")])
    problems = validate_manifest(path, CONFIG)
    assert [(p.row, p.sample_id, p.column) for p in problems] == [(4, "-rf", "sample_id")]
    assert "not starting with '-'" in problems[0].cause and "command-line argument" in problems[0].cause
    for read in (read_manifest, read_rows):
        with pytest.raises(ManifestError, match="LINE 5 \\(sample -rf\\) sample_id: bad value '-rf'"):
            read(path)
    # '-' inside an id, and ids of digits or dots, stay valid
    ok = write_tsv(data / "ok.tsv", [row(sid, obj="sub/mug.obj") for sid in ("a-b", "1.5", "_x")])
    assert validate_manifest(ok, CONFIG) == []


def test_a_header_only_manifest_is_rejected(data: Path):
    path = write_tsv(data / "manifest.tsv", [])
    (problem,) = validate_manifest(path, CONFIG)
    assert (problem.row, problem.cause) == (0, "no samples: the manifest has a header row and no data rows")
    for read in (read_manifest, read_rows):
        with pytest.raises(ManifestError, match="HEADER: no samples"):
            read(path)


def test_a_run_fails_a_bad_row_alone_as_validate_reports_it(data: Path):
    """read_rows (what a run reads): a bad quaternion, side or number, a second mesh for
    an object id are their own samples' reasons, worded as validate words them; only a
    problem that leaves no sample to fail (a sample id) stops the run."""
    from forcelabel.datasets.prepare import prepare

    rows = good_rows() + [
        row("s04", quat=(1.0, 0.1, 0.0, 0.0), obj="sub/mug.obj"),  # 4 non-unit quaternion
        row("s05", side="up", obj="sub/mug.obj"),  # 5
        row("s06", pos=("x", 0.0, 0.0), obj="sub/mug.obj"),  # 6 not a number
        row("s07", oid="mug", obj="ball.stl"),  # 7 mug: a second mesh
        row("s08", obj="missing.ply", oid="gone"),  # 8 a missing file: the stage's to record
    ]
    path = write_tsv(data / "manifest.tsv", rows)
    samples, reasons = read_rows(path)
    assert [s.sample_id for s in samples] == [r["sample_id"] for r in rows]
    assert sorted(reasons) == ["s04", "s05", "s06"]
    assert np.isnan(samples[5].obj_x) and samples[4].side == "up"
    prepared = prepare(path)
    assert sorted(prepared.problems) == ["s04", "s05", "s06", "s07"]
    validated = {p.sample_id: p for p in validate_manifest(path, CONFIG)}
    for sid, r in (("s04", 4), ("s05", 5), ("s06", 6), ("s07", 7)):
        p = validated[sid]
        assert prepared.problem(sid) == f"manifest row {r}, {p.column}: {p.cause}"
    assert "give each object mesh its own object id" in prepared.problem("s07")
    assert prepared.problem("s01") is None and prepared.problem("s08") is None
    # the prepared manifest keeps them, and row keys change with their row alone
    from forcelabel.datasets.prepare import prepare_manifest, read_prepared

    prepare_manifest(path, data / "prepared.parquet")
    again = read_prepared(data / "prepared.parquet")
    assert again.problems == prepared.problems
    assert [again.row_key(s.sample_id) for s in samples] == [prepared.row_key(s.sample_id) for s in samples]
    rows[0]["obj_z"] = 0.2
    moved = prepare(write_tsv(data / "moved.tsv", rows))
    changed = [s.sample_id for s in samples if moved.row_key(s.sample_id) != prepared.row_key(s.sample_id)]
    assert changed == ["s01"]
    # a duplicate id leaves no row to fail: the run stops, every problem listed
    dup = write_tsv(data / "dup.tsv", rows + [row("s01", obj="sub/mug.obj")])
    with pytest.raises(ManifestError) as err:
        read_rows(dup)
    assert "duplicate sample id (first on row 1)" in str(err.value) and "LINE 5 " in str(err.value)


def test_validate_warns_on_an_implausible_scale_and_a_hand_that_touches_nothing(data: Path):
    """A 1 m box (the millimetre mistake), a hand in millimetres and a hand 10 cm from
    its object are warnings (they fail nothing); the good rows warn of nothing."""
    trimesh.creation.box(extents=(1.0, 1.0, 1.0)).export(data / "box_1m.obj")
    hand_mm = trimesh.creation.icosphere(subdivisions=2, radius=50.0)  # the 5 cm hand in mm
    hand_mm.export(data / "hand_mm.ply")
    rows = good_rows()
    rows[1]["obj_z"] = 0.08  # the turned mug's shortest half-extent, 3 cm, above the hand's top (z = 5 cm)
    rows += [
        row("s04", oid="big", obj="box_1m.obj", pos=(0.0, 0.0, 0.55)),  # its face touches the hand
        row("s05", obj="sub/mug.obj", pos=(0.0, 0.0, 0.2)),  # mug bottom at z = 0.15: 10 cm above the hand
        row("s06", hand="hand_mm.ply", obj="sub/mug.obj"),
    ]
    path = write_tsv(data / "manifest.tsv", rows)
    warnings: list[Problem] = []
    assert validate_manifest(path, CONFIG, warnings) == []
    by_row: dict = {}
    for w in warnings:
        by_row.setdefault((w.row, w.column), []).append(w.cause)
    assert sorted(by_row) == [(4, "object_mesh"), (5, "hand_mesh"), (6, "hand_mesh")]
    assert len(by_row[(4, "object_mesh")]) == 1 and by_row[(4, "object_mesh")][0].startswith(
        "implausible object scale: its largest extent is 100 cm, outside validate.object_size_m = 1-50 cm")
    # the least distance is the gap, 10 cm (the hand's top vertex at z = 5 cm, the mug's bottom at 15 cm)
    assert by_row[(5, "hand_mesh")] == [
        "the hand touches nothing: its least distance to the object is 10 cm, more than validate.touch_margins = 3 "
        "contact margins (0.9 cm); check the object's pose and the hand's frame"
    ]
    # a hand in mm: 1000 times too big (and so, engulfing its object, touching nothing)
    assert by_row[(6, "hand_mesh")][0].startswith("implausible hand scale: its largest extent is 1e+04 cm")
    # the touch limit is validate.touch_margins x scene.margin_m: at 40 margins (12 cm) s05 touches
    config = CONFIG.updated({"validate": {"touch_margins": 40.0}})
    warnings = []
    validate_manifest(path, config, warnings)
    assert (5, "hand_mesh") not in {(w.row, w.column) for w in warnings}
    res = subprocess.run([sys.executable, "-m", "forcelabel.cli", "validate", str(path)],
                         capture_output=True, text=True)
    assert res.returncode == 0, res.stderr  # warnings only
    assert "WARNING LINE 5 (sample s04) object_mesh: implausible object scale" in res.stderr
    assert "WARNING LINE 6 (sample s05) hand_mesh: the hand touches nothing" in res.stderr


def test_validate_of_an_unreadable_manifest_is_one_line_and_exit_2(data: Path):
    for path in (data / "nothing.tsv", data / "hand_labels.npy"):
        res = subprocess.run([sys.executable, "-m", "forcelabel.cli", "validate", str(path)],
                             capture_output=True, text=True)
        assert res.returncode == 2 and len(res.stderr.strip().splitlines()) == 1, res.stderr
        assert str(path) in res.stderr and "Traceback" not in res.stderr


def test_the_prepared_manifest_is_the_same_bytes_in_two_clones(data: Path, tmp_path_factory, monkeypatch):
    """results/manifest.parquet stores the paths inside the working directory relative
    to its own folder: two clones (two folders) write the same bytes, and reading it
    resolves every path to the clone's own files."""
    from forcelabel.datasets.prepare import prepare_manifest, read_prepared

    outside = tmp_path_factory.mktemp("elsewhere")
    shutil.copy(data / "ball.stl", outside / "ball.stl")  # a dataset outside the clone: kept absolute
    rows = good_rows()
    rows[2]["object_mesh"] = str(outside / "ball.stl")
    written = []
    for name in ("clone_a", "clone_b"):
        clone = tmp_path_factory.mktemp(name)
        shutil.copytree(data, clone / "data")
        write_tsv(clone / "data" / "manifest.tsv", rows)
        monkeypatch.chdir(clone)
        prepare_manifest("data/manifest.tsv", "results/manifest.parquet")
        prepared_path = clone / "results" / "manifest.parquet"
        written.append(prepared_path.read_bytes())
        stored = pq.read_table(prepared_path).to_pydict()
        assert stored["hand_mesh"][0] == "../data/hand.ply" and stored["object_mesh"][0] == "../data/sub/mug.obj"
        assert stored["object_mesh"][2] == str(outside / "ball.stl")
        assert not any(str(clone) in str(v) for column in stored.values() for v in column)
        monkeypatch.chdir(outside)  # read from anywhere: resolved against the manifest's folder
        samples = read_prepared(prepared_path).samples
        assert samples[0].hand_mesh == clone / "data" / "hand.ply"
        assert samples[1].hand_labels == clone / "data" / "hand_labels.txt"
        assert samples[2].object_mesh == outside / "ball.stl"
    assert written[0] == written[1]


# ------------------------------------------------------------------ columns (10^6 rows)


def test_columns_read_as_the_rows_are(tmp_path, monkeypatch):
    """A clean manifest of mesh hands is read as columns (pyarrow), sample for sample,
    row key for row key and prepared byte for byte what the row-by-row reader gives."""
    from forcelabel.datasets.manifest import read_row_columns
    from forcelabel.datasets.prepare import Prepared, prepare, prepare_manifest

    data = tmp_path / "data"
    (data / "sub").mkdir(parents=True)
    rows = [row("s01"), row("s02", hand="./sub/h 2.ply", pos=(" 1e-3", "-0.25 ", "7")),
            row("s03", hand="../elsewhere/h3.ply", obj="sub/../mug.obj"),
            row("s04", hand=str(tmp_path / "abs.ply"), side="left", quat=(0.0, 1.0, 0.0, 0.0)),
            row("s.5_-x", labels="~/labels.npy")]
    plain = write_tsv(data / "plain.tsv", rows)
    plain.write_bytes(b"\xef\xbb\xbf" + plain.read_bytes().replace(b"\n", b"\r\n"))  # BOM, CRLF
    (data / "mug.obj").write_text("v 0 0 0\n")
    columns = read_row_columns(plain)
    assert columns is not None
    samples, problems = read_rows(plain)
    assert problems == {} and [columns.sample(k) for k in range(len(columns))] == samples
    assert columns.sample(1).obj_x == 1e-3 and columns.sample(1).hand_mesh == data / "sub" / "h 2.ply"

    fast = prepare(plain)
    assert fast.rows is not None and fast.samples == samples
    slow = Prepared(samples, fast.keys, {})
    assert [fast.row_key(s.sample_id) for s in samples] == [slow.row_key(s.sample_id) for s in samples]
    assert fast.hand_files("s02") == [str(p) for p in samples[1].hand_inputs()]
    assert fast.objects() == slow.objects() == {"mug": (str(data / "mug.obj"), fast.keys[0])}
    assert "s03" in fast and "s9" not in fast
    # the same prepared bytes as row by row (an empty MANO column changes nothing)
    mano = write_tsv(data / "with_mano.tsv", rows, columns=COLUMNS + ("mano_betas",))
    assert read_row_columns(mano) is not None
    prepare_manifest(mano, data / "fast.parquet")
    with monkeypatch.context() as patch:
        patch.setattr("forcelabel.datasets.prepare.read_row_columns", lambda path: None)
        assert prepare(plain).rows is None
        prepare_manifest(plain, data / "slow.parquet")
    assert (data / "fast.parquet").read_bytes() == (data / "slow.parquet").read_bytes()

    # a shard's key follows its rows' content, and only theirs
    ids = [s.sample_id for s in samples]
    moved = rows[:2] + [dict(rows[2], obj_z=0.5)] + rows[3:]
    again = prepare(write_tsv(data / "moved.tsv", moved))
    assert again.rows_key(ids[:2]) == fast.rows_key(ids[:2])
    assert again.rows_key(ids[2:]) != fast.rows_key(ids[2:])
    assert fast.rows_key(ids[1:3]) != fast.rows_key(ids[2:4])


@pytest.mark.parametrize("change", [
    # "1_0": float() reads 10, pyarrow declines
    dict(quat=(1.0, 0.1, 0.0, 0.0)), dict(side="up"), dict(pos=("x", 0, 0)), dict(pos=("1_0", 0, 0)),
    dict(pos=("nan", 0, 0)), dict(pos=("inf", 0, 0)), dict(sample_id="-a"), dict(sample_id=".."),
    dict(sample_id="a b"), dict(sample_id="s01"), dict(hand=""), dict(oid=" "),
])
def test_columns_leave_every_problem_to_the_rows(tmp_path, change):
    """Any row with a problem (or a doubt) makes the columns reader decline, so that
    the row-by-row reader words it; prepare() then fails that row as before."""
    from forcelabel.datasets.manifest import read_row_columns
    from forcelabel.datasets.prepare import prepare

    changed = {"sample_id": "s02", **change}
    sid = changed.pop("sample_id")
    path = write_tsv(tmp_path / "manifest.tsv", [row("s01"), row(sid, **changed)])
    assert read_row_columns(path) is None
    try:
        samples, problems = read_rows(path)
    except ManifestError:
        return  # a sample id's problem stops the run, as before
    assert list(problems) == ([] if change.get("pos", ("",))[0] == "1_0" else [sid])
    assert prepare(path).problems == problems


def test_a_prepared_manifest_of_an_earlier_version_still_reads(tmp_path):
    """A prepared manifest written before the MANO and problem columns is read row by row."""
    from forcelabel.datasets.prepare import read_prepared

    columns = {c: [v] for c, v in row("s01").items()} | {"object_key": ["k"]}
    pq.write_table(pa.table(columns), tmp_path / "old.parquet")
    old = read_prepared(tmp_path / "old.parquet")
    assert old.rows is None and old.sample("s01").hand_mesh == tmp_path / "hand.ply" and old.problems == {}


def test_columns_of_parquet_and_ragged_tsv(tmp_path):
    from forcelabel.datasets.manifest import read_row_columns

    table = pa.table({c: [v] for c, v in row("s01").items()})
    pq.write_table(table, tmp_path / "m.parquet")
    assert [read_row_columns(tmp_path / "m.parquet").sample(0)] == read_rows(tmp_path / "m.parquet")[0]
    padded = pa.table({c: [(" s01" if c == "sample_id" else v)] for c, v in row("s01").items()})
    pq.write_table(padded, tmp_path / "padded.parquet")  # Parquet strings are not stripped
    assert read_row_columns(tmp_path / "padded.parquet") is None
    tsv = write_tsv(tmp_path / "ragged.tsv", [row("s01")])
    tsv.write_text(tsv.read_text().rstrip("\n") + "\textra\n")
    assert read_row_columns(tsv) is None


def test_shards_grow_past_max_shards(tmp_path):
    """shard.max_shards: at most that many shards, each of ceil(n / max_shards) once
    that passes samples_per_shard; a job reads its own shard's rows alone."""
    from forcelabel.datasets.prepare import prepare, prepare_manifest, read_shard, shard_rows, shard_size

    assert shard_size(100, 64, None) == 64 and shard_size(100, 64, 2000) == 64
    assert shard_size(10**6, 64, 2000) == 500 and shard_size(128_001, 64, 2000) == 65
    assert shard_rows(130, 2, 64) == range(128, 130)
    with pytest.raises(IndexError):
        shard_rows(130, 3, 64)
    path = write_tsv(tmp_path / "manifest.tsv", [row(f"s{k:02d}") for k in range(11)])
    prepared = prepare(path)
    shards = prepared.shards(2, 3)  # 11 samples, at most 3 shards: 4, 4, 3
    assert [len(s) for s in shards] == [4, 4, 3] and sum(shards, []) == prepared.ids
    prepare_manifest(path, tmp_path / "prepared.parquet")
    for k, ids in enumerate(shards):
        one = read_shard(tmp_path / "prepared.parquet", k, 2, 3)
        assert one.ids == ids and len(one) == len(ids)
        assert [one.row_key(s) for s in ids] == [prepared.row_key(s) for s in ids]


def test_files_state_follows_writes_not_reads(tmp_path):
    from forcelabel.files import files_state

    a, b = tmp_path / "a.ply", tmp_path / "b.ply"
    a.write_text("one")
    state = files_state([a, b])
    assert files_state([a, b]) == state and a.read_text() == "one"
    b.write_text("new")  # added
    assert files_state([a, b]) != state
    added = files_state([a, b])
    a.write_text("two")  # same size, new content: a new time
    os.utime(a, ns=(1, 1))
    assert files_state([a, b]) != added
    b.unlink()
    assert files_state([a, b]) not in (state, added)
