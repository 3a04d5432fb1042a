# Weights & Biases, offline by default: no account or network needed (sync later with `wandb sync`).
type: wandb
project: llearn-torchrl
offline: true
