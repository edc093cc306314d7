"""The label report: figures written, valid and not blank; the page's numbers equal
those computed from the shards; an empty or all-failed shard folder says so.

The shards are made here from hand-made label arrays through the real
``forcelabel.labelling.shard.tables`` (no simulation); two samples get real scene folders
(``forcelabel.labelling.scene.write_scene`` from box hulls), the others none, so that the
gallery's mesh and mesh-less paths are both drawn.
"""

from __future__ import annotations

import io
import json
import math
from html.parser import HTMLParser
from pathlib import Path

import matplotlib
import numpy as np
import pandas as pd
import pytest
import trimesh
from PIL import Image

from forcelabel.config import Settings, load_settings
from forcelabel.failures import Failure
from forcelabel.hand.parts import PART_NAMES
from forcelabel.labelling.scene import write_scene
from forcelabel.labelling.shard import SampleRecord, tables
from forcelabel.report import FIGURES, ReportError, run_report
from forcelabel.report.data import bin_edges_cm, histogram_counts, pick_spread
from forcelabel.report.gallery import wrap_path
from forcelabel.tables import write_table
from helpers import label_arrays

IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])
OBJECT_POS = {"s_stable_a": np.array([0.0, 0.0, 0.10]), "s_fall_a": np.array([0.02, -0.01, 0.12])}
BOX = 0.06  # object edge, m


def _box(extents, centre=(0.0, 0.0, 0.0)):
    box = trimesh.creation.box(extents=extents)
    return np.asarray(box.vertices) + np.asarray(centre), np.asarray(box.faces)


def _label(displacement_m: float, points: np.ndarray, forces_n: np.ndarray, parts: list[int],
           position: np.ndarray, d_th: float = 0.05) -> dict:
    """Label arrays as forcelabel.labelling.label.label_arrays writes them (object not turned)."""
    n = len(parts)
    frames = np.repeat(np.eye(3)[None], n, axis=0)
    force_local = np.zeros((n, 3))
    force_local[:, 0] = np.linalg.norm(forces_n, axis=1) if n else []
    coarse = np.exp(np.linspace(-3.0, 3.0, 5))
    coarse_d = np.array([3.6, 2.0, np.inf, 0.5, displacement_m * 1.5])
    fine = np.linspace(coarse[3], coarse[4] * 1.2, 4)
    fine_d = np.array([0.4, displacement_m, displacement_m * 1.1, np.inf])
    at_top = displacement_m > 3.6  # s_fall_b: r at the top of the searched range
    return label_arrays(**{
        "dampratio": np.array(fine[-1] if at_top else fine[1]),
        "dampratio_at_edge": np.array(at_top),
        "displacement": np.array([0.0, 0.0, -displacement_m]),
        "displacement_norm": np.array(displacement_m),
        "label_frame": np.array(12),
        "label_time": np.array(0.012),
        "stable": np.array(displacement_m < d_th),
        "weight": np.array(min(1.0, 0.05 / displacement_m)),
        "coarse_dampratios": coarse,
        "coarse_displacements": coarse_d,
        "fine_dampratios": fine,
        "fine_displacements": fine_d,
        "point_world": points.reshape(n, 3),
        "point_object": points.reshape(n, 3) - position,  # identity pose, centre of mass at the origin
        "frame": frames,
        "force_local": force_local,
        "force_world": forces_n.reshape(n, 3),
        "part": np.asarray(parts, dtype=np.int64),
        "dist": np.full(n, -1e-4),
        "object_position": np.asarray(position, dtype=np.float64),
    })


