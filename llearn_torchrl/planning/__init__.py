"""Model-based planning: a dynamics model as a TorchRL world model, and TorchRL's MPPI planner on it."""
from llearn_torchrl.planning.mppi import MPPIPolicy, NormalizedReturn
from llearn_torchrl.planning.world_model import LagrangianWorldModel, TrackingDynamics, taylor_preview

__all__ = ["LagrangianWorldModel", "MPPIPolicy", "NormalizedReturn", "TrackingDynamics", "taylor_preview"]
