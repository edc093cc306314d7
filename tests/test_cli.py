"""The ``forcelabel`` command line as a user runs it."""

import json
import subprocess
import sys

import numpy as np
import trimesh


def forcelabel(*args, **kwargs):
    return subprocess.run([sys.executable, "-m", "forcelabel.cli", *args], capture_output=True, text=True, **kwargs)


def test_help_lists_every_stage():
    out = forcelabel("--help").stdout
    for command in ("validate", "hand", "demo", "retry", "prepare", "decompose-object",
                    "decompose-hand", "mjcf", "simulate", "select", "shard", "summary"):
        assert command in out


def test_version_is_the_package_s():
    from forcelabel.version import __version__

    proc = forcelabel("--version")
    assert proc.returncode == 0 and proc.stdout.strip() == f"forcelabel {__version__}"


def test_hand_export_writes_mesh_and_labels(tmp_path):
    pose = np.zeros(51)
    pose[3 + 3 * 3 + 1] = 1.0  # Middle1 (joint 4) flexed 1 rad about its axis
    pose[48:] = [0.1, 0.2, 0.3]  # translation, m
    (tmp_path / "pose.json").write_text(json.dumps(pose.tolist()))
    proc = forcelabel("hand", "export", "--out", str(tmp_path / "hand.ply"), "--pose", str(tmp_path / "pose.json"))
    assert proc.returncode == 0, proc.stderr
    mesh = trimesh.load(tmp_path / "hand.ply", force="mesh", process=False)
    labels = np.load(tmp_path / "hand.labels.npy")
    assert len(labels) == len(mesh.vertices) and set(np.unique(labels)) == set(range(16))
    wrist_region = mesh.vertices[labels == 0].min(axis=0)
    assert np.all(wrist_region > np.array([0.1, 0.2, 0.3]) - 0.05)  # translated


def test_bad_config_file_is_a_one_line_error(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("scene:\n  timestep_s: -1\n")
    proc = forcelabel("demo", "--out", str(tmp_path / "demo"), "--config", str(bad))
    assert proc.returncode == 2
    assert "invalid config" in proc.stderr and "timestep_s" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_report_of_a_missing_folder_is_a_message(tmp_path):
    proc = forcelabel("report", "--labels", str(tmp_path / "nothing"), "--out", str(tmp_path / "report"))
    assert proc.returncode == 1
    assert "forcelabel report:" in proc.stderr and "Traceback" not in proc.stderr
