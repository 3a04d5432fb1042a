# @package _global_
# The paper's 2-DOF arm (Table 2): plant constants live in llearn_torchrl/envs/rigid_body.py:TwoLinkArm.
env:
  name: arm2dof
  trajectory: sine     # sine | quintic
  num_envs: 8          # arms simulated side by side during collection (one batched env)
  num_workers: 1       # collection processes; the batched RK4 is cheaper than a hand-over between processes
  inertia_scale: 1.0   # typical inertia, kg m^2: DeLaN's energy unit (its networks then output O(1) numbers)
  force_scale: 1.0     # typical generalised force, N m: the unit of DeLaNLoss's force error
  kwargs:              # forwarded to Arm2DOFEnv
    torque_limit: 30.0 # N m per joint
    payload: 0.0       # kg at the tip of link 2 (robustness studies)
    reward_scales: [0.5, 5.0]  # RL baselines only: error scales (rad, rad/s) of the reward's exponentials; SAC sine
                               # 10k seed 0 gave RMSE 0.87 / 0.28 / 0.50 with [0.1, 1] / [0.5, 5] / [1, 10]
                               # (chosen on the sine; on the quintic neither scale comes near the paper at 10k)

collector:
  total_frames: 10000      # sample budget: control steps collected from the system
  frames_per_batch: 1000   # control steps per Algorithm-1 iteration (K = total_frames / frames_per_batch)

controller:            # eq. (19); stable at 48 Hz with these gains (larger H is not)
  Lambda: 20.0
  H: 5.0
  A: 0.01              # integral compensation gain A of eq. (17) (d_hat' = -alpha d_hat + A^-1 s); null = off
  alpha: [5.0, 0.1, 1.0]  # leakage alpha(t) = a_end + (a_0 - a_end) exp(-t / tau): [a_0, a_end, tau]

noise:
  sigma_init: 5.0      # I_0 of Algorithm 1, N m (scalar or one per joint)
