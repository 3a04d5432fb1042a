"""The training command in this process: what ``python -m llearn_torchrl.train`` runs after Hydra's parsing.

``run_in_process`` composes the same config and calls ``llearn_torchrl.train.execute`` (``run`` with the command's
error handling), so a test gets the run directory's outputs without a new interpreter's seconds of imports. The
subprocess tests (``test_train.py``, ``test_resume.py``) cover the command itself.
"""
from pathlib import Path

from hydra import compose, initialize_config_dir

import llearn_torchrl
from llearn_torchrl.train import execute

CONFIGS = str(Path(llearn_torchrl.__file__).parent / "configs")
#: the tiny-budget runs validate on one reference: the default pair of the joint-space plants (a sine and a move,
#: 480 steps a round) would take most of their budget
ONE_VALIDATION = "env.validation_trajectory=[validation_sine]"


def compose_config(*overrides):
    with initialize_config_dir(config_dir=CONFIGS, version_base="1.3"):
        return compose("config", overrides=list(overrides))


def run_in_process(out_dir: Path, *overrides) -> dict:
    """``execute`` on the composed config, writing into ``out_dir``; raises ``SystemExit`` with the command's message."""
    out_dir.mkdir(parents=True, exist_ok=True)
    return execute(compose_config(*overrides), out_dir)
