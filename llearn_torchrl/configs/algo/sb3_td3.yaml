# Stable-Baselines3 TD3 (the paper's implementation) on the Gymnasium registration of the env: one system, action in
# [-1, 1], the env's reward. SB3 defaults unless noted. The sample budget is collector.total_frames (env group);
# env.num_envs does not apply. SB3 writes its CSV log under <run dir>/sb3/ and the model as <run dir>/td3.zip.
name: sb3_td3
net_arch: null           # hidden sizes of actor and critics; null = SB3's default (400, 300)
action_noise_sigma: 0.1  # Gaussian exploration noise std in [-1, 1] units (rl-zoo's choice; SB3's default is none)
learning_rate: 1.0e-3    # SB3 default
learning_starts: 100     # random steps before learning (SB3 default)
batch_size: 256          # SB3 default
buffer_size: 1000000     # SB3 default
tau: 0.005               # SB3 default
gamma: 0.99              # SB3 default
train_freq: 1            # env steps between updates (SB3 default)
gradient_steps: 1        # updates per train_freq (SB3 default)
policy_delay: 2          # SB3 default
target_policy_noise: 0.2 # SB3 default
target_noise_clip: 0.5   # SB3 default
checkpoint_every: 10000  # steps between saves of the model and replay buffer (checkpoint_interval > 0); resume=true continues
