import pytest

from forcelabel.config import default_settings
from fixtures import fake_mano, grab_fixture, ho3d_fixture, two_meshes_run  # noqa: F401  (the shared runs)


@pytest.fixture
def config():
    """The complete default settings (docs/method.md's values), read-only."""
    return default_settings()
