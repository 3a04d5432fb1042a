"""The paper's baselines (Section IV), each a plain-argument ``train_*`` function returning a :class:`BaselineRun`.

* ``pid``: per-coordinate PID, gains tuned by differential evolution (:mod:`~llearn_torchrl.baselines.pid`);
* ``sac``, ``td3``: TorchRL's ``SACLoss`` / ``TD3Loss`` agents (:mod:`~llearn_torchrl.baselines.rl`);
* ``sb3_sac``, ``sb3_td3``: Stable-Baselines3 on the Gymnasium registrations (:mod:`~llearn_torchrl.baselines.sb3`);
* ``sac``/``td3`` with ``algo.level=true`` and ``residual_sac``: the levelled RL of issue 9 under the split protocol
  (:mod:`~llearn_torchrl.baselines.levelled`, the ``algo.build`` route of ``train.py``, not ``BASELINES``).

``BASELINES`` maps the entry point's ``algo.name`` to its function; every function takes ``env_name``,
``trajectory``, ``env_kwargs`` and the algorithm's own settings (``configs/algo/<name>.yaml``). :func:`load_baseline`
rebuilds a trained one from its ``checkpoint.pt``.
"""
from functools import partial

from llearn_torchrl.baselines.adaptive import AdaptiveController, build_adaptive
from llearn_torchrl.baselines.common import BaselineRun, LevelledView, rl_env
from llearn_torchrl.baselines.levelled import LevelledPolicy, build_rl, reference_scales
from llearn_torchrl.baselines.loading import load_baseline
from llearn_torchrl.baselines.pid import PIDPolicy, PIDTuning, evaluate_pid, make_pid, pid_costs, train_pid, tune_pid
from llearn_torchrl.baselines.rl import (
    OffPolicyAgent,
    make_qvalue,
    make_sac,
    make_sac_actor,
    make_td3,
    make_td3_actor,
    train_off_policy,
    train_rl,
)
from llearn_torchrl.baselines.sb3 import SB3Policy, train_sb3
from llearn_torchrl.baselines.sysid import build_sysid, regressor_for

BASELINES = {
    "pid": train_pid,
    "sac": partial(train_rl, "sac"),
    "td3": partial(train_rl, "td3"),
    "sb3_sac": partial(train_sb3, "sac"),
    "sb3_td3": partial(train_sb3, "td3"),
}

__all__ = [
    "AdaptiveController", "build_adaptive", "build_sysid", "regressor_for",  # issue 9: the structure-known peers
    "LevelledPolicy", "LevelledView", "build_rl", "reference_scales",  # issue 9: levelled and residual RL
    "BASELINES", "BaselineRun", "OffPolicyAgent", "PIDPolicy", "PIDTuning", "SB3Policy", "evaluate_pid", "load_baseline",
    "make_pid",
    "make_qvalue", "make_sac", "make_sac_actor", "make_td3", "make_td3_actor", "pid_costs", "rl_env",
    "train_off_policy", "train_pid", "train_rl", "train_sb3", "tune_pid",
]
