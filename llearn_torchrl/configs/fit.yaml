# Offline DeLaN fit from a robot's logs: python -m llearn_torchrl.fit data=PATH [overrides] (docs/data.md)
data: ???              # a .npz or .csv dataset (format version 1, docs/data.md); relative to the working directory
test_episodes: null    # held-out episodes, ids or names, e.g. [3, 7] or [pick_a]; null = a random test_fraction of them
test_fraction: 0.2     # share of the episodes held out when test_episodes is null (drawn with seed)
seed: 0                # split, initial weights and batches
threads: 1             # torch intra-op threads (1 is fastest for these small networks on a 2-core machine)
progress: true         # progress bar on stderr
plot: true             # write fit.png
log_every: 100         # record the loss in model.pt's history every N updates

updates: 5000          # Adam steps
batch_size: 512        # samples per step, drawn uniformly from the training episodes
method: structured     # structured | hessian (same value; hessian is eq. 11 literally via torch.func, ~6x slower)
loss_function: l2      # l2 (eq. 12) | mse
acceleration: auto     # auto (the log's qddot when it has one, else estimated) | given | estimated

derivatives:           # Savitzky-Golay estimate of qddot (and of qdot when absent), per episode
  window: 9            # samples per local fit (odd); spans window * dt seconds
  polyorder: 4         # degree of the local polynomial (>= 2 when qdot is estimated from q too)
  smooth_velocities: false  # re-estimate qdot from q even where logged (noisy velocity logs)
  time_tolerance: 0.01 # allowed relative deviation of a time step from its episode's median step
  trim: true           # drop each episode's first and last window // 2 samples (off-centre estimates) from train and test

model:                 # DeLaN, eq. (9); the defaults of configs/algo/llearn.yaml
  hidden_sizes: [64, 64]
  activation: tanh
  angular: null        # which coordinates are angles; null = the dataset's metadata.angular, else all true
  epsilon: 0.001
  diagonal_shift: 1.0
  diagonal_min: 0.1
  energy_scale: null   # typical inertia (DeLaN's energy unit); null = estimated from the data (fit.estimate_scales)
  learn_energy_scale: false  # learn a factor on that unit (DeLaN's docstring)
  potential_unit: force   # the potential's unit: force (the typical force, as algo.potential_unit) | energy (eq. 9's)

force_scale: null      # per-coordinate unit of the loss's force error; null = RMS of tau per coordinate

optim:
  lr: 0.003
  warmup_updates: null # linear warm-up; null = min(300, updates / 10)
  final_lr_fraction: 0.01  # cosine decay to this fraction of lr (1 = constant)
  weight_decay: 0.0
  grad_clip: null

hydra:
  job:
    chdir: false
