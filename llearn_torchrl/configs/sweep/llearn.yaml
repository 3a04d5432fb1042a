# @package _global_
# L-Learning's settings, on the same budget as the RL sweep (base.yaml: 20 trials of 10k plant steps, the validation
# objective): the learning rate, the updates per round, the exploration noise and the gain rule's two rates.
#   python -m llearn_torchrl.train +env=arm2dof algo=llearn +sweep=llearn --multirun
defaults:
  - base

algo:
  ablations: []             # the ablation rows are test-side figures: a trial does not need them

hydra:
  sweeper:
    params:
      algo.optim.lr: tag(log, interval(1e-3, 3e-2))
      algo.updates_per_iteration: choice(500, 1000, 2000)
      algo.noise_fraction: tag(log, interval(0.05, 0.3))
      algo.gains.lambda_rate: interval(0.25, 1.0)
      algo.gains.sliding_rate: interval(0.25, 1.0)
