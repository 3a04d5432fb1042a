# L-Learning (Algorithm 1): DeLaN + Lyapunov controller + annealed noise.
name: llearn
model:                   # DeLaN, eq. (9)
  hidden_sizes: [64, 64]
  activation: softplus   # softplus | tanh
  epsilon: 0.001         # tau of the paper: D = R R^T + tau I
loss:                    # DeLaNLoss, eq. (12)
  method: structured     # structured | hessian (same value; hessian is eq. 11 literally via torch.func)
  acceleration: finite_difference  # finite_difference | simulator (labelled ablation)
  loss_function: l2      # l2 (eq. 12) | mse
optim:
  lr: 0.001
  weight_decay: 0.0
  grad_clip: null
buffer_size: 1000000     # replay buffer capacity (transitions)
batch_size: 512
updates_per_iteration: 300
e_min: 0.0               # E_min of Algorithm 1: stop once the tracking RMSE is below it (0 = never)
