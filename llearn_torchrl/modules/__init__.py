"""Policy modules: the Lyapunov tracking controller and the annealed exploration noise."""
from llearn_torchrl.modules.controller import ControllerStep, LyapunovController
from llearn_torchrl.modules.exploration import AnnealedGaussianNoise

__all__ = ["LyapunovController", "ControllerStep", "AnnealedGaussianNoise"]
