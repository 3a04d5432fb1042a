# MPPI (TorchRL's MPPIPlanner) on a world model learned from the run's own plant steps (llearn_torchrl/baselines/mppi.py,
# docs/world_model.md): world_model=delan plans on the DeLaN, world_model=mlp on a black-box forward MLP (the PETS-like
# peer), with the same planner, data, updates and budget (collector.total_frames). Never the true model.
name: mppi
gains:                   # the planner's feedback prior (eq. 19, no model, with the integral): the gain rule on the
  lambda_rate: 0.5       # constant inertia identified from the excitation phase (as algo=modelfree)
  sliding_rate: 0.5
  integral_damping: 1.0
  mode_quantile: 0.9
build:
  _target_: llearn_torchrl.baselines.mppi.build_mppi
  world_model: delan     # delan | mlp
  iterations: 2          # collect (first: the prior + noise; then the planner + noise), fit on all, validate
  num_envs: 8            # training-reference systems collected side by side
  identification_fraction: 0.04  # share of the budget of open-loop excitation (scales, the prior's gains)
  noise_fraction: 0.05   # std of the Gaussian forces added while collecting, as a share of the limits
  collection_max_tracking_error: 1.0  # a collection episode restarts beyond this error (rad); null = no bound
  updates_per_iteration: 1000
  batch_size: 512
  store_validation: false  # fit on the validation rollouts too (counted either way), as algo.store_validation
  potential_unit: force    # the DeLaN's potential unit (world_model=delan): L-Learning's default (algo.potential_unit)
  model:                 # the DeLaN's (make_model) or the MLP's settings
    hidden_sizes: [64, 64]
    activation: tanh
  optim:
    lr: 0.003
    warmup_updates: 300
    final_lr_fraction: 0.01
  planner:
    horizon: 6           # control steps planned (0.125 s on the arm)
    optim_steps: 2       # MPPI iterations per control step
    num_candidates: 32
    top_k: 8
    temperature: 1.0     # on the normalised return (llearn_torchrl/planning/mppi.py NormalizedReturn)
    action_scale_fraction: 0.07  # force per unit of action (the first samples' std), share of the limits
    integrator: euler    # euler (semi-implicit, 1 model evaluation a step) | rk4
    substeps: 1
    weights: [1.0, 0.01, 0.0001]  # tracking cost: position (1/rad^2), velocity, action
ablations: []
