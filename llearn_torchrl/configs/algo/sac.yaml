# SAC with TorchRL's SACLoss (defaults of TorchRL's sota-implementations/sac). Observation = the env's `observation`
# (q, qdot, q_ref - q, qdot_ref - qdot, t / T); action = generalised force scaled to [-1, 1] (the actuator limits;
# on the Crazyflie the Euler-coordinate torques, mixed around the hover thrust into rotor forces by the env);
# reward = the env's weighted exponentials of negative squared tracking errors (env.kwargs.reward_scales / _weights).
# The sample budget is collector.total_frames (env group), collected by env.num_envs systems side by side.
name: sac
frames_per_batch: 200      # control steps per collection (a multiple of env.num_envs); updates follow each batch
init_random_frames: 1000   # uniform random actions before the first update (sota: 25000, SB3: 100)
utd_ratio: 1.0             # gradient updates per collected frame (SB3's train_freq=1, gradient_steps=1)
batch_size: 256            # transitions per gradient update
buffer_size: 1000000       # replay capacity (uniform sampling)
checkpoint_every: 10000    # frames between saves of state.pt, and after the last batch (checkpoint_interval > 0)
eval_interval: 0           # frames between logged deterministic tracking tests (0 = only the final one)
hidden_sizes: [256, 256]   # MLP hidden layers of the actor and of each of the two Q nets
activation: relu           # relu | tanh | elu
lr: 3.0e-4                 # Adam learning rate (actor, critics, temperature)
gamma: 0.99                # discount per control step (1/48 s: a ~2 s horizon)
tau: 0.005                 # soft target update rate (polyak 0.995)
alpha_init: 1.0            # initial entropy temperature (learned; target entropy = -action dims)
loss_function: l2          # critic regression loss: l2 | smooth_l1 | l1
default_policy_scale: 1.0  # actor std at zero pre-activation (biased softplus)
scale_lb: 0.1              # lower bound on the actor std (in [-1, 1] action units)
grad_clip: null            # max gradient norm, or null
# ---- the levelled setting (docs/baselines.md, "Levelled RL"): algo.level=true trains under protocol=split (train
# on env.train_trajectory, select on env.validation_trajectory, score on env.test_trajectories, every plant step
# counted) through algo.build, with the agent settings above; level=false (the default) is the paper-protocol run
# of docs/results.md's tables, unchanged.
level: false
build:
  _target_: llearn_torchrl.baselines.levelled.build_rl
  algo: ${algo.name}
  residual: false
  agent: {hidden_sizes: "${algo.hidden_sizes}", activation: "${algo.activation}", lr: "${algo.lr}", gamma: "${algo.gamma}",
          tau: "${algo.tau}", alpha_init: "${algo.alpha_init}", loss_function: "${algo.loss_function}",
          default_policy_scale: "${algo.default_policy_scale}", grad_clip: "${algo.grad_clip}"}
  exploration: 0.05        # the actor's std floor (SAC's scale_lb; TD3: its exploration noise), in units of the
                           # sized half range (action_multiple below), not of the actuator limits
  num_envs: ${env.num_envs}
  frames_per_batch: ${algo.frames_per_batch}
  init_random_frames: ${algo.init_random_frames}
  utd_ratio: ${algo.utd_ratio}
  batch_size: ${algo.batch_size}
  buffer_size: ${algo.buffer_size}
  checkpoint_every: ${algo.checkpoint_every}
  validations: 5           # validation-suite rollouts (evenly spaced, the last at the end); the best actor is kept
  identification_fraction: 0.04  # of the budget: Gaussian-force excitation for the action range (as algo=modelfree)
  noise_fraction: 0.15     # the excitation's std, a fraction of the actuator limits
  lookahead: 5             # future reference points in the observation ...
  lookahead_stride: 2      # ... every this many control steps (5 x 2 = 10 steps ahead, 0.21 s on the arm)
  reward: log              # log: -mean log(1 + |e| / reward_scale) | abs: -mean |e| / reward_scale (unbounded: a
                           # first 50k run's random warm-up spun the arm to ~14 rad errors, rewards ~-300 per step)
  reward_scale: 0.05       # the error unit (rad), also the observation's error scale
  velocity_weight: 0.0     # weight of the same term on the velocity error (0: the scored position error only)
  action_multiple: 2.0     # action half range = this x the half spread of the identified model's force along the
                           # training reference (clipped to the actuator limits)
  collection_kwargs:       # env options of the training and identification envs: an episode ends (terminated, its
                           # reward / (1 - gamma)) beyond env.collection_max_tracking_error, as L-Learning's collection
    max_tracking_error: ${oc.select:env.collection_max_tracking_error,null}
  resume: ${resume}
  progress: ${progress}
