# TD3 with TorchRL's TD3Loss (defaults of TorchRL's sota-implementations/td3). Same observation, action ([-1, 1]
# scaled generalised force; Crazyflie: Euler-coordinate torques mixed around hover by the env) and reward as sac.yaml.
# The sample budget is collector.total_frames (env group), collected by env.num_envs systems side by side.
name: td3
frames_per_batch: 200      # control steps per collection (a multiple of env.num_envs); updates follow each batch
init_random_frames: 1000   # uniform random actions before the first update (sota: 25000, SB3: 100)
utd_ratio: 1.0             # critic updates per collected frame
batch_size: 256            # transitions per gradient update
buffer_size: 1000000       # replay capacity (uniform sampling)
checkpoint_every: 10000    # frames between saves of state.pt, and after the last batch (checkpoint_interval > 0)
eval_interval: 0           # frames between logged deterministic tracking tests (0 = only the final one)
hidden_sizes: [256, 256]   # MLP hidden layers of the actor and of each of the two Q nets
activation: relu           # relu | tanh | elu
lr: 3.0e-4                 # Adam learning rate (actor and critics)
gamma: 0.99                # discount per control step (1/48 s: a ~2 s horizon)
tau: 0.005                 # soft target update rate (polyak 0.995)
policy_noise: 0.2          # target policy smoothing noise std, in [-1, 1] action units
noise_clip: 0.5            # clip of the smoothing noise
policy_delay: 2            # critic updates per actor (and target) update
exploration_noise: 0.1     # Gaussian exploration noise std during collection, in [-1, 1] action units (constant)
loss_function: l2          # critic regression loss: l2 | smooth_l1 | l1
grad_clip: null            # max gradient norm, or null
# ---- the levelled setting (docs/baselines.md, "Levelled RL"): algo.level=true trains under protocol=split through
# algo.build with the agent settings above (see sac.yaml for the fields); level=false is the paper-protocol run.
level: false
build:
  _target_: llearn_torchrl.baselines.levelled.build_rl
  algo: ${algo.name}
  residual: false
  agent: {hidden_sizes: "${algo.hidden_sizes}", activation: "${algo.activation}", lr: "${algo.lr}", gamma: "${algo.gamma}",
          tau: "${algo.tau}", policy_noise: "${algo.policy_noise}", noise_clip: "${algo.noise_clip}",
          policy_delay: "${algo.policy_delay}", loss_function: "${algo.loss_function}", grad_clip: "${algo.grad_clip}"}
  exploration: 0.05        # the exploration noise's std, in units of the sized half range
  num_envs: ${env.num_envs}
  frames_per_batch: ${algo.frames_per_batch}
  init_random_frames: ${algo.init_random_frames}
  utd_ratio: ${algo.utd_ratio}
  batch_size: ${algo.batch_size}
  buffer_size: ${algo.buffer_size}
  checkpoint_every: ${algo.checkpoint_every}
  validations: 5
  identification_fraction: 0.04
  noise_fraction: 0.15
  lookahead: 5
  lookahead_stride: 2
  reward: log
  reward_scale: 0.05
  velocity_weight: 0.0
  action_multiple: 2.0
  collection_kwargs:
    max_tracking_error: ${oc.select:env.collection_max_tracking_error,null}
  resume: ${resume}
  progress: ${progress}
