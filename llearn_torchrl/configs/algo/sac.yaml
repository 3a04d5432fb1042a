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
