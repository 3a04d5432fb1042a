"""Dynamics models."""
from llearn_torchrl.models.delan import DeLaN

__all__ = ["DeLaN"]
