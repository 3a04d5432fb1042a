"""The identification phase's open-loop excitation on every shipped plant: what it keeps, and where it backs off.

For each plant and seed, the excitation exactly as a default ``python -m llearn_torchrl.train +env=...`` run does it
(``trainers.excite`` on the training references, ``env.num_envs`` systems, ``env.collection_max_tracking_error``,
``algo.identification_fraction`` of ``collector.total_frames``, forces of ``algo.noise_fraction`` of the limits, env
seed ``seed + 2`` and forces seed ``seed + 3``), reported per round of bursts: the share of the first round's
transitions kept inside the bound, how many rounds backed off, the std each joint ended with as a share of its
limit, and the share kept over the rounds after the last back-off. The last column multiplies the final std by the
true model's mean ``diag(D^-1)`` over the visited states: the acceleration each joint's own force noise drives, a
yardstick from the true model that no method reads.

``--write`` puts the table into section ``excitation`` of docs/results.md.

    python benchmarks/excitation.py [--seeds 0 1 2] [--write]
"""
from __future__ import annotations

import argparse

import torch
from _report import command, compose_config, machine, stamp, write_section
from hydra.utils import instantiate
from omegaconf import OmegaConf

from llearn_torchrl.train import _identification_steps
from llearn_torchrl.trainers import excite, make_model
from llearn_torchrl.trainers.identification import excitation_samples

PLANTS = {"arm2dof": [], "crazyflie": [], "planar n=3": ["env.n_links=3"],
          "planar n=5": ["env.n_links=5", "collector.total_frames=20000"], "iiwa": []}
# the plants as benchmarks/select_setting.py's --envs labels name them (for the --same-pairs files written here)
SELECTION_LABELS = {"planar n=3": "planar3", "planar n=5": "planar5"}


def config_model(cfg, task):
    """The DeLaN a run of ``cfg`` on ``task`` builds before its identification (``algo.model``, the task's angles)."""
    angular = [bool(a) for a in task.angular]
    return make_model(len(angular), **{**OmegaConf.to_container(cfg.algo.model, resolve=True), "angular": angular})


@torch.no_grad()
def identification_samples(label: str, seed: int):
    """``(cfg, task, (q, qdot, qddot, u))``: plant ``label``'s default config and task, and the samples its default
    run's identification phase fits the scales on (``trainers.identification.excitation_samples``)."""
    cfg = compose_config([f"+env={label.split()[0]}", *PLANTS[label]])
    task = instantiate(cfg.env.task)
    systems = int(cfg.env.num_envs)
    env = task.env(cfg.env.train_trajectory, batch_size=systems)
    sigma = (float(cfg.algo.noise_fraction) * env.action_high.double()).tolist()
    env.close()
    samples = excitation_samples(task, cfg.env.train_trajectory, _identification_steps(cfg, systems), sigma,
                                 systems=systems, seed=seed,
                                 env_kwargs={"max_tracking_error": float(cfg.env.collection_max_tracking_error)})
    return cfg, task, samples


@torch.no_grad()
def excitation(label: str, seed: int, episode_steps: int = 12) -> dict:
    cfg = compose_config([f"+env={label.split()[0]}", *PLANTS[label]])
    task = instantiate(cfg.env.task)
    systems = int(cfg.env.num_envs)
    steps = _identification_steps(cfg, systems)
    env = task.env(cfg.env.train_trajectory, batch_size=systems,
                   max_tracking_error=float(cfg.env.collection_max_tracking_error))
    env.set_seed(seed + 2)
    limit = env.action_high.double()
    data = excite(env, steps, (float(cfg.algo.noise_fraction) * limit).tolist(),
                  generator=torch.Generator().manual_seed(seed + 3), episode_steps=episode_steps)
    env.close()
    sigma = data["excitation_sigma"][0].double()  # [steps per system, n]: every system shares the std
    rounds = sigma.shape[0] // episode_steps
    per_round = sigma[::episode_steps][:rounds]
    backed = [k for k in range(1, rounds) if (per_round[k] < per_round[k - 1]).any()]
    settled = (backed[-1] if backed else 0) * episode_steps
    kept = 1.0 - data["next", "terminated"].double()
    q = data["q"].reshape(-1, sigma.shape[-1]).double()
    inverse = torch.linalg.inv(task.true_model().mass_matrix(q)).diagonal(dim1=-2, dim2=-1).mean(0)
    return {"plant": label, "seed": seed, "steps": steps, "first_round_kept": float(kept[:, :episode_steps].mean()),
            "back_offs": len(backed), "kept_after": float(kept[:, settled:].mean()), "kept_all": float(kept.mean()),
            "final_sigma_share": (sigma[-1] / limit).tolist(), "acceleration": (sigma[-1] * inverse).tolist()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--write", action="store_true")
    args = parser.parse_args()
    rows = [excitation(label, seed) for label in PLANTS for seed in args.seeds]
    fmt = lambda xs, f: ", ".join(format(x, f) for x in xs)  # noqa: E731
    lines = [
        "## The identification's excitation, plant by plant (issue 8)", "",
        f"Command: `{command()}` — {stamp()} — {machine()}. The excitation of a default run's identification phase "
        "(see the script's docstring); a round is 12 steps of every system. Std: the one each joint ended with, as a "
        "share of its actuator limit (0.15 = no back-off). Acceleration: that std times the true model's mean "
        "diag(D^-1) over the visited states (rad/s^2 or the drone's rad/s^2), a yardstick no method reads. Kept "
        "after: the share of transitions inside the bound from the last back-off on (all of them where none).", "",
        "| plant | seed | steps | first round kept | back-offs | kept after | kept, all | std / limit | "
        "acceleration |", "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(f"| {r['plant']} | {r['seed']} | {r['steps']} | {r['first_round_kept']:.2f} | {r['back_offs']} | "
                     f"{r['kept_after']:.2f} | {r['kept_all']:.2f} | {fmt(r['final_sigma_share'], '.3g')} | "
                     f"{fmt(r['acceleration'], '.3g')} |")
    untouched = sorted({r["plant"] for r in rows if r["back_offs"] == 0} - {r["plant"] for r in rows if r["back_offs"]})
    lines += ["", f"Generated from the figures above: no back-off on any seed: {untouched or 'none'}; backed off: "
                  f"{sorted({r['plant'] for r in rows if r['back_offs']}) or 'none'}."]
    text = "\n".join(lines)
    print(text)
    if args.write:
        write_section("excitation", text, {"machine": machine(), "date": stamp(), "command": command(), "rows": rows})


if __name__ == "__main__":
    main()
