"""Losses."""
from llearn_torchrl.objectives.delan_loss import DeLaNLoss

__all__ = ["DeLaNLoss"]
