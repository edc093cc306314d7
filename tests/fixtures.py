"""The expensive runs the tests share, each made once a session (pytest fixtures,
registered by conftest.py): CI's dataset labelled by Snakemake, and the dataset
fixtures of the importers' tests. What a test gets here it reads; a test that changes
a run makes its own (:func:`projects.make_project`)."""

from __future__ import annotations

import pytest

from projects import Project, make_project


@pytest.fixture(scope="session")
def two_meshes_run(tmp_path_factory) -> Project:
    """CI's dataset (.test/two-meshes: a job per sample and stage) labelled by an
    uninterrupted Snakemake run with a fresh CoACD cache: the reference whose bytes
    the other runs (a second run, shard jobs, a kill -9, SLURM, faulty datasets) must
    give. Its Snakemake output is ``.output``."""
    project = make_project(tmp_path_factory.mktemp("two-meshes"))
    project.output = project.run().stdout
    return project


@pytest.fixture(scope="session")
def fake_mano(tmp_path_factory):
    """A fake MANO folder derived from the procedural hand (tests/dataset_fixtures.py)."""
    from dataset_fixtures import write_fake_mano

    return write_fake_mano(tmp_path_factory.mktemp("mano"))


@pytest.fixture(scope="session")
def grab_fixture(tmp_path_factory, fake_mano):
    """A GRAB root of two 30-frame sequences (tests/dataset_fixtures.py): (root, scenes)."""
    from dataset_fixtures import write_grab

    root = tmp_path_factory.mktemp("GRAB")
    return root, write_grab(root, fake_mano)


@pytest.fixture(scope="session")
def ho3d_fixture(tmp_path_factory, fake_mano):
    """An HO-3D root and a YCB folder (tests/dataset_fixtures.py): (root, ycb, scenes)."""
    from dataset_fixtures import write_ho3d

    base = tmp_path_factory.mktemp("HO3D")
    return base / "HO3D", base / "YCB", write_ho3d(base / "HO3D", base / "YCB", fake_mano)
