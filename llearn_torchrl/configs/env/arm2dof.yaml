# @package _global_
# The paper's 2-DOF arm (Table 2): plant constants live in llearn_torchrl/envs/rigid_body.py:TwoLinkArm.
env:
  name: arm2dof
  task:                # the system, instantiated by Hydra: a llearn_torchrl.envs.TrackingTask (a YAML of your own
    _target_: llearn_torchrl.envs.registry.make_task  # names your class here, docs/api.md "Your own system")
    name: ${env.name}
    options: ${env.kwargs}
  # protocol=split: the three roles (names of llearn_torchrl.envs.arm2dof.arm_trajectory), never sharing a reference
  train_trajectory: random_mix  # random multi-sines or point-to-point moves filling their box, a new member per
                                # episode; chosen on held-out validation (docs/results.md, train-family-selection-3)
  validation_trajectory: [validation_sine, validation_move]  # Algorithm 1's E_k test and the model choice: a sine
                       # and a point-to-point move (docs/protocol.md), counted, held out of the fit unless
                       # algo.store_validation
  test_trajectories: [sine, quintic, chirp, spline, lissajous, fast_sine]  # scored only; the first is eval.json's rmse
  # protocol=paper: the one reference trained, selected and scored (sine | quintic), with the settings below
  trajectory: sine
  num_envs: 8          # arms simulated side by side during collection (one batched env)
  num_workers: 1       # collection processes; the batched RK4 is cheaper than a hand-over between processes
  collection_max_tracking_error: 1.0  # rad: a collection episode ends and restarts beyond this error (runaway guard;
                                      # its transitions are dropped and counted); null = no bound
  inertia_scale: null  # DeLaN's energy unit, kg m^2; null = estimated in the identification phase (algo)
  force_scale: null    # DeLaNLoss's force unit per coordinate, N m; null = estimated likewise
  kwargs:              # forwarded to Arm2DOFEnv
    torque_limit: 30.0 # N m per joint
    payload: 0.0       # kg at the tip of link 2 (robustness studies)
    reward_scales: [0.5, 5.0]  # RL baselines only: error scales (rad, rad/s) of the reward's exponentials; SAC sine
                               # 10k seed 0 gave RMSE 0.87 / 0.28 / 0.50 with [0.1, 1] / [0.5, 5] / [1, 10]
                               # (chosen on the sine; on the quintic neither scale comes near the paper at 10k)
  paper:               # protocol=paper: the settings of the paper's tables (chosen by hand, on the scored reference)
    controller:
      Lambda: 20.0
      H: 5.0           # stable at 48 Hz with Lambda 20 (larger H is not)
      A: 0.01
      alpha: [5.0, 0.1, 1.0]
    sigma_init: 5.0    # N m
    inertia_scale: 1.0
    force_scale: 1.0
    iterations: 10     # K of Algorithm 1 (10 collections of 1,000 frames at the paper's budget)
    updates_per_iteration: 200

collector:
  total_frames: 10000  # the sample budget: every plant step (identification, collection, validation rollouts);
                       # protocol=paper: the collected frames only, as in the paper
  iterations: 5        # Algorithm 1's K; each collects (budget - identification) / K - one validation rollout