def _contacts(position: np.ndarray, parts: list[int], magnitudes: list[float]):
    """Contact points on the box's faces at ``position``, forces pointing inwards."""
    rng = np.random.default_rng(len(parts))
    points, forces = [], []
    for k, (part, mag) in enumerate(zip(parts, magnitudes)):
        axis, sign = k % 3, (1.0 if k % 2 else -1.0)
        local = rng.uniform(-BOX / 3, BOX / 3, 3)
        local[axis] = sign * BOX / 2
        normal = np.zeros(3)
        normal[axis] = -sign
        points.append(position + local)
        forces.append(mag * normal + np.array([0.0, 0.0, 0.2 * mag]))
    return np.array(points).reshape(-1, 3), np.array(forces).reshape(-1, 3)


#: sample id -> (displacement m or None for a failure, parts, normal-force magnitudes)
SAMPLES = {
    "s_stable_a": (0.0012, [0, 15, 15, 3, 6], [2.0, 3.0, 5.0, 1.0, 0.5]),
    "s_stable_b": (0.0030, [0, 15, 9, 12], [1.0, 4.0, 0.25, 0.75]),
    "s_stable_c": (0.0200, [13, 14, 15, 2], [0.3, 0.6, 6.0, 0.2]),
    "s_slip": (0.0800, [15, 6], [0.1, 0.2]),  # unstable, yet in the first 10 cm bin
    "s_fall_a": (3.55, [3, 15], [0.4, 0.8]),
    "s_fall_b": (3.61, [], []),
    "s_bad_mesh": (None, "decompose_object", "CoACD ran out of time (600 s)"),
    "s_blew_up": (None, "sweep", "the simulation went unstable"),
}
SAMPLE_IDS = list(SAMPLES)


def _write_shards(labels_dir: Path, settings: Settings, ids: list[str], per_shard: int = 3) -> None:
    records, arrays, failures = [], [], []
    for sid in ids:
        disp, parts, forces = SAMPLES[sid]
        records.append(SampleRecord(sid, sid.split("_")[1], "right"))
        if disp is None:
            arrays.append({})
            failures.append(Failure(parts, forces))
            continue
        pos = OBJECT_POS.get(sid, np.zeros(3))
        points, force_world = _contacts(pos, parts, forces)
        arrays.append(_label(disp, points, force_world, parts, pos))
        failures.append(None)
    for k in range(0, max(1, len(ids)), per_shard):
        samples, contacts = tables(records[k:k + per_shard], arrays[k:k + per_shard], failures[k:k + per_shard],
                                   settings)
        write_table(labels_dir / "samples" / f"part-{k // per_shard:05d}.parquet", samples)
        write_table(labels_dir / "contacts" / f"part-{k // per_shard:05d}.parquet", contacts)


def _write_scenes(scenes_dir: Path, settings: Settings) -> None:
    hand = [_box([0.03, 0.08, 0.02], (-0.05, 0.0, 0.10)), _box([0.015, 0.015, 0.04], (0.0, -0.045, 0.10)),
            _box([0.015, 0.015, 0.04], (0.0, 0.045, 0.10))]
    for sid, pos in OBJECT_POS.items():
        write_scene(scenes_dir / sid, hand, [0, 3, 15], [_box([BOX] * 3)], pos, IDENTITY, settings, sid)


class _Values(HTMLParser):
    """id -> data-value (JSON-decoded) of every element that has both."""

    def __init__(self):
        super().__init__()
        self.values: dict = {}
        self.samples: list[str] = []

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if "id" in a and "data-value" in a:
            self.values[a["id"]] = json.loads(a["data-value"])
        if tag == "figure" and "data-sample" in a:
            self.samples.append(a["data-sample"])


def page_values(page: Path) -> _Values:
    parser = _Values()
    parser.feed(page.read_text())
    return parser


def assert_image(path: Path) -> np.ndarray:
    assert path.is_file(), path
    data = path.read_bytes()
    with Image.open(io.BytesIO(data)) as im:
        im.verify()
    with Image.open(io.BytesIO(data)) as im:
        assert im.format == "PNG"
        pixels = np.asarray(im.convert("RGB"), dtype=np.float64)
    assert pixels.shape[0] > 50 and pixels.shape[1] > 50
    assert pixels.std() > 0, f"{path} is blank"
    return pixels


