# @package _global_
# One Optuna (TPE) sweep of the levelled RL hyper-parameters, scored on the VALIDATION references only (eval.json's
# validation.rmse: the selected actor's mean RMSE on env.validation_trajectory; the test references are scored but
# never read by the sweep). Needs the [sweep] extra (hydra-optuna-sweeper). docs/baselines.md, "Tuning":
#   python -m llearn_torchrl.train +env=arm2dof algo=sac algo.level=true +sweep=rl --multirun
#   python -m llearn_torchrl.train +env=arm2dof algo=residual_sac +sweep=rl --multirun
defaults:
  - override /hydra/sweeper: optuna

objective: validation.rmse  # what train.main returns to the sweeper (minimised)
protocol: split
plot: false
progress: false
threads: 1
collector:
  total_frames: 10000       # every trial's whole sample budget (identification and validation included)

hydra:
  sweeper:
    direction: minimize
    study_name: rl_${env.name}_${algo.name}
    storage: null           # in memory; a sqlite:///... URL keeps the study across sittings
    n_trials: 20
    n_jobs: 1               # trials one after the other: a 2-core machine
    sampler:
      seed: 0
      n_startup_trials: 8   # random trials before TPE models the results
    params:
      algo.lr: tag(log, interval(1e-4, 1e-3))
      algo.batch_size: choice(128, 256, 512)
      algo.tau: choice(0.002, 0.005, 0.01, 0.02)
      algo.build.exploration: choice(0.02, 0.05, 0.1)  # SAC's std floor, TD3's noise
      algo.build.reward_scale: tag(log, interval(0.01, 0.2))
  sweep:
    dir: multirun/sweep_rl/${env.name}_${algo.name}_${now:%Y-%m-%d_%H-%M-%S}
