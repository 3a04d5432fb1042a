"""Algorithm 1, its identification phase, and the factories that assemble its components."""
from llearn_torchrl.trainers.factories import (
    make_collector,
    make_controller,
    make_logger,
    make_lr_scheduler,
    make_model,
    make_noise,
    make_optimizer,
    make_replay_buffer,
)
from llearn_torchrl.trainers.identification import estimate_scales, excite, potential_unit
from llearn_torchrl.trainers.llearn import LLearningTrainer

__all__ = [
    "LLearningTrainer", "estimate_scales", "excite", "make_collector", "make_controller", "make_logger",
    "make_lr_scheduler", "make_model", "make_noise", "make_optimizer", "make_replay_buffer", "potential_unit",
]
