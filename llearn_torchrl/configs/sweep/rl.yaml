# @package _global_
# The levelled RL hyper-parameters and the reward scale (base.yaml: the budget and the validation objective):
#   python -m llearn_torchrl.train +env=arm2dof algo=sac algo.level=true +sweep=rl --multirun
#   python -m llearn_torchrl.train +env=arm2dof algo=residual_sac +sweep=rl --multirun
defaults:
  - base

hydra:
  sweeper:
    params:
      algo.lr: tag(log, interval(1e-4, 1e-3))
      algo.batch_size: choice(128, 256, 512)
      algo.tau: choice(0.002, 0.005, 0.01, 0.02)
      algo.build.exploration: choice(0.02, 0.05, 0.1)  # SAC's std floor, TD3's noise
      algo.build.reward_scale: tag(log, interval(0.01, 0.2))
