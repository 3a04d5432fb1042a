"""Every name the package exports imports, and `from llearn_torchrl import *` works."""
import importlib

import pytest

MODULES = ["llearn_torchrl", "llearn_torchrl.envs", "llearn_torchrl.models", "llearn_torchrl.modules",
           "llearn_torchrl.objectives", "llearn_torchrl.trainers", "llearn_torchrl.baselines", "llearn_torchrl.data"]


@pytest.mark.parametrize("name", MODULES)
def test_every_name_in_all_is_importable(name):
    module = importlib.import_module(name)
    missing = [n for n in module.__all__ if not hasattr(module, n)]
    assert not missing, f"{name}.__all__ lists names it does not define: {missing}"
    assert len(set(module.__all__)) == len(module.__all__), f"{name}.__all__ has duplicates"


def test_star_import():
    namespace: dict = {}
    exec("from llearn_torchrl import *", namespace)
    assert "make_lr_scheduler" in namespace and "LyapunovController" in namespace
