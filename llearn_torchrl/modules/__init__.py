"""Policy modules: the Lyapunov tracking controller, its gain rule, and the annealed exploration noise."""
from llearn_torchrl.modules.controller import ControllerStep, LyapunovController
from llearn_torchrl.modules.exploration import AnnealedGaussianNoise, inertia_noise_scale
from llearn_torchrl.modules.gains import lyapunov_gains

__all__ = ["AnnealedGaussianNoise", "ControllerStep", "LyapunovController", "inertia_noise_scale",
           "lyapunov_gains"]
