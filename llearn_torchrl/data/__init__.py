"""Robot logs for fitting DeLaN offline: the versioned dataset format, derivative estimation, splits, rollouts.

See ``docs/data.md``; ``python -m llearn_torchrl.fit data=PATH`` fits a model to such a file.
"""
from llearn_torchrl.data.dataset import (
    FORMAT_VERSION,
    GROUND_TRUTH_FIELDS,
    REQUIRED_FIELDS,
    DatasetRecorder,
    RobotDataset,
    arm_dataset,
    concatenate_datasets,
    dataset_from_rollout,
    estimate_derivatives,
    load_dataset,
    save_dataset,
    split_episodes,
    time_steps,
)

__all__ = [
    "DatasetRecorder", "FORMAT_VERSION", "GROUND_TRUTH_FIELDS", "REQUIRED_FIELDS", "RobotDataset", "arm_dataset",
    "concatenate_datasets", "dataset_from_rollout",
    "estimate_derivatives", "load_dataset", "save_dataset", "split_episodes", "time_steps",
]
