import pytest

from forcelabel.config import default_settings


@pytest.fixture
def config():
    """The complete default settings (docs/method.md's values), read-only."""
    return default_settings()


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
