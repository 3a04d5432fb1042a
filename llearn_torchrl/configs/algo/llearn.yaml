# L-Learning (Algorithm 1): DeLaN + Lyapunov controller + annealed noise.
name: llearn
model:                   # DeLaN, eq. (9)
  hidden_sizes: [64, 64]
  activation: tanh       # tanh | softplus (tanh: cheaper, trained as well or better on the arm)
  epsilon: 0.001         # tau of the paper: D = R R^T + tau I
  diagonal_shift: 1.0    # added to R's raw diagonal before the softplus: D starts at a sensible scale
  diagonal_min: 0.1      # lower bound of R's diagonal: keeps D away from the R -> 0 saddle of R R^T
  learn_energy_scale: false  # learn a factor on the identified energy unit (DeLaN's docstring)
  potential_basis: auto  # null (eq. 9's network) | multilinear (plus w^T (x)_i (1, cos q_i, sin q_i): DeLaN's docstring)
                         # | chain (plus u^T M_1(q_1) ... M_n(q_n) v, cores affine in (cos q_k, sin q_k)) | auto
                         # (multilinear up to basis_max_functions functions, large_basis above; chosen on
                         # validation, unused seeds: docs/results.md, potential-basis-auto-selection)
  basis_max_functions: 243  # the largest multilinear basis auto builds (3^5: a 5-link arm; the iiwa's 2,187 get
                            # large_basis). 27 (the 5-link arm on the chain) chosen on seeds 21-23
                            # (potential-chain-selection: 0.996), then rejected on 21-26 (docs/results.md,
                            # potential-chain-confirmation: the 5-link arm 1.237, over the 1.05 guard)
  potential_network: true  # eq. (9)'s potential network beside the basis: true | false (the basis alone) | auto
                           # (the network only where no basis is built or the identification dropped it). auto
                           # rejected on validation, unused seeds (docs/results.md, potential-network-selection:
                           # the iiwa 1.102 over the 1.05 guard)
  basis_scale: 1.0       # the factor on the basis's w^T phi: a number | fan_in (1 / sqrt(number of basis functions))
  large_basis_scale: 1.0  # auto above basis_max_functions: null = no basis | a number or fan_in = large_basis at that
                          # scale (the iiwa: 7 angles; DeLaN's docstring)
  large_basis: chain     # what auto builds there: multilinear (3^n functions: 2,187 on the iiwa, rejected on
                         # validation, large-basis-scale-selection) | chain (535 weights on the iiwa; chain at 1.0
                         # chosen on validation, unused seeds: docs/results.md, large-basis-chain-selection: 0.568)
  chain_rank: 5          # the chain basis's core size r (5 holds any serial chain's gravity potential exactly)
  inertia_basis: auto    # null (D-hat = R R^T + eps I, eq. 13) | multilinear (plus F^T F, F(q) = sum_f phi_f(q) W_f on
                         # the multilinear basis: any serial chain's mass matrix exactly; DeLaN's docstring) | auto
                         # (multilinear up to inertia_max_functions functions, large_inertia_basis above). auto
                         # chosen on validation, unused seeds (docs/results.md, inertia-basis-selection: 0.960)
  inertia_rows: null     # F's rows (null: 3 n; the chain's are n x inertia_rank)
  large_inertia_basis: chain  # what auto builds above inertia_max_functions: null (none) | chain (F q-dot = the
                              # links' body velocities V_k = X_k(q_k) V_{k-1} + b_k q-dot_k, each times S_k: a
                              # serial chain's kinetic energy exactly at inertia_rank 6; DeLaN's docstring)
  inertia_rank: 6        # the chain inertia basis's body-velocity size r (6: spatial; 3 holds a planar chain)
  inertia_max_functions: 27  # the largest multilinear inertia basis auto builds (null: basis_max_functions), so
                             # the 2-DOF arm, the Crazyflie and the 3-link arm get the multilinear basis and the
                             # 5-link arm and the iiwa the chain. 27 with chain chosen on validation, unused seeds
                             # (docs/results.md, inertia-chain-selection: 0.867)
loss:                    # DeLaNLoss, eq. (12)
  method: structured     # structured (forward-mode torch.func Jacobians, Christoffel symbols) | hessian (eq. 11
                         # literally: torch.func Hessians of L); the tests prove both give the same value
  acceleration: finite_difference  # finite_difference | simulator (labelled ablation)
  loss_function: l2      # l2 (eq. 12) | mse
  compile: auto          # torch.compile the loss and its backward pass: true | false | a backend's name | auto
                         # (where the run plans at least trainers.factories.COMPILE_MIN_UPDATES updates; the cost and
                         # the saving: docs/performance.md). Falls back to eager, with a warning, where it fails
optim:
  lr: 0.01               # Adam; chosen on validation, unused seeds, with the fit tolerance (docs/results.md,
                         # lr-tolerance-selection; 0.003 before, kept by lr-selection under a fixed update count)
  warmup_updates: 300    # linear warm-up of the learning rate (the first updates see large force errors)
  final_lr_fraction: 0.01  # cosine decay to this fraction of lr over all updates (1 = constant)
  weight_decay: 0.0
  grad_clip: null
