"""Dynamics models: the learned Lagrangian and the ablations' models."""
from llearn_torchrl.models.ablations import InverseDynamicsMLP, ModelFree
from llearn_torchrl.models.delan import DeLaN
from llearn_torchrl.models.forward import ForwardDynamicsMLP
from llearn_torchrl.models.rigid_body import (
    AttitudeRegressor,
    PlanarArmRegressor,
    RigidBodyModel,
    fit_inertial_parameters,
)

__all__ = ["AttitudeRegressor", "DeLaN", "ForwardDynamicsMLP", "InverseDynamicsMLP", "ModelFree", "PlanarArmRegressor",
           "RigidBodyModel", "fit_inertial_parameters"]
