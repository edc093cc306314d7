"""Training (docs/method.md 8): the data stream and split, resume after an interruption,
the model directory, inference and evaluation, on a small synthetic points dataset."""

from __future__ import annotations

import html
import json
import re

import numpy as np
import pyarrow.parquet as pq
import pytest
import torch

from forcelabel.config import default_settings
from forcelabel.learning.dataset import PointsDataset, scan, split_objects
from forcelabel.learning.points import to_table, write_points_table
from forcelabel.learning.train import Setup

torch.set_num_threads(1)

N = 128
OBJECTS = ("ball", "box", "can", "mug")


@pytest.fixture
def settings():
    """The default settings (docs/method.md's values)."""
    return default_settings()


def tiny_settings(settings, epochs=3):
    return settings.updated({
        "points": {"n_points": N},
        "train": dict(
            epochs=epochs,
            batch_size=4,
            test_objects=["mug"],
            model={"hidden": 8, "latent": 4, "neurons": 16, "sa_points": [32, 8],
                   "sa_radius_m": [0.03, 0.06], "sa_neighbours": [8, 8]},
            eval_draws=2,
        ),
    })


def _row(k, object_id, settings, rng):
    dirs = rng.normal(size=(N, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    radius = 0.03 + 0.01 * OBJECTS.index(object_id)
    side = 1.0 if k % 2 else -1.0
    contact = np.clip((side * dirs[:, 0] - 0.6) / 0.3, 0, 1)
    part = np.where(dirs[:, 2] > 0, 15, 3) * (contact > 0.5)
    force = np.where(contact > 0.5, 0.05 + 0.3 * np.abs(dirs[:, 2]), 0.0)
    angle = 0.3 * k
    rot = np.array([[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0], [0, 0, 1.0]])
    return {
        "sample_id": f"{object_id}_{k:03d}", "object_id": object_id, "object_key": object_id, "side": "right",
        "mirrored": False, "weight": 1.0 if k % 3 else 0.1, "stable": bool(k % 3), "n_labels": 3,
        "n_empty_sets": 0, "total_normal_force": float(force.sum()),
        "rotation": rot.reshape(9).tolist(), "translation": [0.0, 0.0, 0.1], "com": [0.0, 0.0, radius],
        "gravity_object": (rot.T @ np.array([0, 0, -9.81])).tolist(),
        "points": (radius * dirs + [0, 0, radius]).astype(np.float32), "normals": dirs.astype(np.float32),
        "hand_distance": (1 - contact).astype(np.float32) * 0.01, "contact": contact.astype(np.float32),
        "part": part.astype(np.int8), "force": force,
        "affinity": np.where(contact > 0.5, 0, -1).astype(np.int16),
    }


@pytest.fixture
def dataset(tmp_path, settings):
    """Two shards of 4 objects x 3 samples."""
    cfg = tiny_settings(settings)
    rng = np.random.default_rng(0)
    rows = [_row(k, o, cfg, rng) for o in OBJECTS for k in range(3)]
    folder = tmp_path / "points"
    folder.mkdir()
    paths = []
    for s, chunk in enumerate((rows[:7], rows[7:])):
        path = folder / f"part-{s:05d}.parquet"
        write_points_table(path, to_table(chunk, cfg.points))
        paths.append(path)
    return folder, paths, cfg


def test_cosine_learning_rate_falls_from_the_rate_to_its_final_fraction():
    from forcelabel.learning.train import learning_rate

    rates = [learning_rate(k, 101, 0.01, "cosine", 0.01) for k in range(101)]
    assert rates[0] == pytest.approx(0.01) and rates[-1] == pytest.approx(1e-4)
    assert rates[50] == pytest.approx(0.5 * (0.01 + 1e-4))  # half way: the mean of the ends
    assert all(a >= b for a, b in zip(rates, rates[1:]))
    assert {learning_rate(k, 101, 0.01, "constant", 0.01) for k in (0, 50, 100)} == {0.01}


def test_split_by_object_never_leaks():
    ids = [f"o{k % 7}" for k in range(50)]
    train, test = split_objects(ids, 0.3, seed=4)
    assert set(train).isdisjoint(test) and set(train) | set(test) == set(ids)
    assert len(test) == 2
    assert split_objects(ids, 0.3, seed=4) == (train, test)
    assert split_objects(["a", "b"], 0.0, 0)[1] == ["a"] or split_objects(["a", "b"], 0.0, 0)[1] == ["b"]
    assert split_objects(ids, 0.3, 0, test_objects=["o1"])[1] == ["o1"]
    with pytest.raises(ValueError):
        split_objects(ids, 0.3, 0, test_objects=["nope"])


def test_validation_objects_come_from_the_training_objects_alone():
    """validation_split: round(fraction * n) of the training objects, at least one when
    asked for and at least two left to train on, the same for the same seed, none at 0."""
    from forcelabel.learning.dataset import validation_split

    ids = [f"o{k}" for k in range(10)]
    train, val = validation_split(ids, 0.2, seed=3)
    assert len(val) == 2 and set(train).isdisjoint(val) and sorted(train + val) == ids
    assert validation_split(ids, 0.2, seed=3) == (train, val)
    assert validation_split(ids, 0.0, seed=3) == (ids, [])
    assert len(validation_split(ids[:3], 0.01, seed=0)[1]) == 1  # at least one ...
    assert len(validation_split(ids[:3], 0.5, seed=0)[0]) == 2  # ... and two left to train on
    assert validation_split(ids[:2], 0.5, seed=0) == (ids[:2], [])


def test_early_stopping_keeps_the_best_validation_epoch(dataset, tmp_path):
    """With validation objects and a patience, the run stops once the validation loss
    has not improved for that many epochs, and model.pt holds the weights of the epoch
    with the least validation loss: they give that epoch's validation loss again."""
    from forcelabel.learning.predict import load_model
    from forcelabel.learning.train import split_losses, train

    folder, _, cfg = dataset
    cfg = cfg.updated({"train": {"epochs": 8, "learning_rate": 0.05, "validation_fraction": 0.3,
                                 "early_stopping_patience": 2}})
    records = train(folder, tmp_path / "m", cfg, state_path=tmp_path / "s.state", device="cpu")
    used = json.loads((tmp_path / "m" / "config.json").read_text())
    assert used["split"]["validation_objects"] and used["split"]["test_objects"] == ["mug"]
    assert set(used["split"]["validation_objects"]).isdisjoint(used["split"]["train_objects"])
    val = [r["val_loss"] for r in records]
    best = int(np.argmin(val)) + 1
    assert used["best_epoch"] == best and used["epochs_run"] == len(records)
    assert len(records) == 8 or len(records) - best == 2
    setup = Setup(folder, cfg, device="cpu")
    model, _ = load_model(tmp_path / "m", "cpu")
    again = split_losses(setup, model, setup.validation_ds, records[best - 1]["train_w_kl"])["loss"]
    assert again == pytest.approx(val[best - 1], rel=1e-5)
    with pytest.raises(ValueError, match="validation_fraction"):
        Setup(folder, cfg.updated({"train": {"validation_fraction": 0.0}}), device="cpu")

    # a run that stops early (improvements under min_delta do not count), interrupted
    # after its best epoch and resumed: the same stop, the same best weights
    strict = cfg.updated({"train": {"early_stopping_min_delta": 0.5}})
    whole = train(folder, tmp_path / "w", strict, state_path=tmp_path / "w.state", device="cpu")
    best = json.loads((tmp_path / "w" / "config.json").read_text())["best_epoch"]
    assert len(whole) == best + 2 < 8
    cut = tmp_path / "cut.state"
    assert train(folder, tmp_path / "c", strict, state_path=cut, device="cpu", stop_after=best + 1) is None
    resumed = train(folder, tmp_path / "c", strict, state_path=cut, device="cpu")
    assert _same(whole, resumed)
    assert json.loads((tmp_path / "c" / "config.json").read_text())["best_epoch"] == best
    a = torch.load(tmp_path / "w" / "model.pt", weights_only=False)["state_dict"]
    b = torch.load(tmp_path / "c" / "model.pt", weights_only=False)["state_dict"]
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_flagged_samples_are_left_out_of_training_when_the_setting_says(tmp_path, settings):
    """The samples table's `flagged` travels through the points shards; with
    train.drop_flagged (the default) those samples neither train nor evaluate, and the
    split of objects is the same either way."""
    cfg = tiny_settings(settings)
    rng = np.random.default_rng(0)
    rows = [_row(k, o, cfg, rng) for o in OBJECTS for k in range(3)]
    flagged = {rows[1]["sample_id"], rows[7]["sample_id"]}  # a training and a held-out sample
    for r in rows:
        r["flagged"] = r["sample_id"] in flagged
    path = tmp_path / "points" / "part-00000.parquet"
    path.parent.mkdir()
    write_points_table(path, to_table(rows, cfg.points))
    assert {e.sample_id for e in scan(path) if e.flagged} == flagged
    assert cfg.train.drop_flagged is True
    dropped = Setup(path, cfg)
    kept_cfg = cfg.updated({"train": {"drop_flagged": False}})
    kept = Setup(path, kept_cfg)
    assert (dropped.train_objects, dropped.test_objects) == (kept.train_objects, kept.test_objects)
    used = {e.sample_id for e in dropped.train_entries + dropped.test_entries}
    assert used == {r["sample_id"] for r in rows} - flagged
    assert {e.sample_id for e in kept.train_entries + kept.test_entries} == {r["sample_id"] for r in rows}
    assert dropped.n_flagged == kept.n_flagged == 2


def test_dataset_streams_rotates_and_is_reproducible(dataset):
    folder, paths, cfg = dataset
    entries = scan(folder)
    assert len(entries) == 12 and {e.row_group for e in entries} == set(range(7))
    ds = PointsDataset(entries, "vertical", 180.0, seed=0)
    ds.set_epoch(3)
    a = ds[4]
    again = PointsDataset(entries, "vertical", 180.0, seed=0)
    again.set_epoch(3)
    assert torch.equal(again[4]["xyz"], a["xyz"])  # the angle is from (seed, epoch, item)
    ds.set_epoch(4)
    b = ds[4]
    assert not torch.allclose(a["xyz"], b["xyz"])
    # a rotation about the vertical: gravity stays down, heights and the centre stay
    for item in (a, b):
        assert torch.allclose(item["gravity"], torch.tensor([0, 0, -9.81]), atol=1e-5)
        assert torch.allclose(item["normals"].norm(dim=-1), torch.ones(N), atol=1e-5)
    assert torch.allclose(a["xyz"][:, 2], b["xyz"][:, 2], atol=1e-6)
    plain = PointsDataset(entries)[4]
    assert torch.allclose(plain["xyz"][:, 2], a["xyz"][:, 2], atol=1e-6)
    assert plain["weight"].item() == pytest.approx(entries[4].weight)
    # the stored row, read alone: the maps as written
    row = pq.read_table(paths[0]).slice(4, 1).to_pylist()[0]
    assert np.allclose(plain["force"].numpy(), row["force"], atol=1e-6)


def test_tilt_turns_the_whole_scene_gravity_with_it(dataset):
    """rotation "tilt": each item is the vertical turn then a tilt of at most tilt_deg,
    the points, normals and gravity turned together, so the height of every point
    along gravity (p . g) is the stored one; tilt_deg 0 is the vertical turn itself."""
    folder, _, _ = dataset
    entries = scan(folder)
    vertical = PointsDataset(entries, "vertical", 180.0, seed=0)
    tilted = PointsDataset(entries, "tilt", 180.0, seed=0, tilt_deg=30.0)
    flat = PointsDataset(entries, "tilt", 180.0, seed=0, tilt_deg=0.0)
    angles = []
    for k in range(len(entries)):
        v, t = vertical[k], tilted[k]
        g = t["gravity"].double()
        assert torch.allclose(g.norm(), torch.tensor(9.81, dtype=torch.float64), atol=1e-5)
        angles.append(float(torch.rad2deg(torch.arccos(-g[2] / g.norm()))))
        # heights along gravity, and the distances between points, are the scene's own
        assert torch.allclose(t["xyz"].double() @ g, v["xyz"].double() @ v["gravity"].double(), atol=1e-5)
        assert torch.allclose((t["xyz"] * t["normals"]).sum(-1), (v["xyz"] * v["normals"]).sum(-1), atol=1e-5)
        assert all(torch.equal(flat[k][key], v[key]) for key in v)
    assert 0 < min(angles) and max(angles) <= 30.0 + 1e-4 and max(angles) > 10.0
    with pytest.raises(ValueError, match="is not one of none, vertical, tilt"):
        PointsDataset(entries, "any")


def test_the_labels_references_on_known_maps():
    """contact_references on one object's three grasps whose maps are known: the
    median, a draw and the nearest, each grasp's values carried to the others' points
    by nearest point (here the same points, shuffled)."""
    from forcelabel.learning.references import contact_references, reference_pool

    rng = np.random.default_rng(1)
    points = rng.normal(size=(4, 3))
    maps = [np.array([1.0, 0.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0, 0.0]), np.array([1.0, 0.5, 0.0, 0.0])]
    order = [np.arange(4), np.array([2, 0, 3, 1]), np.array([3, 2, 1, 0])]
    refs = contact_references(lambda k: (points[order[k]], maps[k][order[k]]), 3, 32)
    # grasp 0 against 1 and 2: errors 2/4 and 0.5/4; median of (0, 1), (1, .5) per point -> (.5, .75, 0, 0)
    assert refs["draw"][0] == pytest.approx((0.5 + 0.125) / 2)
    assert refs["nearest"][0] == pytest.approx(0.125)
    assert refs["median"][0] == pytest.approx((0.5 + 0.75) / 4)
    # grasp 1 against 0 and 2: errors 0.5 and 1.5/4; median (1, .25, 0, 0) -> (1 + .75) / 4
    assert refs["median"][1] == pytest.approx(1.75 / 4) and refs["nearest"][1] == pytest.approx(0.375)
    alone = contact_references(lambda k: (points, maps[0]), 1, 32)
    assert np.isnan(alone["median"][0])
    assert reference_pool(3, 32).tolist() == [0, 1, 2] and reference_pool(100, 5).tolist() == [0, 25, 50, 74, 99]


def _same(m1, m2):
    strip = [{k: v for k, v in r.items() if k != "seconds"} for r in m1]
    return strip == [{k: v for k, v in r.items() if k != "seconds"} for r in m2]


def test_resume_after_interruption_equals_an_uninterrupted_run(dataset, tmp_path):
    from forcelabel.learning.train import MODEL_FILE, OUTPUTS, train

    folder, _, cfg = dataset
    full = train(folder, tmp_path / "full", cfg, state_path=tmp_path / "full.state", device="cpu")
    assert len(full) == 3
    for name in OUTPUTS:
        assert (tmp_path / "full" / name).stat().st_size > 0
    assert not (tmp_path / "full.state").exists()

    state = tmp_path / "cut.state"
    assert train(folder, tmp_path / "cut", cfg, state_path=state, device="cpu", stop_after=1) is None
    assert state.exists() and not (tmp_path / "cut" / MODEL_FILE).exists()
    # a snapshot of the state as it is: the first epoch's model, the state left for the run to go on
    snap = train(folder, tmp_path / "snap", cfg, state_path=state, device="cpu", snapshot=True)
    assert [r["epoch"] for r in snap] == [1] and state.exists()
    assert all((tmp_path / "snap" / name).stat().st_size > 0 for name in OUTPUTS)
    with pytest.raises(ValueError, match="no training state of this run"):
        train(folder, tmp_path / "none", cfg, state_path=tmp_path / "none.state", device="cpu", snapshot=True)
    resumed = train(folder, tmp_path / "cut", cfg, state_path=state, device="cpu")
    assert _same(full, resumed)
    a = torch.load(tmp_path / "full" / MODEL_FILE, weights_only=False)["state_dict"]
    b = torch.load(tmp_path / "cut" / MODEL_FILE, weights_only=False)["state_dict"]
    assert all(torch.equal(a[k], b[k]) for k in a)

    # a state of other settings is not resumed from
    other = cfg.updated({"train": {"learning_rate": 0.001}})
    assert train(folder, tmp_path / "o", other, state_path=tmp_path / "o.state", device="cpu", stop_after=1) is None
    moved = tmp_path / "o.state"
    metrics = train(folder, tmp_path / "o2", cfg, state_path=moved, device="cpu")
    assert _same(full, metrics)

    used = json.loads((tmp_path / "full" / "config.json").read_text())
    assert used["train"]["epochs"] == 3 and used["split"]["test_objects"] == ["mug"]
    # the force classes: fitted to the training split's forces, stored with the model
    from forcelabel.learning.dataset import force_values
    from forcelabel.learning.points import fit_force_edges

    train_entries = [e for e in scan(folder) if e.object_id != "mug"]
    fitted = fit_force_edges(force_values(train_entries), cfg.train.force_classes, 3.0)
    np.testing.assert_array_equal(used["force_bin_edges"], fitted)
    ckpt = torch.load(tmp_path / "full" / MODEL_FILE, weights_only=False)
    np.testing.assert_array_equal(ckpt["force_bin_edges"], fitted)
    assert len(ckpt["class_values"]) == cfg.train.force_classes
    mug = [e for e in scan(folder) if e.object_id == "mug"]
    assert not np.array_equal(fit_force_edges(force_values(mug), 16), fitted)  # the held-out forces are not used
    assert all(not s.startswith("mug") for s in used["split"]["train_samples"])
    records = json.loads((tmp_path / "full" / "metrics.json").read_text())
    assert [r["epoch"] for r in records] == [1, 2, 3]
    assert {"train_loss", "train_stability", "test_loss", "test_force", "train_w_kl", "seconds"} <= set(records[0])


def test_predict_and_evaluate(dataset, tmp_path):
    import trimesh

    from forcelabel.learning.evaluate import run_evaluate
    from forcelabel.learning.predict import run_predict
    from forcelabel.learning.train import train

    folder, _, cfg = dataset
    cfg = cfg.updated({"train": {"epochs": 1}})
    train(folder, tmp_path / "model", cfg, device="cpu")
    mesh = tmp_path / "mug.ply"
    trimesh.creation.icosphere(subdivisions=2, radius=0.04).export(str(mesh))
    files = run_predict(tmp_path / "model", mesh, tmp_path / "pred", draws=2, seed=1)
    assert len(files) == 1 + 2 * 3
    maps = pq.read_table(tmp_path / "pred" / "maps.parquet")
    assert maps.num_rows == 2 and len(maps.column("contact")[0]) == N
    cloud = trimesh.load(str(tmp_path / "pred" / "draw-01-force.ply"))
    assert len(cloud.vertices) == N and cloud.colors.shape == (N, 4)
    again = run_predict(tmp_path / "model", mesh, tmp_path / "pred2", draws=2, seed=1)
    assert (tmp_path / "pred2" / "maps.parquet").read_bytes() == maps_bytes(tmp_path / "pred")
    assert len(again) == len(files)

    text = run_evaluate(tmp_path / "model", folder, tmp_path / "model" / "eval.json")
    result = json.loads((tmp_path / "model" / "eval.json").read_text())
    assert result["test_objects"] == ["mug"] and result["n_test_samples"] == 3
    for key in ("contact_mae_z0", "part_accuracy_z0", "force_mae_model_z0", "force_mae_average",
                "contact_mae_posterior", "part_accuracy_posterior"):
        assert result["metrics"][key] is not None
    assert result["metrics"]["kl_contact_nats"] >= 0 and result["metrics"]["kl_part_nats"] >= 0
    assert "the latents, from the true maps" in text and result["collapse_nats"] == 0.5
    # the held-out mug's 3 grasps against each other: what the labels allow
    for name in ("median", "draw", "nearest"):
        assert result["n_samples"][f"contact_mae_object_{name}"] == 3
    m = result["metrics"]
    assert m["contact_mae_object_nearest"] <= m["contact_mae_object_draw"]
    assert "what the held-out labels allow" in text and "tilted" not in result
    # judged again turned whole and tilted: the same main results, the tilted ones beside them
    text = run_evaluate(tmp_path / "model", folder, tmp_path / "tilted.json",
                        settings=cfg.updated({"evaluate": {"tilt_deg": 30.0}}))
    again = json.loads((tmp_path / "tilted.json").read_text())
    assert again["metrics"] == result["metrics"]
    tilted = again["tilted"]
    assert tilted["tilt_deg"] == 30.0 and tilted["n_samples"]["contact_mae_z0"] == 3
    assert tilted["metrics"]["contact_mae_zero_map"] == pytest.approx(m["contact_mae_zero_map"])
    assert tilted["metrics"]["contact_mae_z0"] != m["contact_mae_z0"]
    assert "tilted up to 30 degrees" in text and len(tilted["verdicts"]) == len(result["verdicts"])
    assert "average predictor" in text
    # the average predictor: each part's mean training force at its contact points
    forces = np.array(result["average_predictor_part_forces_n"])
    assert forces.shape == (16,) and np.all(forces > 0)
    # its part forces: a part's mean sum over its contact points, so at least the mean
    # of one of its points' forces
    totals = np.array(result["average_predictor_part_totals_n"])
    assert totals.shape == (16,) and np.all(totals >= forces - 1e-12)
    assert result["metrics"]["part_force_mae_model_z0"] is not None
    assert "part-force error" in text
    # the trivial answers, from the labels themselves: the all-zero map's error is the
    # mean true C, no force's the mean true F at the contact points; the majority
    # part is the training contact points' most common
    c_th = result["contact_threshold"]
    held = PointsDataset([e for e in scan(folder) if e.object_id == "mug"])
    trained = PointsDataset([e for e in scan(folder) if e.object_id != "mug"])
    reads = [held.read(k) for k in range(len(held))]
    m = result["metrics"]
    assert m["contact_mae_zero_map"] == pytest.approx(np.mean([s["contact"].mean() for s in reads]))
    with_contact = [s for s in reads if (s["contact"] > c_th).any()]
    assert m["force_mae_zero"] == pytest.approx(np.mean([s["force"][s["contact"] > c_th].mean() for s in with_contact]))
    train_parts = np.concatenate([s["part"][s["contact"] > c_th] for s in map(trained.read, range(len(trained)))])
    majority = int(np.bincount(train_parts, minlength=16).argmax())
    assert result["average_predictor_majority_part"] == majority
    assert m["part_accuracy_majority"] == pytest.approx(
        np.mean([(s["part"][s["contact"] > c_th] == majority).mean() for s in with_contact]))
    assert result["n_samples"]["contact_mae_z0"] == 3 and result["n_samples"]["part_accuracy_z0"] == len(with_contact)
    assert len(result["verdicts"]) == 5 and "against the trivial answers:" in text
    assert [t["name"] for t in result["targets"]] == ["contact map error", "part accuracy on contact points",
                                                     "part-force error"]
    assert "against the targets of a model that learns" in text
    # the model's report: the verdicts in words, the curves, and Fig. 7 of the held-out
    # samples with the most contact points, their labelled forces as the labels give them
    from forcelabel.learning.evaluate import force_map_examples
    from forcelabel.report.training import run_model_report

    page = run_model_report(tmp_path / "model", folder, tmp_path / "report").read_text()
    assert all(html.escape(v, quote=True) in page for v in result["verdicts"])
    assert all(html.escape(t["line"], quote=True) in page for t in result["targets"])
    assert "What the latents carry" in page
    assert "What the labels allow" in page and f"{result['metrics']['contact_mae_object_median']:.4g}" in page
    assert (tmp_path / "report" / "curves.png").read_bytes()[:4] == b"\x89PNG"
    assert (tmp_path / "report" / "force_maps.png").read_bytes()[:4] == b"\x89PNG"
    examples = force_map_examples(tmp_path / "model", folder, n=2)
    most = sorted((-(s["contact"] > c_th).sum(), held.entries[k].sample_id) for k, s in enumerate(reads))
    assert [e["sample_id"] for e in examples] == [sid for _, sid in most[:2]]
    for e in examples:
        s = reads[[x.sample_id for x in held.entries].index(e["sample_id"])]
        np.testing.assert_allclose(e["true"], s["force"])
        mask = s["contact"] > c_th
        np.testing.assert_allclose(e["average"], np.where(mask, forces[s["part"]], 0.0))
        assert np.all(e["model"][~mask] == 0.0)


def test_a_result_that_does_not_beat_its_trivial_answer_says_so():
    """judge: a contact map worse than the all-zero map, a part accuracy below the
    majority part's, forces better than both of theirs: said in words, each with its count."""
    from forcelabel.learning.evaluate import judge

    metrics = {"contact_mae_z0": 0.42, "contact_mae_zero_map": 0.12, "contact_mae_mean_map": 0.2,
               "part_accuracy_z0": 0.10, "part_accuracy_majority": 0.21,
               "part_force_mae_model_z0": 1.0, "part_force_mae_average": 1.4, "part_force_mae_zero": 1.3}
    lines = judge(metrics, {"contact_mae_z0": 8, "part_accuracy_z0": 7, "part_force_mae_model_z0": 7})
    assert lines[0] == ("contact map error: the model's 0.42 does NOT beat the all-zero map (0.12) or the "
                        "training mean map (0.2) (over 8 held-out samples)")
    assert lines[1].startswith("part accuracy on contact points: the model's 0.1 does NOT beat the majority part")
    assert lines[2] == ("part-force error: the model's 1 beats the average predictor (1.4) and no force (1.3) "
                        "(over 7 held-out samples)")
    assert lines[3] == "per-point force error: not measured (no held-out sample with contact points)"


def test_the_targets_arithmetic_on_known_cases():
    """targets: each margin beyond its trivial answer, met or not, at and off its bound:
    a contact error half the all-zero map's is 50 % below it (target 30 %: met), a
    quarter below is not; a part accuracy exactly 25 points above the majority's meets
    a 25-point target; a part-force error 25 % below the average predictor's but above
    no force's does not meet its target."""
    from forcelabel.learning.evaluate import targets

    wanted = default_settings().evaluate.targets
    assert (wanted.contact_error_below_zero_map, wanted.part_accuracy_above_majority,
            wanted.part_force_error_below_average) == (0.3, 0.25, 0.15)
    metrics = {"contact_mae_z0": 0.25, "contact_mae_zero_map": 0.5,
               "part_accuracy_z0": 0.5, "part_accuracy_majority": 0.25,
               "part_force_mae_model_z0": 0.75, "part_force_mae_average": 1.0, "part_force_mae_zero": 0.5}
    contact, part, force = targets(metrics, wanted)
    assert (contact["measured"], contact["met"]) == (0.5, True)
    assert contact["line"] == ("contact map error: 0.25, 50.0 % below the all-zero map's 0.5: meets its target "
                               "(30 % below the all-zero map's)")
    assert (part["measured"], part["met"]) == (0.25, True)
    assert (force["measured"], force["met"]) == (0.25, False)
    assert "NOT below no force's 0.5 N: does NOT meet its target" in force["line"]
    contact, _, force = targets({**metrics, "contact_mae_z0": 0.375, "part_force_mae_zero": 1.5}, wanted)
    assert (contact["measured"], contact["met"]) == (0.25, False)
    assert force["met"] is True
    # worse than the trivial answer: said as above it, not as a negative share below
    contact, part, _ = targets({**metrics, "contact_mae_z0": 0.625, "part_accuracy_z0": 0.125}, wanted)
    assert "0.625, 25.0 % above the all-zero map's 0.5: does NOT meet" in contact["line"]
    assert "12.5 %, 12.5 points below the majority part's 25.0 %" in part["line"]
    # nothing measured: said so, neither met nor missed
    assert [t["met"] for t in targets({}, wanted)] == [None, None, None]
    # a target no map that ignores the grasp can reach: the labels' own median map says so
    contact = targets({**metrics, "contact_mae_z0": 0.45, "contact_mae_object_median": 0.4}, wanted)[0]
    assert contact["reference"] == pytest.approx(0.2) and contact["met"] is False
    assert contact["line"].endswith("(out of reach of any map that ignores the grasp: the median map of the "
                                    "object's own other grasps is 20.0 % below it): does NOT meet its target "
                                    "(30 % below the all-zero map's)")
    reachable = targets({**metrics, "contact_mae_object_median": 0.3}, wanted)[0]
    assert reachable["reference"] == pytest.approx(0.4) and "out of reach" not in reachable["line"]


def test_a_model_answering_the_majority_part_scores_exactly_the_majority_rate():
    """The evaluation's own tally (_add_sample) of a held-out sample whose predicted
    part is the training majority part at every point: its part accuracy is the
    majority part's, so its margin is 0 and the target is missed; a model that answers
    the true parts scores 1."""
    from types import SimpleNamespace

    from forcelabel.learning.evaluate import AveragePredictor, _add_sample, _Tally, targets

    contact = torch.tensor([[0.9, 0.8, 0.7, 0.1, 0.0, 0.0, 0.6, 0.0]])
    part = torch.tensor([[0, 3, 3, 5, 1, 1, 0, 2]])
    force = torch.tensor([[1.0, 2.0, 0.5, 0.0, 0.0, 0.0, 1.5, 0.0]])
    truth = {"contact": contact, "part": part, "force": force, "force_class": torch.zeros_like(part)}
    average = AveragePredictor(np.ones(16), np.ones(16), np.ones(16), mean_contact=0.3, majority_part=3,
                               majority_force_class=0)
    entry = SimpleNamespace(stable=True, weight=1.0)

    def tally_of(answer):
        drawn_one = {**truth, "part": answer}
        posterior = {**drawn_one, "kl_contact": torch.tensor([0.25]), "kl_part": torch.tensor([3.0])}
        drawn = {"prior0": drawn_one, "priors": [drawn_one], "part0": drawn_one, "parts": [drawn_one],
                 "force0": drawn_one, "forces": [drawn_one], "posterior": posterior}
        tally = _Tally()
        _add_sample(tally, truth, 0, drawn, entry, 0.5, average)
        return tally.means()

    majority = tally_of(torch.full_like(part, 3))
    # contact points 0, 1, 2, 6: parts 0, 3, 3, 0; the majority part 3 is right on half
    assert majority["part_accuracy_z0"] == majority["part_accuracy_majority"] == 0.5
    # the maps decoded from the latents of the true maps, as the prior's here: the same
    # scores, the latents' KL as given, and the mean C predicted and labelled
    assert majority["part_accuracy_posterior"] == 0.5 and majority["contact_mae_posterior"] == 0.0
    assert (majority["kl_contact_nats"], majority["kl_part_nats"]) == (0.25, 3.0)
    assert majority["contact_mean_model_z0"] == majority["contact_mean_labelled"] == pytest.approx(3.1 / 8)
    from forcelabel.learning.evaluate import collapsed

    assert collapsed(majority, 0.5) == [
        "the contact latent has collapsed (0.25 nats, under 0.5): the model's contact map is one map a shape, "
        "whatever the grasp (posterior collapse)"]
    assert collapsed(majority, 0.1) == []
    _, part_target, _ = targets(majority, default_settings().evaluate.targets)
    assert (part_target["measured"], part_target["met"]) == (0.0, False)
    assert tally_of(part)["part_accuracy_z0"] == 1.0


def maps_bytes(folder):
    return (folder / "maps.parquet").read_bytes()


def test_the_progress_bar_advances_over_batches_on_one_short_line(dataset, tmp_path, capsys, caplog):
    """One bar over the run, a step a batch (3 epochs x 3 batches of 4 of the 9
    training samples), never wider than 100 characters; an epoch's log line is short."""
    import logging

    from forcelabel.learning.train import train

    folder, _, cfg = dataset
    with caplog.at_level(logging.INFO, logger="forcelabel.learning.train"):
        train(folder, tmp_path / "m", cfg, state_path=tmp_path / "s.state", device="cpu", progress=True)
    err = capsys.readouterr().err
    frames = [f for f in re.split(r"[\r\n]", err) if f.strip()]
    steps = [int(m[1]) for f in frames if (m := re.search(r"\| (\d+)/9 ", f))]
    assert steps[0] == 0 and steps[-1] == 9 and steps == sorted(steps)
    assert "epoch 3/3, loss " in frames[-1]
    assert max(len(f) for f in frames) <= 100
    epochs = [r.getMessage() for r in caplog.records if r.getMessage().startswith("epoch ")]
    assert [e.split(":")[0] for e in epochs] == ["epoch 1/3", "epoch 2/3", "epoch 3/3"]
    assert all(re.fullmatch(r"epoch \d/3: train loss \S+, test loss \S+, \d+\.\d s", e) for e in epochs), epochs
    # with validation objects, the loss early stopping watches is on the line too
    from forcelabel.learning.train import epoch_line

    record = {"epoch": 2, "train_loss": 1.0, "val_loss": 0.5, "test_loss": 0.75, "seconds": 3.0}
    assert epoch_line(record, 5) == "epoch 2/5: train loss 1, validation loss 0.5, test loss 0.75, 3.0 s"