@pytest.fixture(scope="module")
def settings():
    """The default settings with a gallery of 4 samples and the sweeps of 2."""
    return load_settings({"report": {"gallery_size": 4, "sweep_samples": 2}})


@pytest.fixture(scope="module")
def dataset(tmp_path_factory, settings):
    root = tmp_path_factory.mktemp("labelled")
    _write_shards(root / "labels", settings, SAMPLE_IDS)
    _write_scenes(root / "scenes", settings)
    return root


@pytest.fixture(scope="module")
def report(dataset, settings, tmp_path_factory):
    out = tmp_path_factory.mktemp("report") / "report"
    page = run_report(dataset / "labels", out, settings=settings)
    return page


def test_every_figure_is_a_valid_image_that_is_not_blank(report):
    out = report.parent
    assert report == out / "index.html"
    for name in FIGURES:
        assert_image(out / f"{name}.png")
    gallery = sorted((out / "gallery").glob("*.png"))
    assert len(gallery) == 4
    for path in gallery:
        assert_image(path)


def test_page_numbers_equal_those_of_the_shards(report, dataset):
    samples = pd.read_parquet(dataset / "labels" / "samples")
    contacts = pd.read_parquet(dataset / "labels" / "contacts")
    labelled = samples[samples.status == "labelled"]
    disp_cm = labelled.displacement_norm.to_numpy() * 100
    v = page_values(report).values

    assert v["n-samples"] == len(samples) == len(SAMPLE_IDS)
    assert v["n-labelled"] == len(labelled) == 6
    assert v["n-failed"] == (samples.status == "failed").sum() == 2
    assert v["n-stable"] == labelled.stable.sum() == 3
    assert v["stable-share"] == pytest.approx(labelled.stable.mean()) == 0.5
    assert v["bin-width-cm"] == 10.0
    assert v["n-first-bin"] == (disp_cm < 10).sum() == 4
    assert v["first-bin-share"] == pytest.approx((disp_cm < 10).mean())
    assert v["first-bin-share"] != v["stable-share"]  # s_slip: unstable, in the first bin
    assert v["median-displacement-cm"] == pytest.approx(np.median(disp_cm))
    assert v["n-contacts"] == len(contacts)
    means = contacts.groupby("part_name").normal_force.mean()
    assert v["largest-mean-part"] == means.idxmax() == "Thumb3"
    assert v["largest-mean-force-n"] == pytest.approx(means.max())
    assert v["second-peak-cm"] == [350.0, 360.0]
    assert v["free-fall-cm"] == pytest.approx(100 * 9.81 / math.e, rel=1e-3)  # docs/method.md 6: 3.61 m
    assert v["failed-samples"] == ["s_bad_mesh", "s_blew_up"]
    assert "no-labels" not in v
    assert v["n-dampratio-at-edge"] == labelled.dampratio_at_edge.sum() == 1

    stats = json.loads((report.parent / "statistics.json").read_text())
    assert stats["n_labelled"] == v["n-labelled"] and stats["first_bin_share"] == v["first-bin-share"]
    assert sum(stats["bin_counts"]) == len(labelled)
    assert stats["n_dampratio_at_top"] == 1
    text = report.read_text()
    assert "CoACD ran out of time (600 s)" in text and "the simulation went unstable" in text
    tsv = pd.read_csv(report.parent / "failures.tsv", sep="\t")
    assert tsv.sample_id.tolist() == ["s_bad_mesh", "s_blew_up"]
    assert tsv.failed_stage.tolist() == ["decompose_object", "sweep"]


