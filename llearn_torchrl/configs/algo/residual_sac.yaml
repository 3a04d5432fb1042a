# Residual SAC (issue 9): SAC's action is added to the model-free law, eq. (19) with D = C = G = 0 and no integral
# term (u = H s; the actor carries no state for d_hat), so the policy learns a correction of a stabilising feedback
# instead of the whole force. The law's gains come from the gain rule (gains, below) on the constant inertia
# identified in the excitation phase (identification_fraction of the budget, counted), as algo=modelfree; manual
# controller.Lambda/H override them. Everything else is the levelled SAC of sac.yaml (observation, reward, split
# protocol, validation selection); the action's half range is action_multiple x the half spread of the identified
# model's force along the training reference, about 0.
defaults:
  - sac
  - _self_

name: residual_sac
level: true
gains:                 # the gain rule of algo=modelfree (integral_damping is ignored: no integral term)
  lambda_rate: 0.5
  sliding_rate: 0.5
  integral_damping: null
  mode_quantile: 0.9
build:
  algo: sac
  residual: true
  action_multiple: 1.0 # the residual's half range: the identified feed-forward's spread, once
