# Least-squares rigid-body identification with the kinematics known (issue 9): open-loop excitation on the
# training reference, inertial parameters fitted physically consistent (positive masses, positive-definite
# inertias), then the same eq. (19) controller on the fitted model with the same gain rule as algo=llearn
# (llearn_torchrl/baselines/sysid.py). No true model anywhere; samples = every excitation step.
name: sysid
gains:                  # the gain rule on the fitted model (controller.Lambda/H null), as for the DeLaN
  lambda_rate: 0.5
  sliding_rate: 0.5
  integral_damping: 1.0
  mode_quantile: 0.9
build:
  _target_: llearn_torchrl.baselines.sysid.build_sysid
  identification_fraction: 0.1  # share of collector.total_frames spent on excitation (1.0: the whole budget)
  noise_fraction: 0.15  # excitation force std, as a share of each actuator limit (algo=llearn's I_0)
  num_envs: 8           # systems excited side by side
  fit_iterations: 200   # L-BFGS iterations of the physically consistent refinement
ablations: []
