import pytest

from forcelabel.config import default_config


@pytest.fixture
def config():
    """The complete default configuration (METHOD.md's values)."""
    return default_config()
