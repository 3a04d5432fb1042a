# @package _global_
# A planar n-link arm (llearn_torchrl/envs/planar.py): +env=planar env.n_links=3. Joint 1 from the downward vertical,
# each next joint relative to the previous link; uniform links, the torque limit 1.5x the stretched arm's gravity
# torque at joint 1 unless set. The same default recipe as the arm (no per-plant setting below is tuned).
env:
  name: planar
  n_links: 3
  task:
    _target_: llearn_torchrl.envs.registry.PlanarArmTask
    n_links: ${env.n_links}
    masses: ${env.kwargs.masses}
    lengths: ${env.kwargs.lengths}
    payload: ${env.kwargs.payload}
    friction: ${env.kwargs.friction}
  # protocol=split (names of llearn_torchrl.envs.registry.joint_reference, about the hanging pose)
  train_trajectory: random_mix  # chosen on held-out validation (docs/results.md, train-family-selection-3)
  validation_trajectory: [validation_sine, validation_move]  # a sine and a point-to-point move, held out of the fit
  test_trajectories: [sine, chirp, spline, lissajous, fast_sine]
  trajectory: sine       # protocol=paper and the RL baselines: not supported for this env (no paper settings)
  num_envs: 8
  num_workers: 1
  collection_max_tracking_error: 1.0
  inertia_scale: null
  force_scale: null
  kwargs:                # the plant (forwarded to the task)
    masses: 1.0          # kg per link (scalar or one per link)
    lengths: 0.7         # m per link
    payload: 0.0         # kg at the tip
    friction: 0.0        # viscous joint friction, N m s / rad (scalar or one per joint)

collector:
  total_frames: 10000
  iterations: 5
