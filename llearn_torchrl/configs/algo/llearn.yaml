# L-Learning (Algorithm 1): DeLaN + Lyapunov controller + annealed noise.
name: llearn
model:                   # DeLaN, eq. (9)
  hidden_sizes: [64, 64]
  activation: tanh       # tanh | softplus (tanh: cheaper, trained as well or better on the arm)
  epsilon: 0.001         # tau of the paper: D = R R^T + tau I
  diagonal_shift: 1.0    # added to R's raw diagonal before the softplus: D starts at a sensible scale
  diagonal_min: 0.1      # lower bound of R's diagonal: keeps D away from the R -> 0 saddle of R R^T
loss:                    # DeLaNLoss, eq. (12)
  method: structured     # structured | hessian (same value; hessian is eq. 11 literally via torch.func)
  acceleration: finite_difference  # finite_difference | simulator (labelled ablation)
  loss_function: l2      # l2 (eq. 12) | mse
optim:
  lr: 0.003
  warmup_updates: 300    # linear warm-up of the learning rate (the first updates see large force errors)
  final_lr_fraction: 0.01  # cosine decay to this fraction of lr over all updates (1 = constant)
  weight_decay: 0.0
  grad_clip: null
buffer_size: 1000000     # replay buffer capacity (transitions)
batch_size: 512
updates_per_iteration: 200
e_min: 0.0               # E_min of Algorithm 1: stop once the tracking RMSE is below it (0 = never)