buffer_size: 1000000     # replay buffer capacity (transitions)
batch_size: 512
updates_per_iteration: 1000
fit_tolerance: 0.05      # fit to a tolerance, a relative force error (RMS error / RMS force): while a round's fit is
max_update_chunks: 4     # above it, up to this many chunks of updates_per_iteration in all, the extras at the rate
                         # the schedule reached (null: one chunk, a fixed count). Chosen on validation, unused seeds
                         # (docs/results.md, fit-tolerance-selection)
refit: fallback          # how each round's fit starts: continue (the last weights, one lr schedule over the run,
                         # Algorithm 1) | restart (the last weights, the schedule again) | reset (the initial weights,
                         # a fresh optimiser and schedule: every round fits all the data so far from scratch); with
                         # restart / reset the schedule spans a round's max_update_chunks x updates_per_iteration |
                         # fallback (continue; a round still short of fit_tolerance after its chunks fits again
                         # from the initial weights, as reset would, and keeps the better fit of the two). fallback
                         # chosen on validation, unused seeds (docs/results.md, refit-fallback-selection: 0.748)
e_min: 0.0               # E_min of Algorithm 1: stop once the validation RMSE is below it (0 = never)
select_by: rmse          # the model kept: best validation rmse | itae (mean over the validation references) | last
store_validation: false  # fit on the validation rollouts too (counted either way). false: the validation references
                         # stay held out, as in Algorithm 1, where the E_k test's rollout is not added to M; true fits
                         # on them, and the model kept is then chosen on references it was trained on
gains:                   # protocol=split, controller.Lambda/H null: the gain rule (llearn_torchrl/modules/gains.py),
  lambda_rate: 0.5       # re-derived from the learned model after every update round. Lambda = lambda_rate / dt
  sliding_rate: 0.5      # H = h mean(D-hat), h such that the fastest sliding mode's rate is sliding_rate / dt
  integral_damping: 1.0  # A^-1 = c H mean(D-hat)^-1 H / 4 (c = 1: critically damped); null = no integral term
  mode_quantile: 0.9     # the fastest mode is held at sliding_rate / dt on 90 % of the workspace's states (1 = all:
                         # on the Crazyflie's 1 rad attitudes that softened H 4x and raised the validation RMSE from
                         # 0.0019 to 0.0029, seed 0; 0.5 let half the states exceed it)
noise_fraction: 0.15     # I_0 = this share of each actuator limit (noise.sigma_init null)
noise_shape: inertia     # force: N(0, I_0^2) on the force (Algorithm 1) | inertia: D-hat(q) N(0, I_0^2), I_0 an
                         # acceleration re-derived from the learned model after every update round so that no joint's
                         # force noise exceeds noise_fraction of its limit (modules/exploration.py); the
                         # identification phase excites with force noise either way. inertia with potential_unit=force
                         # chosen on validation, unused seeds (docs/results.md, potential-unit-inertia-selection: 0.814)
potential_unit: force    # the DeLaN's potential unit, set by the identification: energy (eq. 9's one unit for both
                         # energies) | force (the identified typical force: DeLaN's potential_scale)
inertia_fit: forward     # the identification's constant-inertia fit behind the energy unit: forward (force on
                         # acceleration) | inverse (acceleration on force: the excitation's forces are independent of
                         # the state, so no attenuation; trainers.estimate_scales)
inertia_prior: auto      # start the DeLaN's mass matrix from a fitted constant inertia (DeLaN.inertia_prior), where
                         # it is positive definite (scales.inertia_prior_set): true (inertia_fit's fit) | forward |
                         # inverse (that fit, whatever the unit's) | auto (the inverse fit, only where its inertia
                         # scale is above inertia_prior_ratio x the forward fit's: little of the excitation's
                         # acceleration came from the force) | null (none). auto chosen on validation, unused seeds
                         # (docs/results.md, inertia-prior-auto-selection: 0.991; it fires on the 5-link arm only)
inertia_prior_ratio: 3.5 # auto's threshold (inverse over forward scale)
basis_min_share: 0.12    # model.potential_basis=auto keeps its basis only where the identification's gravity-like
                         # force is at least this share of the applied force on some coordinate (scales.potential_share;
                         # null = no check): on seeds 0-2 and 15-17, 1.7-2.2 on the 2-DOF arm, 0.36-0.56 on 3
                         # links, 0.20-0.28 on 5, 0.07-0.09 on the Crazyflie, which has no potential (docs/results.md,
                         # potential-share); chosen on validation, unused seeds (potential-basis-gate-selection: 0.994)
keep_identification: true  # the identification's open-loop transitions stay in the replay buffer for every round's
                           # fit | false: they fit the identification round only (LLearningTrainer's docstring)
final_fit:                # after the last collection, fit the selected model further on the whole buffer, on a
  updates: null           # schedule of its own (warm-up and cosine, optim's), validated and kept where better
  chunks: 24              # (LLearningTrainer's docstring). updates: a count (0 = none); null = chunks x
  lr: 0.003               # updates_per_iteration. lr null = optim.lr. Its validation counts. 24 chunks (24,000
                          # updates) at 0.003 chosen on validation, seeds 21-23, on the inertia-basis default
                          # (docs/results.md, final-fit-ibasis-selection; rejected on the default before it)
identification_fraction: 0.04  # share of the budget spent on open-loop excitation before iteration 1, which sets
                               # the energy and force scales (env.inertia_scale / force_scale null)
ablations: [oracle, modelfree, untrained, mlp]  # scored on the test references with L-Learning's final gains
