"""Four bad inputs, each ending in one line naming its row or file and the cause
(issue 23), with real parts: MuJoCo, CoACD, torch, Snakemake in subprocesses, Parquet.

1. an all-zero quaternion: ``forcelabel validate`` names its row (it used to end in a
   traceback of the touch check), and a run fails that row alone (stage manifest);
2. an object mesh of zero volume (a flat sheet, open or closed-looking, tilted or
   not): refused by validate and failed by its stage (decompose_object) before
   CoACD gives it a volume and the scene a 1 kg mass;
3. a model.pt holding a pickled object (code): refused as it loads, one line, exit 2;
   a trained model and its training state load weights only;
4. every target dry-runs on a fresh copy of the repository, with and without the
   two-meshes config (``optimise`` ended in "'int' object has no attribute
   'constrain'").
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh

from forcelabel.config import default_settings
from forcelabel.datasets.manifest import COLUMNS, validate_manifest
from forcelabel.datasets.prepare import prepare
from forcelabel.meshes import flat_problem, open_edges, read_mesh, thinnest_extent

REPO = Path(__file__).resolve().parents[1]
CONFIG = default_settings()
MIN_THICKNESS = CONFIG.decompose.object.min_thickness_m
FORCELABEL = str(Path(sys.executable).parent / "forcelabel")
UNIT_QUATERNION_CAUSE = "quaternion (obj_qw, obj_qx, obj_qy, obj_qz) is not a unit quaternion: norm 0"


def run_env() -> dict[str, str]:
    env = dict(os.environ)
    env["PATH"] = os.pathsep.join([str(Path(sys.executable).parent), env.get("PATH", "")])
    return env


def write_manifest(path: Path, rows: list[dict]) -> Path:
    lines = ["\t".join(COLUMNS)] + ["\t".join(str(r[c]) for c in COLUMNS) for r in rows]
    path.write_text("\n".join(lines) + "\n")
    return path


def row(sample_id: str, obj: str, quat=(1.0, 0.0, 0.0, 0.0), oid: str | None = None, z: float = 0.1) -> dict:
    return dict(
        sample_id=sample_id, hand_mesh="hand.ply", hand_labels="hand_labels.npy", side="right",
        object_id=oid or Path(obj).stem, object_mesh=obj, obj_x=0.0, obj_y=0.0, obj_z=z,
        obj_qw=quat[0], obj_qx=quat[1], obj_qy=quat[2], obj_qz=quat[3],
    )


def tilt() -> np.ndarray:
    """A rotation about no axis of the frame (a sheet's vertices then round off its plane)."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_euler("xyz", [0.3, 0.7, 1.1]).as_matrix()


SQUARE = np.array([[0.0, 0.0, 0.0], [0.08, 0.0, 0.0], [0.08, 0.08, 0.0], [0.0, 0.08, 0.0]]) - [0.04, 0.04, 0.0]
ONE_SIDE = np.array([[0, 1, 2], [0, 2, 3]])
TWO_SIDES = np.array([[0, 1, 2], [0, 2, 3], [0, 2, 1], [0, 3, 2]])  # every edge twice: closed-looking


@pytest.fixture
def data(tmp_path: Path) -> Path:
    """A hand stand-in (icosphere, 16 labelled parts), a box, a thin but solid plate,
    and flat sheets: one square (open), the same tilted in float32 (STL), and a
    tilted double-sided square (closed-looking, planar)."""
    hand = trimesh.creation.icosphere(subdivisions=2, radius=0.05)
    hand.export(tmp_path / "hand.ply")
    np.save(tmp_path / "hand_labels.npy", np.arange(len(hand.vertices), dtype=np.int64) % CONFIG.hand.n_parts)
    trimesh.creation.box(extents=(0.08, 0.06, 0.1)).export(tmp_path / "box.obj")
    trimesh.creation.box(extents=(0.08, 0.08, 0.0005)).export(tmp_path / "plate.obj")  # 0.5 mm: solid
    trimesh.Trimesh(SQUARE, ONE_SIDE, process=False).export(tmp_path / "square.obj")
    trimesh.Trimesh(SQUARE @ tilt().T, ONE_SIDE, process=False).export(tmp_path / "tilted.stl")
    trimesh.Trimesh(SQUARE @ tilt().T, TWO_SIDES, process=False).export(tmp_path / "closed_sheet.ply")
    return tmp_path


# ------------------------------------------------------------- 1. an all-zero quaternion


def test_validate_names_a_zero_quaternion_row_and_a_run_fails_it_alone(data: Path):
    """validate: the row named with its cause, exit 1, no traceback (the touch check
    normalised the zero quaternion into NaN); the run's reading of the manifest makes
    it that sample's failed row (stage manifest), in validate's words, the other
    rows untouched."""
    path = write_manifest(data / "manifest.tsv", [
        row("s01", "box.obj"), row("s02", "box.obj", quat=(0.0, 0.0, 0.0, 0.0)), row("s03", "box.obj"),
    ])
    proc = subprocess.run([FORCELABEL, "validate", str(path)], env=run_env(), capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 1, proc.stderr
    assert "Traceback" not in proc.stderr and "nan" not in proc.stderr.lower()
    assert proc.stderr.strip().splitlines() == [
        f"LINE 3 (sample s02) obj_qw: {UNIT_QUATERNION_CAUSE}",
        f"{path}: 1 problem in 1 row",
    ]
    # in process too, with the warnings asked for (the touch check is where it broke)
    warnings: list = []
    problems = validate_manifest(path, CONFIG, warnings)
    assert [(p.row, p.sample_id, p.column, p.cause) for p in problems] == [(2, "s02", "obj_qw", UNIT_QUATERNION_CAUSE)]
    assert [w for w in warnings if w.sample_id == "s02"] == []
    # a run: that row's failure reason, the others none
    prepared = prepare(path)
    assert prepared.problems == {"s02": f"manifest row 2, obj_qw: {UNIT_QUATERNION_CAUSE}"}


# ------------------------------------------------------------- 2. a flat object mesh


def test_the_thinnest_extent_of_a_sheet_is_its_rounding_and_of_a_plate_its_thickness(data: Path):
    """Why a threshold: a tilted sheet read back is not exactly flat (float32, or a few
    decimals), though far thinner than decompose.object.min_thickness_m; a 0.5 mm
    plate is far thicker."""
    assert thinnest_extent(read_mesh(data / "square.obj", merge=True)[0]) == 0.0
    for name in ("tilted.stl", "closed_sheet.ply"):
        thickness = thinnest_extent(read_mesh(data / name, merge=True)[0])
        assert 0.0 <= thickness < MIN_THICKNESS / 100, (name, thickness)
    assert thinnest_extent(read_mesh(data / "plate.obj", merge=True)[0]) == pytest.approx(0.0005)
    v, f = read_mesh(data / "closed_sheet.ply", merge=True)
    assert open_edges(f) == 0  # closed-looking: validate's open-surface warning would not catch it
    assert flat_problem(read_mesh(data / "plate.obj", merge=True)[0], MIN_THICKNESS) is None


def test_a_flat_object_is_refused_by_validate_and_by_its_stage_before_coacd(data: Path, tmp_path: Path):
    """validate names each row of a flat object (its cause, the file) and nothing of the
    box or the plate; decompose_object fails each flat mesh with the same cause (a
    failure record, no hulls, no cache entry, no CoACD), as its samples' reason."""
    from forcelabel.failures import Failure
    from forcelabel.labelling.decompose_object import run_decompose_object
    from forcelabel.labelling.hull_file import load_hulls

    flats = ("square.obj", "tilted.stl", "closed_sheet.ply")
    rows = [row("box", "box.obj"), row("plate", "plate.obj", z=0.052)] + [row(f"s_{Path(n).stem}", n) for n in flats]
    path = write_manifest(data / "manifest.tsv", rows)
    causes = {n: flat_problem(read_mesh(data / n, merge=True)[0], MIN_THICKNESS) for n in flats}
    assert all(c and c.startswith("zero volume: the mesh is flat (its extent along its thinnest axis is ")
               for c in causes.values())
    assert causes["square.obj"] == (
        f"zero volume: the mesh is flat (its extent along its thinnest axis is 0 m, under "
        f"decompose.object.min_thickness_m = {MIN_THICKNESS:g} m), so it has no volume to give a mass or to "
        "collide with; give the object its thickness"
    )
    problems = validate_manifest(path, CONFIG)
    assert [(p.row, p.sample_id, p.column, p.cause) for p in problems] == [
        (3 + k, f"s_{Path(n).stem}", "object_mesh", f"{causes[n]}: {data / n}") for k, n in enumerate(flats)
    ]
    proc = subprocess.run([FORCELABEL, "validate", str(path)], env=run_env(), capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 1 and "Traceback" not in proc.stderr
    assert f"LINE 4 (sample s_square) object_mesh: {causes['square.obj']}: {data / 'square.obj'}" in proc.stderr
    assert "(sample box)" not in proc.stderr and "(sample plate)" not in proc.stderr
    # the threshold is the config's: at 1 mm the 0.5 mm plate is refused too
    thick = CONFIG.updated({"decompose": {"object": {"min_thickness_m": 0.001}}})
    assert "plate" in {p.sample_id for p in validate_manifest(path, thick)}

    cache = tmp_path / "cache"
    for name in flats:
        out = tmp_path / f"{Path(name).stem}.npz"
        result = run_decompose_object(data / name, out, CONFIG, cache_dir=cache)
        assert result.failure == Failure("decompose_object", f"{causes[name]}: {data / name}")
        assert load_hulls(out) == result.failure  # the failure record its samples are failed with
    assert not cache.exists() or list(cache.glob("*.npz")) == []


@pytest.mark.slow
def test_a_run_fails_the_flat_object_and_the_zero_quaternion_rows_alone(tmp_path: Path):
    """The two-meshes dataset with a tilted closed-looking sheet as an object and a row
    of an all-zero quaternion, run for real (default shard jobs): each is its
    sample's failed row (stage and reason, in validate's words), the six others are
    labelled, nothing is half-written, and a second run has nothing to do."""
    from projects import (
        MANIFEST,
        MANIFEST_NAME,
        SAMPLE_IDS,
        TEST_DATA,
        make_project,
        read_table,
        shard_jobs_file,
        stray_files,
    )

    data = tmp_path / "data"
    shutil.copytree(TEST_DATA, data)
    sheet = data / "objects" / "sheet.ply"
    trimesh.Trimesh(SQUARE @ tilt().T, TWO_SIDES, process=False).export(sheet)
    box = MANIFEST[SAMPLE_IDS.index("box_power")]
    extra_rows = [
        {**box, "sample_id": "flat_sheet", "object_id": "sheet", "object_mesh": "objects/sheet.ply"},
        {**box, "sample_id": "zero_quat", "obj_qw": "0.0"},
    ]
    header = list(MANIFEST[0])
    lines = ["\t".join(header)] + ["\t".join(r[c] for c in header) for r in [*MANIFEST, *extra_rows]]
    (data / MANIFEST_NAME).write_text("\n".join(lines) + "\n")
    project = make_project(tmp_path / "project", data=data)
    extra = shard_jobs_file(tmp_path)

    summary = str(project.results / "summary.md")  # the labels (the metrics and report are others')
    proc = project.snakemake("-j2", summary, configfiles=(extra,))
    assert proc.returncode == 0, proc.stdout[-6000:]
    assert "1 manifest row(s) cannot be labelled and will be failed rows" in proc.stdout
    rows = {r["sample_id"]: r for r in read_table(project.results, "samples").to_pylist()}
    assert sorted(rows) == sorted([*SAMPLE_IDS, "flat_sheet", "zero_quat"])
    cause = flat_problem(read_mesh(sheet, merge=True)[0], MIN_THICKNESS)
    expected = {
        "flat_sheet": ("decompose_object", f"{cause}: {sheet}"),
        "zero_quat": ("manifest", f"manifest row {len(MANIFEST) + 2}, obj_qw: {UNIT_QUATERNION_CAUSE}"),
    }
    for sample_id, (stage, reason) in expected.items():
        r = rows[sample_id]
        assert (r["status"], r["failed_stage"], r["failed_reason"]) == ("failed", stage, reason), r
        assert r["n_contacts"] == 0 and r["dampratio"] is None and r["object_position"] is None
    assert {s for s, r in rows.items() if r["status"] == "labelled"} == set(SAMPLE_IDS)
    # no CoACD on the sheet: its failure is decided before, and not cached
    assert "CoACD run for object key" in project.logs("decompose_object")
    assert "CoACD run for object key" not in "".join(
        line for line in project.logs("decompose_object").splitlines() if "sheet.ply" in line)
    assert stray_files(project.results) == []
    # validate says the same of both rows
    val = subprocess.run([FORCELABEL, "validate", str(data / MANIFEST_NAME), "--config", str(project.config)],
                         env=run_env(), capture_output=True, text=True, timeout=120)
    assert val.returncode == 1 and "Traceback" not in val.stderr
    assert f"(sample flat_sheet) object_mesh: {cause}: {sheet}" in val.stderr
    assert f"(sample zero_quat) obj_qw: {UNIT_QUATERNION_CAUSE}" in val.stderr
    # a second run resumes: nothing to do
    again = project.snakemake("-n", summary, configfiles=(extra,))
    assert again.returncode == 0 and "Nothing to be done" in again.stdout, again.stdout[-3000:]


# ------------------------------------------------------------- 3. a model.pt holding code


class Payload:
    """A pickled object whose unpickling runs a command (what weights_only refuses)."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


class Stowaway:
    """A plain class instance in a checkpoint: not a weight either."""


def _fake_checkpoint(extra) -> dict:
    from forcelabel.learning.train import MODEL_FORMAT

    return {"format": MODEL_FORMAT, "state_dict": {"w": torch.zeros(2)}, "spec": {}, "extra": extra}


def test_a_model_file_holding_a_pickled_object_is_refused_and_runs_nothing(data: Path, tmp_path: Path):
    """`forcelabel predict` on a model.pt carrying an os.system reduce: one line naming
    the file and the cause, exit 2, the command not run, nothing written; a class
    instance is refused the same way in process (load_model), naming the class."""
    from forcelabel.learning.predict import load_model
    from forcelabel.learning.train import MODEL_FILE, ModelFileError

    marker = tmp_path / "pwned"
    model = tmp_path / "model"
    model.mkdir()
    torch.save(_fake_checkpoint(Payload(marker)), model / MODEL_FILE)
    out = tmp_path / "maps"
    proc = subprocess.run([FORCELABEL, "predict", "--model", str(model), "--object", str(data / "box.obj"),
                           "--out", str(out)], env=run_env(), capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.strip().splitlines() == [
        f"forcelabel predict: {model / MODEL_FILE}: refused: it holds a pickled Python object (posix.system), "
        "which could run code as it loads; forcelabel loads a model file as weights only (tensors, dicts, lists, "
        "numbers, strings)"
    ]
    assert not marker.exists() and not out.exists()

    torch.save(_fake_checkpoint(Stowaway()), model / MODEL_FILE)
    with pytest.raises(ModelFileError) as err:
        load_model(model, "cpu")
    assert err.value.path == str(model / MODEL_FILE)
    assert err.value.cause.startswith(f"refused: it holds a pickled Python object ({__name__}.Stowaway)")
    # weights only, but not a forcelabel model: said so, not a KeyError
    torch.save({"w": torch.zeros(2)}, model / MODEL_FILE)
    with pytest.raises(ModelFileError, match="not a forcelabel model file \\(format None"):
        load_model(model, "cpu")


@pytest.mark.slow
def test_a_trained_model_and_its_training_state_load_weights_only(tmp_path: Path, caplog):
    """A small real training: its interrupted state and its model.pt load with
    weights_only=True, the resumed run ends as an uninterrupted one, the model
    predicts; a training state holding an os.system reduce is ignored (the training
    starts afresh) and runs nothing."""
    import logging

    from test_train import OBJECTS, _row, tiny_settings

    from forcelabel.learning.points import to_table, write_points_table
    from forcelabel.learning.predict import load_model, run_predict
    from forcelabel.learning.train import MODEL_FILE, load_weights, train

    torch.set_num_threads(1)
    cfg = tiny_settings(default_settings(), epochs=2)
    rng = np.random.default_rng(0)
    points = tmp_path / "points"
    points.mkdir()
    write_points_table(points / "part-00000.parquet",
                       to_table([_row(k, o, cfg, rng) for o in OBJECTS for k in range(3)], cfg))

    state = tmp_path / "cut.state"
    assert train(points, tmp_path / "cut", cfg, state_path=state, device="cpu", stop_after=1) is None
    saved = torch.load(state, weights_only=True)  # raises if anything in it is not a plain value
    assert saved["epoch"] == 1 and isinstance(saved["rng"]["numpy"][1], list)
    resumed = train(points, tmp_path / "cut", cfg, state_path=state, device="cpu")
    full = train(points, tmp_path / "full", cfg, state_path=tmp_path / "full.state", device="cpu")
    strip = lambda ms: [{k: v for k, v in m.items() if k != "seconds"} for m in ms]  # noqa: E731
    assert strip(resumed) == strip(full)
    a = load_weights(tmp_path / "cut" / MODEL_FILE)["state_dict"]
    b = load_weights(tmp_path / "full" / MODEL_FILE)["state_dict"]
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    model, meta = load_model(tmp_path / "full", "cpu")
    assert meta["split"]["test_objects"] == ["mug"] and not model.training
    mesh = tmp_path / "ball.ply"
    trimesh.creation.icosphere(subdivisions=2, radius=0.04).export(mesh)
    files = run_predict(tmp_path / "full", mesh, tmp_path / "pred", draws=1, seed=0, device="cpu")
    assert (tmp_path / "pred" / "maps.parquet") in files

    marker = tmp_path / "pwned"
    evil = tmp_path / "evil.state"
    torch.save({"fingerprint": "x", "epoch": 1, "rng": Payload(marker)}, evil)
    with caplog.at_level(logging.WARNING, logger="forcelabel.learning.train"):
        again = train(points, tmp_path / "again", cfg, state_path=evil, device="cpu")
    assert not marker.exists()
    assert strip(again) == strip(full)
    assert any(f"ignoring the training state {evil}: refused: it holds a pickled Python object (posix.system)"
               in r.getMessage() for r in caplog.records), [r.getMessage() for r in caplog.records]


# ------------------------------------------------------------- 4. every target dry-runs


def fresh_copy(dest: Path) -> Path:
    """The repository as a fresh clone has it: its tracked files and those git does not
    ignore (this working tree's, committed or not), no results/, no .snakemake/."""
    listed = subprocess.run(["git", "ls-files", "-co", "--exclude-standard", "-z"], cwd=REPO, check=True,
                            capture_output=True).stdout.decode().split("\0")
    for name in filter(None, listed):
        src = REPO / name
        if src.is_symlink():
            (dest / name).parent.mkdir(parents=True, exist_ok=True)
            os.symlink(os.readlink(src), dest / name)
        elif src.is_file():
            (dest / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / name)
    assert not (dest / "results").exists() and not (dest / ".test" / "two-meshes" / "results").exists()
    return dest


TWO_MESHES = ".test/two-meshes/config.yaml"
#: target -> configfile -> rules (and job counts) its dry-run's plan must hold.
PLANS = {
    ("all", None): {"demo": 1, "prepare_manifest": 1, "summary": 1, "report": 1, "all": 1},
    ("train", None): {"demo": 1, "prepare_manifest": 1, "train_model": 1, "evaluate_model": 1, "train": 1},
    ("optimise", None): {"demo": 1, "prepare_manifest": 1, "grasp_metrics_summary": 1, "optimise_summary": 2,
                         "optimise_report": 1, "optimise": 1},
    ("all", TWO_MESHES): {"prepare_manifest": 1, "decompose_object": 2, "decompose_hand": 6, "scene": 6, "sweep": 6,
                          "label": 6, "shard": 2,
                          "grasp_metrics": 2, "summary": 1, "report": 1, "all": 1},
    ("train", TWO_MESHES): {"decompose_object": 2, "points": 2, "train_model": 1, "evaluate_model": 1, "train": 1},
    ("optimise", TWO_MESHES): {"decompose_object": 2, "train_model": 1, "grasp_metrics_summary": 1,
                               "optimise_summary": 2, "optimise_report": 1, "optimise": 1},
}


@pytest.mark.parametrize(("target", "configfile"), list(PLANS), ids=lambda v: str(v).replace("/", "_"))
def test_every_target_dry_runs_on_a_fresh_copy(tmp_path: Path, target: str, configfile: str | None):
    """`snakemake -n -j2 TARGET [--configfile .test/two-meshes/config.yaml]` in a fresh
    copy of the repository: exit 0, the expected rules in the plan, nothing written."""
    from projects import job_stats

    copy = fresh_copy(tmp_path / "clone")
    env = run_env()
    env["PYTHONPATH"] = os.pathsep.join([str(copy / "src"), env.get("PYTHONPATH", "")])
    args = [sys.executable, "-m", "snakemake", "-n", "-j2"] + ([] if target == "all" else [target])
    args += ["--configfile", configfile] if configfile else []
    proc = subprocess.run(args, cwd=copy, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stdout[-4000:]
    assert "Exception" not in proc.stdout and "Error" not in proc.stdout, proc.stdout[-4000:]
    plan = job_stats(proc.stdout)
    expected = PLANS[(target, configfile)]
    assert {rule: plan.get(rule) for rule in expected} == expected, plan
    assert not (copy / "results").exists() and not (copy / ".test" / "two-meshes" / "results").exists()
