# @package _global_
# What every Optuna (TPE) sweep of configs/sweep/ shares: one tuning budget, scored on the VALIDATION references only
# (eval.json's validation.rmse: the kept model's or actor's mean RMSE on env.validation_trajectory; the test references
# are scored in every trial's eval.json but never read by the sweep). Needs the [sweep] extra (hydra-optuna-sweeper).
# The sweeps (rl.yaml, llearn.yaml) add their search space; docs/baselines.md, "Tuning".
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
    study_name: ${env.name}_${algo.name}
    storage: null           # in memory; a sqlite:///<abs path>.db URL keeps the study across sittings (a rerun with
                            # the same study_name adds n_trials more; needs SQLAlchemy < 2, pinned by the extra)
    n_trials: 20
    n_jobs: 1               # trials one after the other: a 2-core machine
    sampler:
      seed: 0
      n_startup_trials: 8   # random trials before TPE models the results
  sweep:
    dir: multirun/sweep/${env.name}_${algo.name}_${now:%Y-%m-%d_%H-%M-%S}
