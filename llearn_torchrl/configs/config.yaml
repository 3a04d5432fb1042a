# L-Learning entry point: python -m llearn_torchrl.train +env=arm2dof [overrides]
defaults:
  - algo: llearn
  - logger: csv
  - _self_

seed: 0              # torch / env seed; the same seed on the same machine reproduces eval.json
progress: true       # progress bar on stderr
plot: true           # write tracking.png (Fig. 3 / Fig. 4 style)
threads: 1           # torch intra-op threads (1 is fastest for these small networks on a 2-core machine)
checkpoint_interval: 1  # write state.pt (atomically) every N iterations; 0 = never (baselines: on/off, algo.checkpoint_every sets when)
resume: false        # continue the run in hydra.run.dir from its state.pt (same overrides)

hydra:
  job:
    chdir: false
