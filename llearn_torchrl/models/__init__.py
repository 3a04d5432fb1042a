"""Dynamics models: the learned Lagrangian and the ablations' models."""
from llearn_torchrl.models.ablations import InverseDynamicsMLP, ModelFree
from llearn_torchrl.models.delan import DeLaN

__all__ = ["DeLaN", "InverseDynamicsMLP", "ModelFree"]
