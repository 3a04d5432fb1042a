# @package _global_
# The KUKA iiwa 7-DOF of pybullet_data under joint-torque control in PyBullet (llearn_torchrl/envs/urdf.py):
# 240 Hz simulation, 48 Hz control, the URDF's effort limits, joint damping and friction off. Another URDF with the
# same joints: env.kwargs.urdf_path=... (references about the iiwa's nominal pose; see docs/urdf.md for any URDF).
env:
  name: iiwa
  task:
    _target_: llearn_torchrl.envs.registry.IiwaTask
    urdf_path: ${env.kwargs.urdf_path}
  train_trajectory: random_mix  # chosen on held-out validation (docs/results.md, train-family-selection-3)
  validation_trajectory: [validation_sine, validation_move]  # a sine and a point-to-point move, held out of the fit
  test_trajectories: [sine, chirp, spline, lissajous, fast_sine]
  trajectory: sine
  num_envs: 8
  num_workers: 2         # PyBullet steps: one collection process per core
  collection_max_tracking_error: 1.0
  inertia_scale: null
  force_scale: null
  kwargs:
    urdf_path: null      # null = pybullet_data's kuka_iiwa/model.urdf

collector:
  total_frames: 50000
  iterations: 5
