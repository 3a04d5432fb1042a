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
