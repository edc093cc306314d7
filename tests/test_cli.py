"""The ``forcelabel`` command line as a user runs it."""

import json
import subprocess
import sys

import numpy as np
import trimesh


def forcelabel(*args, **kwargs):
    return subprocess.run([sys.executable, "-m", "forcelabel.cli", *args], capture_output=True, text=True, **kwargs)


def _subparsers(parser):
    import argparse

    return next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))


def _subparsers_or_none(parser):
    try:
        return _subparsers(parser)
    except StopIteration:
        return None


def _every_parser(parser, path=()):
    """(command path, parser) of every command and subcommand."""
    import argparse

    yield path, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _every_parser(sub, (*path, name))


def test_help_lists_the_user_commands_first_and_the_stages_apart():
    from forcelabel.cli import STAGES, USER, build_parser, commands

    assert set(USER) | set(STAGES) == set(commands()) and not set(USER) & set(STAGES)
    out = forcelabel("--help").stdout
    listed, epilog = out.split("pipeline stages")
    positions = [listed.index(f"    {name} ") if f"    {name} " in listed else listed.index(f"    {name}\n")
                 for name in USER]
    assert positions == sorted(positions)  # in USER's order
    for name in STAGES:
        assert f"    {name} " not in listed  # not among the user's commands
        assert f"\n  {name} " in epilog
    # every stage still runs as the rules call it
    assert {name for name in _subparsers(build_parser()).choices} == set(USER) | set(STAGES)


def test_every_argument_has_help_every_user_command_an_example_and_no_rest():
    from forcelabel.cli import USER, build_parser

    parser = build_parser()
    missing = [(" ".join(path), a.dest) for path, p in _every_parser(parser) for a in p._actions
               if not a.help and a is not _subparsers_or_none(p)]
    assert missing == []
    for name in USER:
        assert "example:" in _subparsers(parser).choices[name].format_help(), name
    for path, p in _every_parser(parser):
        text = p.format_help()
        assert "``" not in text and ":func:" not in text and ":data:" not in text, path
    # defaults are shown, a None default is not
    train = _subparsers(parser).choices["train"].format_help()
    assert "(default: auto)" in train and "(default: None)" not in train


def test_device_option_of_train_evaluate_predict():
    from forcelabel.cli import build_parser

    parser = build_parser()
    for command in ("train", "evaluate", "predict"):
        device = next(a for a in _subparsers(parser).choices[command]._actions if a.dest == "device")
        assert device.choices == ("auto", "cpu", "cuda") and device.default == "auto"
    proc = forcelabel("predict", "--model", "m", "--object", "o.obj", "--out", "x", "--device", "tpu")
    assert proc.returncode == 2 and "invalid choice: 'tpu'" in proc.stderr


def _one_line_exit_2(proc, *words):
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    for word in words:
        assert word in lines[0], lines[0]


def test_missing_mesh_and_model_files_are_one_line_and_exit_2(tmp_path):
    missing = tmp_path / "nothing.obj"
    _one_line_exit_2(forcelabel("predict", "--model", str(tmp_path), "--object", str(missing),
                                "--out", str(tmp_path / "o")),
                     "forcelabel predict:", str(missing), "file not found")
    trimesh.creation.box(extents=(0.05, 0.05, 0.05)).export(tmp_path / "box.obj")
    _one_line_exit_2(forcelabel("predict", "--model", str(tmp_path / "model"), "--object", str(tmp_path / "box.obj"),
                                "--out", str(tmp_path / "o")), str(tmp_path / "model" / "model.pt"))
    # (a stage's missing input is its sample's failed row instead: the run goes on)
    _one_line_exit_2(forcelabel("hand", "export", "--out", str(tmp_path / "h.ply"), "--pose", str(tmp_path / "p.json")),
                     str(tmp_path / "p.json"))
    (tmp_path / "pose.txt").write_text("0 0 0\n")
    _one_line_exit_2(forcelabel("hand", "export", "--out", str(tmp_path / "h.ply"),
                                "--pose", str(tmp_path / "pose.txt")),
                     str(tmp_path / "pose.txt"), "pose file must be .npy or .json")
    _one_line_exit_2(forcelabel("train", "--points", str(tmp_path / "none.parquet"), "--out", str(tmp_path / "m")),
                     "forcelabel train:", "none.parquet")
    _one_line_exit_2(forcelabel("report", "--labels", str(tmp_path / "no_labels"), "--out", str(tmp_path / "r")),
                     "forcelabel report:", "no_labels")


def test_predict_warns_on_a_1_m_box(tmp_path):
    trimesh.creation.box(extents=(1.0, 1.0, 1.0)).export(tmp_path / "box.obj")
    proc = forcelabel("predict", "--model", str(tmp_path / "model"), "--object", str(tmp_path / "box.obj"),
                      "--out", str(tmp_path / "o"))
    assert "WARNING" in proc.stderr and "implausible object scale: its largest extent is 100 cm" in proc.stderr


def test_a_config_typo_names_the_key_and_the_nearest_valid_one(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("scene:\n  timestpe_s: 0.001\n")
    _one_line_exit_2(forcelabel("demo", "--out", str(tmp_path / "demo"), "--config", str(bad)),
                     str(bad), "unknown key scene.timestpe_s (did you mean scene.timestep_s?)")
    bad.write_text("sweeep: {}\n")
    _one_line_exit_2(forcelabel("hand", "export", "--out", str(tmp_path / "h.ply"), "--config", str(bad)),
                     "unknown key sweeep (did you mean sweep?)")
    _one_line_exit_2(forcelabel("demo", "--out", str(tmp_path / "demo"), "--config", str(tmp_path / "none.yaml")),
                     str(tmp_path / "none.yaml"))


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
    _one_line_exit_2(proc, "invalid config", "scene.timestep_s", "-1")


def test_the_command_ends_with_its_status_and_its_output_flushed(tmp_path):
    from importlib.metadata import entry_points

    # the console script is run(): main(), then os._exit, which skips the interpreter's teardown
    assert entry_points(group="console_scripts")["forcelabel"].value == "forcelabel.cli:run"
    (tmp_path / "results").mkdir()
    proc = forcelabel("retry", "--results", str(tmp_path / "results"), "--dry-run")  # stdout a pipe: buffered
    assert proc.returncode == 0 and proc.stdout.strip() == "no failed samples", proc.stderr
    _one_line_exit_2(forcelabel("train", "--points", str(tmp_path / "none.parquet"), "--out", str(tmp_path / "m")),
                     "none.parquet")
