"""Helpers shared by the tests: hand-made label arrays as the label stage writes them, and
a two-sample dataset of a box the palm-up built-in hand holds and one nothing holds."""

from __future__ import annotations

import numpy as np


def label_arrays(**arrays) -> dict[str, np.ndarray]:
    """Label arrays (``forcelabel.labelling.label.label_arrays``' keys) of a hand-made sample:
    ``arrays`` over defaults for what a test leaves out (the object unturned at the
    origin with its centre of mass there, no contact torques, r inside its range)."""
    n = len(arrays["part"])
    defaults = {
        "dampratio_at_edge": np.array(False),
        "mirrored": np.array(False),
        "object_position": np.zeros(3),
        "object_quaternion": np.array([1.0, 0.0, 0.0, 0.0]),
        "com_object": np.zeros(3),
        "torque_local": np.zeros((n, 3)),
        "torque_world": np.zeros((n, 3)),
    }
    return {**defaults, **arrays}


def two_boxes(settings, folder):
    """A prepared manifest of two samples in ``folder`` (the object's hulls made): ``rest``,
    a 5 x 5 x 3 cm box lying 0.5 mm into the palm of the palm-up built-in hand, and
    ``fall``, the same box 0.4 m away, which nothing holds. Returns ``(prepared,
    results)``, ``results`` the folder for the labelling's files."""
    import math

    import trimesh

    from forcelabel.datasets.prepare import prepare_manifest, read_prepared
    from forcelabel.hand import make_hand
    from forcelabel.labelling.decompose_object import run_decompose_object
    from forcelabel.labelling.paths import sample_paths

    posed = make_hand(settings).pose(global_orient=np.array([math.pi, 0.0, 0.0]))
    trimesh.Trimesh(posed.vertices, posed.faces, process=False).export(str(folder / "hand.ply"))
    np.save(folder / "hand.labels.npy", posed.part_labels)
    trimesh.creation.box(extents=[0.05, 0.05, 0.03]).export(str(folder / "box.ply"))
    palm = posed.vertices[posed.part_labels == 0]
    rest = [palm[:, 0].mean(), palm[:, 1].mean(), palm[:, 2].max() + 0.015 - 0.0005]
    away = [rest[0], rest[1] + 0.4, rest[2]]
    header = "sample_id hand_mesh hand_labels side object_id object_mesh obj_x obj_y obj_z obj_qw obj_qx obj_qy obj_qz"
    rows = [header.split()] + [
        [sid, "hand.ply", "hand.labels.npy", "right", "box", "box.ply", *(repr(float(v)) for v in pos),
         "1", "0", "0", "0"]
        for sid, pos in (("rest", rest), ("fall", away))
    ]
    (folder / "m.tsv").write_text("\n".join("\t".join(r) for r in rows) + "\n")
    prepare_manifest(folder / "m.tsv", folder / "manifest.parquet")
    prepared = read_prepared(folder / "manifest.parquet")
    results = folder / "results"
    hulls = sample_paths(results, "rest", prepared.key("rest"))["object_hulls"]
    run_decompose_object(folder / "box.ply", hulls, settings, cache_dir=folder / "cache")
    return prepared, results
