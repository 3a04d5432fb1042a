# Slotine-Li adaptive control on the rigid-body regressor (issue 9): u = Y(q, qdot, qdot_r, qddot_r) theta_hat + H s,
# theta_hat' = Gamma Y^T s / (1 + nu tr(Y Gamma Y^T)) + rho P_d (b_d - R_d theta_hat), projected onto the physical set
# every step (llearn_torchrl/baselines/adaptive.py: the normaliser and the composite term are the robustifications
# that keep it on track at 48 Hz). No pre-training: theta_hat(0) = 0 (projected). The gains come from the rule on a
# constant inertia identified by a short excitation (as algo=modelfree), whose samples also give the composite term;
# the adaptation rate is chosen on the validation references. Every plant step (excitation, validation rollouts)
# counts in samples.
name: adaptive
gains:                  # the gain rule on the identified constant inertia (controller.Lambda/H null); no integral
  lambda_rate: 0.5      # term: the adaptation takes its place
  sliding_rate: 0.5
  mode_quantile: 0.9
build:
  _target_: llearn_torchrl.baselines.adaptive.build_adaptive
  identification_fraction: 0.04  # share of collector.total_frames spent on excitation (the constant inertia)
  noise_fraction: 0.15  # excitation force std, as a share of each actuator limit
  num_envs: 8
  rates: [0.01, 0.1, 1.0]  # c of Gamma = c a (mean Y^T Y + delta)^-1 (a: the rule's critically damped integral gain),
                           # each run on the validation references; the best mean RMSE is kept
  stiffness: 1.0        # the normaliser caps the update's stiffness at this share of the critically damped one
                        # (n a), whatever the rate; null = the plain, unnormalised gradient
  prediction_rate: 8.0  # 1/s: the composite term's relaxation of each excited direction towards the excitation's
                        # forces (0 = none); below 1 / control_dt
ablations: []
