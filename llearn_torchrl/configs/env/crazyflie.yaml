# @package _global_
# Crazyflie 2.0 attitude in PyBullet (Table 3): plant constants live in llearn_torchrl/envs/crazyflie.py and the URDF.
env:
  name: crazyflie
  trajectory: step       # step | sine
  num_envs: 8            # drones simulated side by side during collection (one PyBullet client each)
  num_workers: 2         # collection processes (one per core), num_envs / num_workers drones each; 1 = this process
                         # (8 drones: 2 processes collect 1.2-1.4x faster than 1; 4 drones: no gain, see results.md)
  inertia_scale: 1.0e-5  # typical inertia, kg m^2: DeLaN's energy unit (its networks then output O(1) numbers)
  force_scale: 1.0e-3    # typical generalised force, N m: the unit of DeLaNLoss's force error
  kwargs:                # forwarded to CrazyflieEnv
    tilt_compensation: true  # hover thrust / (cos roll cos pitch), capped at 2x
    start_height: 10.0       # m; no ground plane, the drone cannot reach the ground in 10 s
    max_tracking_error: 1.0  # rad: an episode ends (terminated) once any angle is this far from its reference
    # RL baselines only: the reward's attitude / rate scales (rad, rad/s), their weights, and the altitude term
    # (weight, scale in m). SAC step 20k seed 0: with the defaults [0.1, 1] and no bound the reward stayed ~1e-3
    # per step (max 1.2) and nothing was learned; with these, reward 0.9 per step and RMSE 0.165 (docs/baselines.md).
    reward_scales: [0.3, 3.0]
    reward_weights: [1.0, 0.2]
    altitude_reward: [0.2, 0.5]

collector:
  total_frames: 100000
  frames_per_batch: 10000

controller:             # chosen on the oracle by benchmarks/gains.py (docs/results.md, "Controller gains"): RMSE
  Lambda: 30.0          # within 9 % (step) and 34 % (sine) of the grid's best, every grid neighbour within 1.5x of
  H: 6.0e-4             # it, while Lambda * H >= 0.03 breaks down at 48 Hz (50 / 6e-4: sine RMSE 0.013). 25 / 3e-4
  A: null               # (until 2026-12-15) gave 0.055 / 0.00058. A = 1000 moves either figure by under 5 %.
  alpha: [5.0, 0.1, 1.0]

noise:
  sigma_init: [1.0e-3, 1.0e-3, 5.0e-4]  # I_0 per axis, N m (the torque limits are 8.6e-3, 8.6e-3, 3.3e-3)
