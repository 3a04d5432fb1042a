# @package _global_
# Crazyflie 2.0 attitude in PyBullet (Table 3): plant constants live in llearn_torchrl/envs/crazyflie.py and the URDF.
env:
  name: crazyflie
  task:                # the system, instantiated by Hydra: a llearn_torchrl.envs.TrackingTask (a YAML of your own
    _target_: llearn_torchrl.envs.registry.make_task  # names your class here, docs/api.md "Your own system")
    name: ${env.name}
    options: ${env.kwargs}
  # protocol=split: the three roles (names of llearn_torchrl.envs.crazyflie.crazyflie_trajectory)
  train_trajectory: random_attitude          # random multi-sine attitudes up to 1 rad, a new member per episode
  validation_trajectory: [validation_attitude]
  test_trajectories: [step, sine, agile_sine, agile_lissajous, agile_yaw]
  # protocol=paper: the one reference trained, selected and scored (step | sine)
  trajectory: step
  num_envs: 8            # drones simulated side by side during collection (one PyBullet client each)
  num_workers: 2         # collection processes (one per core), num_envs / num_workers drones each; 1 = this process
                         # (8 drones: 2 processes collect 1.2x faster end to end, 1.46x in the perf table; 4 drones: no gain)
  collection_max_tracking_error: 1.0  # rad (runaway guard of L-Learning's collection)
  inertia_scale: null    # DeLaN's energy unit, kg m^2; null = estimated in the identification phase
  force_scale: null      # DeLaNLoss's force unit per coordinate, N m; null = estimated likewise
  kwargs:                # forwarded to CrazyflieEnv
    tilt_compensation: true  # hover thrust / (cos roll cos pitch), capped at 2x
    start_height: 10.0       # m; no ground plane, the drone cannot reach the ground in 10 s
    max_tracking_error: 1.0  # rad: an RL episode ends (terminated) once any angle is this far from its reference
    # RL baselines only: the reward's attitude / rate scales (rad, rad/s), their weights, and the altitude term
    # (weight, scale in m). SAC step 20k seed 0: with the defaults [0.1, 1] and no bound the reward stayed ~1e-3
    # per step (max 1.2) and nothing was learned; with these, reward 0.9 per step and RMSE 0.165 (docs/baselines.md).
    reward_scales: [0.3, 3.0]
    reward_weights: [1.0, 0.2]
    altitude_reward: [0.2, 0.5]
  paper:                 # protocol=paper: the settings of the paper's tables
    controller:          # chosen on the oracle by benchmarks/gains.py (docs/results.md, "Controller gains") over the
      Lambda: 30.0       # scored references: the paper-protocol tables only; no integral term (A null)
      H: 6.0e-4
      A: null
      alpha: [5.0, 0.1, 1.0]
    sigma_init: [1.0e-3, 1.0e-3, 5.0e-4]  # I_0 per axis, N m (the torque limits are 8.6e-3, 8.6e-3, 3.3e-3)
    inertia_scale: 1.0e-5
    force_scale: 1.0e-3
    iterations: 10
    updates_per_iteration: 200

collector:
  total_frames: 100000
  iterations: 5