def test_page_is_self_contained(report):
    text = report.read_text()
    assert text.count("data:image/png;base64,") == len(FIGURES) - 1 + 4  # the gallery's panels, not its tiling
    for sid in page_values(report).samples:  # the 3-D pages, beside it, linked relatively
        assert f'<a href="gallery/{sid}.html">' in text
    for remote in ("http://", "https://", "<script", "<link", "src=\"/", "src='"):
        assert remote not in text, remote


def test_gallery_shows_stable_and_unstable_apart_with_viewer_commands(report, dataset):
    parsed = page_values(report)
    # two stable, two unstable; each group spread over its displacements
    assert parsed.samples == ["s_stable_a", "s_stable_c", "s_slip", "s_fall_b"]
    text = report.read_text()
    stable_part, unstable_part = text.split('id="gallery-unstable"')
    assert "s_stable_a" in stable_part and "s_slip" not in stable_part
    for sid in parsed.samples:
        # the viewer command, once, whole: the scenes are not in the default results folder
        assert text.count(f"forcelabel view {sid} --results {dataset}<") == 1
        assert f'<code class="command">forcelabel view {sid} --results {dataset}</code>' in text
        assert (report.parent / "gallery" / f"{sid}.html").is_file()
    # s_stable_a has a scene folder; s_stable_c has none and is drawn without meshes
    caption = {sid: text.split(f'data-sample="{sid}"')[1].split("</figure>")[0] for sid in parsed.samples}
    assert "scene not found" not in caption["s_stable_a"]
    assert "scene not found" in caption["s_stable_c"]
    with_mesh = assert_image(report.parent / "gallery" / "s_stable_a.png")
    # the hulls cover far more of the panel than arrows alone
    assert (with_mesh.min(axis=2) < 240).mean() > 3 * (
        assert_image(report.parent / "gallery" / "s_stable_c.png").min(axis=2) < 240).mean()


def _pixels_near(pixels: np.ndarray, colour: str, tol: float = 40.0) -> int:
    from matplotlib.colors import to_rgb

    return int((np.abs(pixels - 255 * np.array(to_rgb(colour))).max(axis=2) < tol).sum())


def test_panels_are_800_px_opaque_with_visible_arrows_and_the_scale_printed(report, dataset):
    from forcelabel.report.figures import FINGER_COLOURS, HAND_COLOUR, OBJECT_COLOUR

    text = report.read_text()
    pixels = assert_image(report.parent / "gallery" / "s_stable_a.png")
    assert pixels.shape[:2] == (800, 800)
    # opaque hulls: the object's blue and the hand's skin, shaded, cover a good part of the panel
    shaded = lambda c: sum(_pixels_near(pixels, "#%02x%02x%02x" % tuple(int(255 * f * x) for x in c), 12)  # noqa: E731
                           for f in np.linspace(0.45, 1.0, 12))
    assert shaded(OBJECT_COLOUR) > 0.03 * 800 * 800 and shaded(HAND_COLOUR) > 0.01 * 800 * 800
    contacts = pd.read_parquet(dataset / "labels" / "contacts")

    def caption(sid):
        return text.split(f'data-sample="{sid}"')[1].split("</figure>")[0]

    def largest(sid):
        return float(np.linalg.norm(np.stack(contacts[contacts.sample_id == sid].force_world), axis=1).max())

    # s_stable_a's largest force, 6 N, is an arrow half the box's 6 cm edge: 3 cm, 0.5 cm per N
    assert largest("s_stable_a") == pytest.approx(6.0)
    assert "Arrows 0.5 cm per N: the largest contact force, 6 N, is 3 cm long." in caption("s_stable_a")
    # so the thumb's 3 and 6 N arrows and the middle finger's 0.5 N one are drawn, not specks
    assert _pixels_near(pixels, FINGER_COLOURS["Thumb"]) > 300 and _pixels_near(pixels, FINGER_COLOURS["Middle"]) > 20
    # gravity at that scale, 4.9 cm, is under the box's size: to scale, not shortened
    assert "Gravity (" not in caption("s_stable_a")
    # s_slip (no scene: its size is its two contacts' extent, L): its largest force, 0.2 N, is L / 2 long;
    # gravity, 50 times that, would be 25 L: shortened to L, and said so
    import re

    found = re.search(r"Arrows ([0-9.]+) cm per N: the largest contact force, ([0-9.]+) N, is ([0-9.]+) cm long. "
                      r"Gravity \(9.81 N\) shortened to ([0-9.]+) cm \(to scale: ([0-9.]+) cm\).", caption("s_slip"))
    cm_per_n, force, length, shortened, to_scale = map(float, found.groups())
    assert force == pytest.approx(largest("s_slip"), rel=1e-3)
    assert length == pytest.approx(cm_per_n * force, rel=1e-2) and shortened == pytest.approx(2 * length, rel=1e-2)
    assert to_scale == pytest.approx(9.81 * cm_per_n, rel=1e-2)
    assert "No contact forces; gravity (9.81 N) drawn" in caption("s_fall_b")


