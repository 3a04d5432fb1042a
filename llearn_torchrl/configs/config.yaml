# L-Learning entry point: python -m llearn_torchrl.train +env=arm2dof [overrides]
defaults:
  - algo: llearn
  - logger: csv
  - _self_

seed: 0              # torch / env seed; the same seed on the same machine reproduces eval.json
protocol: split      # split: train / validation / test references never mixed, gains from the learned model, every
                     # plant step counted (docs/protocol.md) | paper: the paper's tables (one reference for all three)
progress: true       # progress bar on stderr
plot: true           # write tracking.png (Fig. 3 / Fig. 4 style) and tracking_test.png
threads: 1           # torch intra-op threads (1 is fastest for these small networks on a 2-core machine)
device: cpu          # cpu | cuda | auto (cuda where torch.cuda.is_available(), else cpu): the DeLaN, its loss, the
                     # controller, the replay buffer and the torch plants (arm2dof, planar) train there; PyBullet
                     # plants (crazyflie, iiwa) simulate on the CPU and hand their observations over. Scoring,
                     # ablations and reports run on the CPU afterwards.
checkpoint_interval: 1  # write state.pt (atomically) every N iterations; 0 = never (baselines: on/off, algo.checkpoint_every sets when)
resume: false        # continue the run in hydra.run.dir from its state.pt (same overrides)
save_dataset: false  # write dataset.npz in the format of docs/data.md: every plant step of an L-Learning run, the
                     # test rollouts of an oracle or model-free run (the baselines write none)

controller:          # eq. (19). Lambda and H null: the gain rule (algo.gains) on the learned model; set both (and A)
  Lambda: null       # to fix them by hand. protocol=paper uses env.paper.controller instead.
  H: null
  A: null            # with manual gains: the integral gain of eq. (17) (d_hat' = -alpha d_hat + A^-1 s); null = off
  alpha: [5.0, 0.1, 1.0]  # leakage alpha(t) = a_end + (a_0 - a_end) exp(-t / tau), t = time since the episode began

noise:
  sigma_init: null   # I_0 of Algorithm 1 (scalar or one per coordinate); null = algo.noise_fraction of the limits

hydra:
  job:
    chdir: false
