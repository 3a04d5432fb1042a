# The same controller on the plant's true model: the physical limit of this structure at 48 Hz. Without manual gains
# (controller.Lambda/H) the gain rule runs on the true model (the only row allowed to use it). The tables' oracle row
# is the in-run ablation of each L-Learning run instead (L-Learning's own gains), so rows differ only in the model.
name: oracle
gains:
  lambda_rate: 0.5
  sliding_rate: 0.5
  integral_damping: 1.0
  mode_quantile: 0.9
ablations: []           # no ablation rows (those come with algo=llearn runs)
