# PID baseline (Section IV): one PID per coordinate, u = clip(Kp e + Ki int(e) + Kd de/dt), no feed-forward; the
# gains are found by scipy's differential evolution minimising `metric` on the env's own trajectory, searching
# log10(gain) inside the ranges below. The whole population runs as one batched rollout per generation.
# The sample budget (collector.total_frames) and env.num_envs do not apply: eval.json's `samples` counts the control
# steps the search simulated.
name: pid
metric: rmse           # rmse | itae: the tracking index DE minimises (the same rollout evaluate_tracking scores)
popsize: 10            # DE population = popsize x (3 gains x n_dof): 60 arms, 90 drones side by side
maxiter: 30            # DE generations; arm ~2 s (quintic) / ~4 s (sine), Crazyflie ~3 s per generation here
tol: 1.0e-3            # DE relative convergence tolerance (stops early when the population's costs agree)
mutation: [0.5, 1.0]   # DE differential weight, dithered per generation
recombination: 0.7     # DE crossover probability
threads: 1             # torch threads during the search (many tiny ops: more threads only contend); null = leave
# [low, high] per gain, the same for every coordinate (or one pair per coordinate), low > 0 (log10 search).
# Chosen by experience from each plant's scale; see docs/baselines.md for the reasoning.
search_ranges:
  arm2dof:             # N m / rad, N m / (rad s), N m s / rad; torque limit 30 N m, link inertias ~0.3-2.7 kg m^2
    kp: [1.0, 1.0e4]
    ki: [0.1, 2.0e4]
    kd: [0.01, 500.0]
  crazyflie:           # N m / rad ...; torque limits 8.6e-3 (roll, pitch) / 3.3e-3 (yaw) N m, inertia ~1.4e-5 kg m^2
    kp: [1.0e-4, 1.0]
    ki: [1.0e-5, 1.0]
    kd: [1.0e-6, 1.0e-2]
