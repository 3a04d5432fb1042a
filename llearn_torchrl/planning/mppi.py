r"""TorchRL's ``MPPIPlanner`` on a :class:`~llearn_torchrl.planning.LagrangianWorldModel`, as a plant policy.

Every control step the policy reads the plant's observation, starts the world model there (batched: one start
per plant system, ``num_candidates`` imagined rollouts each), lets the planner optimise the action sequence over
``planning_horizon`` steps of the tracking cost, and applies the first action's force. Model-predictive path
integral control (Williams et al., 2015): the next mean is the average of the ``top_k`` best candidates weighted by
:math:`\exp(\lambda^{-1} A)`, the advantage :math:`A` being each candidate's return here.
"""
from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import nn
from torchrl.modules.planners import MPPIPlanner

from llearn_torchrl.planning.world_model import LagrangianWorldModel

_OBSERVED = ("q", "qdot", "q_ref", "qdot_ref", "qddot_ref", "time")


class NormalizedReturn(nn.Module):
    r"""The planner's advantage: each candidate's return relative to the best one, in units of their spread.

    :math:`A_i = (R_i - \max_j R_j) / \mathrm{std}_j(R_j)`, :math:`R_i = \sum_t r_{i,t}`: the weights
    :math:`\exp(A_i / \lambda)` then never all underflow (the best weighs 1), and ``MPPIPlanner``'s temperature
    (which multiplies :math:`A`: :math:`1/\lambda`) is free of the cost's units, so one value serves an arm (errors
    of 1e-2 rad) and a drone (1e-3 rad) alike.
    Writes ``advantage`` (``[..., candidates, T, 1]``) as ``MPPIPlanner`` expects.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> td = TensorDict({"next": {"reward": torch.tensor([[[-1.0]], [[-3.0]]])}}, batch_size=[2, 1])
        >>> NormalizedReturn()(td)["advantage"].flatten()
        tensor([ 0.0000, -1.4142])
    """

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        reward = tensordict.get(("next", "reward"))  # [*B, K, T, 1]
        ret = reward.sum(-2, keepdim=True)
        spread = ret.std(-3, keepdim=True).clamp_min(1e-12)
        tensordict.set("advantage", ((ret - ret.amax(-3, keepdim=True)) / spread).expand_as(reward))
        return tensordict


class MPPIPolicy(TensorDictModuleBase):
    r"""Model-predictive control of a tracking plant with TorchRL's ``MPPIPlanner`` on a world model.

    Reads the plant's ``q``, ``qdot``, ``q_ref``, ``qdot_ref``, ``qddot_ref``, ``time`` (any batch), writes
    ``action``: the force of the planned first action (:meth:`TrackingDynamics.force
    <llearn_torchrl.planning.TrackingDynamics.force>`), within the plant's limits. The reference ahead is
    the world model's preview, extrapolated from the reference now (the information eq. (19) has, no more).

    The persistent part of the force: ``MPPIPlanner`` starts every plan from a zero-mean, unit-variance action
    sequence whose mean shrinks towards the best few candidates, so a plan reaches a few ``action_scale`` from the
    prior and no further (on the arm, about half the gravity load of a 1 rad pose). When the world model's prior
    has the integral term of eq. (17) (a :class:`~llearn_torchrl.modules.LyapunovController` with ``A``), the
    policy runs that integral on the plant, :math:`\hat d \leftarrow \hat d + \Delta t(-\alpha(t) \hat d +
    A^{-1} s)` (eq. 20, per system, restarted where an episode starts: ``time`` 0), and hands it to each plan as
    ``u_nominal``, held over the horizon: the slow bias is the integral's, the transient the planner's.

    Args:
        world_model: the :class:`~llearn_torchrl.planning.LagrangianWorldModel` to plan on.
        planning_horizon: control steps planned (default: the world model's preview length).
        optim_steps: MPPI iterations per control step.
        num_candidates: action sequences sampled per iteration.
        top_k: candidates averaged into the next mean.
        temperature: the inverse of MPPI's :math:`\lambda` on :class:`NormalizedReturn`'s advantage.

    Examples:
        >>> import torch
        >>> from llearn_torchrl.envs import Arm2DOFEnv, SineTrajectory, TwoLinkArm
        >>> from llearn_torchrl.planning import LagrangianWorldModel
        >>> plant = Arm2DOFEnv(SineTrajectory(0.2, 1.0, duration=0.25, n_dof=2), batch_size=2)
        >>> world = LagrangianWorldModel(TwoLinkArm(), control_dt=plant.control_dt, action_low=-30,
        ...                              action_high=30, horizon=4, action_scale=5.0)
        >>> policy = MPPIPolicy(world, num_candidates=32, top_k=4, optim_steps=2)
        >>> rollout = plant.rollout(12, policy)
        >>> rollout["action"].shape, bool((rollout["action"].abs() <= 30).all())
        (torch.Size([2, 12, 2]), True)
    """

    in_keys = list(_OBSERVED)
    out_keys = ["action"]

    def __init__(self, world_model: LagrangianWorldModel, *, planning_horizon: int | None = None,
                 optim_steps: int = 3, num_candidates: int = 64, top_k: int = 8, temperature: float = 1.0) -> None:
        super().__init__()
        horizon = world_model.horizon if planning_horizon is None else int(planning_horizon)
        if not 1 <= horizon <= world_model.horizon:
            raise ValueError(f"MPPIPolicy: planning_horizon must be in [1, {world_model.horizon}] (the world model's "
                             f"preview), got {horizon}.")
        if not 1 <= top_k <= num_candidates or optim_steps < 1:
            raise ValueError(f"MPPIPolicy: expected 1 <= top_k <= num_candidates and optim_steps >= 1, got top_k={top_k}, "
                             f"num_candidates={num_candidates}, optim_steps={optim_steps}.")
        self.world_model = world_model
        self._nominal: torch.Tensor | None = None
        self.planner = MPPIPlanner(world_model, NormalizedReturn(), temperature=temperature, planning_horizon=horizon,
                                   optim_steps=optim_steps, num_candidates=num_candidates, top_k=top_k)

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        observed = tensordict.select(*_OBSERVED)
        q = observed.get("q")
        if self._nominal is None or self._nominal.shape != q.shape:
            self._nominal = torch.zeros_like(q)
        dynamics, time = self.world_model.dynamics, observed.get("time")
        nominal = torch.where(time < 0.5 * dynamics.control_dt, torch.zeros_like(q), self._nominal)
        start = self.world_model.reset(observed.set("u_nominal", nominal))
        action = self.planner.planning(start)
        prior = dynamics.prior
        if prior is not None and getattr(prior, "use_integral", False):
            sliding = prior.control(*(observed.get(k) for k in _OBSERVED[:5]))[1]
            self._nominal = prior.integral_update(nominal, sliding, time)
        tensordict.set("action", dynamics.force(start, action))
        return tensordict


__all__ = ["MPPIPolicy", "NormalizedReturn"]
