"""The expensive runs the tests share, each made once a session (pytest fixtures,
registered by conftest.py): CI's dataset labelled by Snakemake, and the dataset
fixtures of the importers' tests. What a test gets here it reads; a test that changes
a run makes its own (:func:`projects.make_project`).

The suite runs on pytest-xdist's workers (pyproject.toml: a worker per core, a test
file's tests on one worker): a run that tests of several files share is made once for
all the workers (:func:`made_once`), the first worker to need it making it while the
others wait for it."""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import pytest

from forcelabel.files import file_lock, write_text_atomic
from projects import Project, make_project


def made_once(request, tmp_path_factory, name: str, make: Callable[[Path], str]) -> tuple[Path, str]:
    """The folder ``name`` made by ``make(folder)`` (which returns what to keep of it,
    a text) once for the whole session, xdist's workers included: (folder, text)."""
    if getattr(request.config, "workerinput", None) is None:  # one process: no xdist workers
        folder = tmp_path_factory.mktemp(name)
        return folder, make(folder)
    shared = tmp_path_factory.getbasetemp().parent  # the same for every worker
    folder, record = shared / name, shared / f"{name}.done"
    with file_lock(shared / f"{name}.lock"):
        if not record.exists():
            folder.mkdir(parents=True, exist_ok=True)
            write_text_atomic(record, make(folder))
    return folder, record.read_text()


@pytest.fixture(scope="session")
def two_meshes_run(request, tmp_path_factory) -> Project:
    """CI's dataset (.test/two-meshes: a job per sample and stage) labelled by an
    uninterrupted Snakemake run with a fresh CoACD cache: the reference whose bytes
    the other runs (a second run, shard jobs, a kill -9, SLURM, faulty datasets) must
    give. Its Snakemake output is ``.output``."""

    def label(root: Path) -> str:
        return make_project(root).run().stdout

    root, output = made_once(request, tmp_path_factory, "two-meshes", label)
    project = make_project(root)  # its files as the run left them (the same config)
    project.output = output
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


@pytest.fixture(scope="session")
def dexycb_fixture(tmp_path_factory):
    """A DexYCB root and its fake MANO, whose pose basis is not the identity and whose
    root joint is off the origin (tests/dataset_fixtures.py): (root, mano folder, scenes)."""
    from dataset_fixtures import ROOT_SHIFT, dexycb_basis, write_dexycb, write_fake_mano

    mano = write_fake_mano(tmp_path_factory.mktemp("mano_pca"), hands_components=dexycb_basis(), root_shift=ROOT_SHIFT)
    root = tmp_path_factory.mktemp("DexYCB") / "dex-ycb"
    return root, mano, write_dexycb(root, mano)


@pytest.fixture(scope="session")
def oakink_fixture(tmp_path_factory):
    """An OakInk root with OakInk-Shape grasps and its fake MANO, whose root joint is off
    the origin as MANO's is (tests/dataset_fixtures.py): (root, mano folder, scenes)."""
    from dataset_fixtures import ROOT_SHIFT, write_fake_mano, write_oakink

    mano = write_fake_mano(tmp_path_factory.mktemp("mano_root"), root_shift=ROOT_SHIFT)
    root = tmp_path_factory.mktemp("OakInk") / "OakInk"
    return root, mano, write_oakink(root, mano)


@pytest.fixture(scope="session")
def arctic_fixture(tmp_path_factory, fake_mano):
    """ARCTIC's arctic_data/data with one sequence (tests/dataset_fixtures.py): (root, scenes)."""
    from dataset_fixtures import write_arctic

    root = tmp_path_factory.mktemp("ARCTIC") / "arctic_data" / "data"
    return root, write_arctic(root, fake_mano)
