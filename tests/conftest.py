import pytest
import torch


def pytest_collection_modifyitems(items):
    """The tests marked ``slow`` (the end-to-end runs, 10-25 s each) go first: xdist hands tests out in this order,
    one at a time (``--maxschedchunk=1`` in pyproject.toml; its default deals a quarter of each worker's share at
    once, which gave one worker every slow test), and a long test dealt last keeps one worker busy while the other
    has nothing left to do."""
    items.sort(key=lambda item: item.get_closest_marker("slow") is None)  # a stable sort: the order is otherwise kept


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)