def test_same_shards_give_the_same_bytes_whatever_the_rc(report, dataset, settings, tmp_path):
    with matplotlib.rc_context({"lines.linewidth": 7.0, "font.size": 20, "figure.dpi": 33}):
        again = run_report(dataset / "labels", tmp_path / "again", settings=settings)
    first = {p.relative_to(report.parent): p.read_bytes() for p in sorted(report.parent.rglob("*")) if p.is_file()}
    second = {p.relative_to(again.parent): p.read_bytes() for p in sorted(again.parent.rglob("*")) if p.is_file()}
    assert first.keys() == second.keys()
    for name in first:
        assert first[name] == second[name], name


@pytest.mark.parametrize("ids", [["s_bad_mesh", "s_blew_up"], []], ids=["all-failed", "empty"])
def test_no_labelled_samples_gives_a_report_that_says_so(tmp_path, settings, ids):
    labels = tmp_path / "labels"
    if ids:
        _write_shards(labels, settings, ids)
    else:
        (labels / "samples").mkdir(parents=True)
        (labels / "contacts").mkdir()
    page = run_report(labels, tmp_path / "report", settings=settings)
    v = page_values(page).values
    assert v["no-labels"] is True
    assert v["n-samples"] == len(ids) and v["n-labelled"] == 0 and v["n-failed"] == len(ids)
    assert v["stable-share"] is None and v["first-bin-share"] is None and v["largest-mean-part"] is None
    assert "No labelled samples" in page.read_text()
    for name in FIGURES:
        assert_image(page.parent / f"{name}.png")
    assert list((page.parent / "gallery").glob("*.png")) == []


def test_a_folder_without_shards_is_a_report_error(tmp_path, settings):
    with pytest.raises(ReportError, match="no samples/ folder"):
        run_report(tmp_path / "nothing", tmp_path / "report", settings=settings)


def test_a_rerun_with_fewer_gallery_samples_removes_stale_panels(dataset, settings, tmp_path):
    out = tmp_path / "report"
    run_report(dataset / "labels", out, settings=settings)
    assert len(list((out / "gallery").glob("*.png"))) == 4
    fewer = settings.updated({"report": {"gallery_size": 1, "sweep_samples": 1}})
    run_report(dataset / "labels", out, settings=fewer)
    assert [p.name for p in (out / "gallery").glob("*.png")] == ["s_stable_a.png"]


def test_histogram_bins_count_the_tail_in_the_last_bin():
    edges = bin_edges_cm(load_settings({"report": {"bin_width_cm": 10.0, "max_displacement_cm": 400.0}}).report)
    assert len(edges) == 41 and edges[0] == 0 and edges[-1] == 400
    counts = histogram_counts(np.array([0.0, 9.999, 10.0, 361.0, 399.0, 450.0]), edges)
    assert counts.sum() == 6
    assert counts[0] == 2 and counts[1] == 1 and counts[36] == 1 and counts[39] == 2


