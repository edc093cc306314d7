import pytest

from fixtures import (  # noqa: F401  (the shared runs)
    arctic_fixture,
    dexycb_fixture,
    fake_mano,
    grab_fixture,
    ho3d_fixture,
    oakink_fixture,
    two_meshes_run,
)
from forcelabel.config import default_settings


@pytest.fixture
def config():
    """The complete default settings (docs/method.md's values), read-only."""
    return default_settings()


#: The test files that take longest, in the order they are started: xdist hands a
#: worker a whole file at a time in collection order (``--no-loadscope-reorder``,
#: pyproject.toml; else it orders the files by their number of tests), so starting
#: the long ones first keeps both workers busy to the end. (The first needs the
#: two-meshes reference, the second does not, so that no worker waits for the other
#: to make it.)
LONG_FIRST = ("test_faults.py", "test_demo_labels.py", "test_workflow.py", "test_slurm.py", "test_install.py",
              "test_import_workflow.py", "test_demo.py", "test_bad_input.py")


def pytest_collection_modifyitems(items):
    rank = {name: k for k, name in enumerate(LONG_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(LONG_FIRST)))  # stable: the rest as collected
