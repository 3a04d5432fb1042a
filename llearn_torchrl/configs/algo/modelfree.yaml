# The model-free ablation as a run of its own: eq. (19) with D = C = G = 0, i.e. u = H s + d_hat. Without manual
# gains (controller.Lambda/H) the gain rule runs on the constant diagonal inertia identified from an excitation
# phase of identification_fraction of the budget (counted in samples): no true model anywhere.
name: modelfree
gains:
  lambda_rate: 0.5
  sliding_rate: 0.5
  integral_damping: 1.0
  mode_quantile: 0.9
noise_fraction: 0.15
identification_fraction: 0.04
ablations: []           # no ablation rows (those come with algo=llearn runs)