def test_arrow_scale_makes_the_largest_force_a_fixed_part_of_the_object():
    from forcelabel.report.gallery import arrow_scale

    report = load_settings({"report": {"arrow_size_fraction": 0.5, "gravity_max_fraction": 1.0}}).report
    weight = np.array([0.0, 0.0, -9.81])
    forces = np.array([[0.17, 0.0, 0.0], [0.0, 0.3, 0.4]])  # 0.17 N and 0.5 N
    s = arrow_scale(forces, weight, 0.1, report)
    assert s.largest_n == pytest.approx(0.5) and s.m_per_n == pytest.approx(0.1)  # 0.5 N -> 5 cm
    assert 0.17 * s.m_per_n == pytest.approx(0.017)  # the median demo force: 1.7 cm, not 1.7 mm
    assert s.gravity_shortened and np.linalg.norm(s.gravity_m) == pytest.approx(0.1)
    np.testing.assert_allclose(s.gravity_m / np.linalg.norm(s.gravity_m), [0, 0, -1])
    # strong forces: gravity to scale
    s = arrow_scale(np.array([[0.0, 0.0, 20.0]]), weight, 0.1, report)
    assert not s.gravity_shortened and s.gravity_m[2] == pytest.approx(-9.81 * 0.05 / 20)
    # no contact: the scale is gravity's
    s = arrow_scale(np.zeros((0, 3)), weight, 0.1, report)
    assert s.largest_n == 0 and np.linalg.norm(s.gravity_m) == pytest.approx(0.05)


def test_viewer_command_is_short():
    from forcelabel.report.gallery import viewer_command

    assert viewer_command("results/scenes", "demo_007") == "forcelabel view demo_007"
    assert viewer_command(Path("runs/a/scenes"), "demo_007") == "forcelabel view demo_007 --results runs/a"
    assert viewer_command("/x/my_scenes", "d") == "forcelabel view d --scenes /x/my_scenes"


def test_helpers():
    assert pick_spread(list(range(10)), 3) == [0, 4, 9] or pick_spread(list(range(10)), 3) == [0, 5, 9]
    assert pick_spread([1, 2], 5) == [1, 2] and pick_spread([1, 2], 0) == []
    lines = wrap_path("python -m mujoco.viewer --mjcf=results/scenes/demo_000_mug_precision/scene.xml", 40)
    assert ("".join(lines).replace(" ", "")
            == "python-mmujoco.viewer--mjcf=results/scenes/demo_000_mug_precision/scene.xml")
    assert all(len(line) <= 40 for line in lines)
    assert len(PART_NAMES) == 16


def test_kind_table_counts_the_planned_kinds(dataset):
    """kind_stats and the page's "By grasp kind" table: the fixture's labelled samples
    renamed as a planner names them (..._power, ..._precision, ..._weak) are counted by
    kind, their stable and flagged samples with them; ids that name no kind, none."""
    from dataclasses import replace

    from forcelabel.report.data import kind_stats, read_labels
    from forcelabel.report.html import _kind_table

    labels = read_labels(dataset / "labels")
    assert kind_stats(labels) == []
    kinds = ["power", "precision", "weak"]
    renamed = replace(labels, sample_id=[f"{sid}_{kinds[k % 3]}" for k, sid in enumerate(labels.sample_id)])
    rows = kind_stats(renamed)
    for row in rows:
        mine = [k for k in np.flatnonzero(labels.labelled) if kinds[k % 3] == row["kind"]]
        assert row["n"] == len(mine) and row["n_stable"] == int(labels.stable[mine].sum())
        assert row["n_flagged"] == sum(bool(labels.flags[k]) for k in mine)
    assert sum(r["n"] for r in rows) == int(labels.labelled.sum())
    html = "\n".join(_kind_table(rows))
    assert html.count("<tr data-kind=") == len(rows) and _kind_table([]) == []
