"""Bad input, diverging simulations and NaN losses: each fails loudly or is handled, never silently."""
import math
import sys
from functools import partial

import pytest
import torch
from _cli import CONFIGS, run_in_process

from llearn_torchrl import (
    DeLaN,
    DeLaNLoss,
    LLearningTrainer,
    LyapunovController,
    make_collector,
    make_controller,
    make_lr_scheduler,
    make_noise,
    make_optimizer,
    make_replay_buffer,
)
from llearn_torchrl.checkpoint import load_controller, save_atomic
from llearn_torchrl.envs import Arm2DOFEnv, TwoLinkArm, arm_trajectory
from llearn_torchrl.envs.planar import PlanarArmEnv
from llearn_torchrl.modules import inertia_noise_scale
from llearn_torchrl.trainers import excite


def _entry(tmp_path, *overrides, env="+env=arm2dof") -> str:
    """The command's error path in this process; returns the one message it ends with."""
    with pytest.raises(SystemExit) as exit_info:
        run_in_process(tmp_path, *([env] if env else []), "logger=none", "progress=false", *overrides)
    return str(exit_info.value)


@pytest.mark.parametrize("overrides, message", [
    (["controller.Lambda=20.0", "controller.H=-1.0"], "positive definite"),
    (["collector.total_frames=100"], "smaller than one collection batch"),
    (["env.test_trajectories=[sine,zigzag]"], "Unknown trajectory 'zigzag'"),
    (["protocol=paper", "env.trajectory=zigzag"], "Unknown trajectory 'zigzag'"),
    (["env.test_trajectories=[sine,validation_sine]"], "more than one role"),
    (["controller.H=5.0"], "set both Lambda and H"),
    (["noise.sigma_init=-1.0"], "sigma_init must be finite and >= 0"),
    (["algo.noise_shape=velocity"], "algo.noise_shape: expected one of ('force', 'inertia')"),
])
def test_invalid_configuration_stops_before_any_work(tmp_path, overrides, message):
    text = _entry(tmp_path, *overrides)
    assert text.startswith("Invalid configuration") and message in text, text
    assert not (tmp_path / "state.pt").exists() and not (tmp_path / "eval.json").exists()


def test_unknown_env_is_named(tmp_path, monkeypatch, capsys):
    """Hydra's own parsing of the command (in this process: its entry point with ``sys.argv``) names the missing env."""
    from llearn_torchrl import train

    monkeypatch.setattr(sys, "argv", ["train", f"--config-path={CONFIGS}", "+env=moonlander", f"hydra.run.dir={tmp_path}",
                                      "hydra/job_logging=disabled", "hydra/hydra_logging=disabled"])
    with pytest.raises(SystemExit) as exit_info:
        train.main()
    assert exit_info.value.code != 0 and "moonlander" in capsys.readouterr().err


def test_missing_env_lists_the_available_ones(tmp_path):
    text = _entry(tmp_path, env=None)
    assert "+env=NAME" in text and "arm2dof" in text and "crazyflie" in text


def test_checkpoint_with_another_model_shape_is_rejected(tmp_path):
    model = DeLaN(2, hidden_sizes=(8,))
    path = tmp_path / "checkpoint.pt"
    save_atomic({"format_version": 1, "env": "arm2dof", "trajectory": "sine", "algo": "llearn", "n_dof": 2,
                 "model_kwargs": {"hidden_sizes": [16]}, "model_state": model.state_dict(),
                 "controller_kwargs": {"Lambda": 20.0, "H": 5.0}}, path)
    with pytest.raises(ValueError, match="does not match its model shape"):
        load_controller(path)


def test_controller_refuses_to_emit_nan():
    model = DeLaN(2)
    with torch.no_grad():
        model.potential_net[0].weight.fill_(float("nan"))
    controller = LyapunovController(model, 20.0, 5.0, action_low=-30.0, action_high=30.0)
    with pytest.raises(FloatingPointError, match="non-finite force"):
        controller(Arm2DOFEnv("quintic").reset())


def _trainer(env, model, total=192, per_batch=96, **kwargs):
    controller = make_controller(model, env, Lambda=20.0, H=5.0)
    noise = make_noise(env, sigma_init=kwargs.pop("sigma", 30.0), total_frames=total, frames_per_batch=per_batch,
                       inertia=kwargs.pop("inertia", None))
    return LLearningTrainer(
        collector=make_collector(env, controller, noise, frames_per_batch=per_batch, total_frames=total),
        loss_module=DeLaNLoss(model, control_dt=1 / 48), optimizer=make_optimizer(model, lr=1e-3),
        replay_buffer=make_replay_buffer(10 * total, 32), controller=controller,
        # a 1 s quintic (48 steps) validates: these tests are about what the trainer does with its scores, and a
        # batch-1 validation rollout of the 10 s one took most of their time
        validation_env=Arm2DOFEnv(arm_trajectory("quintic", move_time=0.5, duration=1.0)), progress=False,
        noise=noise, **kwargs,
    )


def test_noise_rule_resizes_the_inertia_shaped_noise_after_every_update_round():
    """``noise_rule`` writes I_0 from the model after each round (identification included), and it is saved."""
    env, model = Arm2DOFEnv("quintic", batch_size=8), DeLaN(2, hidden_sizes=(8,))
    q = torch.zeros(4, 2)
    rule = partial(inertia_noise_scale, q=q, action_high=env.action_high, fraction=0.15)
    seen = []
    trainer = _trainer(env, model, updates_per_iteration=3, sigma=1.0, inertia=model, select_by="last",
                       noise_rule=lambda m: seen.append(rule(m)) or seen[-1])
    trainer.train()
    assert len(seen) == 2 and seen[0] != seen[1]  # one per update round: the model moved between them
    assert torch.allclose(trainer.noise.sigma_init, torch.tensor(rule(model)))
    assert torch.allclose(trainer.state_dict()["noise"]["sigma_init"], torch.tensor(seen[-1]))
    with pytest.raises(ValueError, match="noise_rule needs"):
        LLearningTrainer(collector=None, loss_module=trainer.loss_module, optimizer=trainer.optimizer,
                         replay_buffer=trainer.replay_buffer, controller=trainer.controller,
                         validation_env=trainer.validation_env, updates_per_iteration=1, noise_rule=rule)


def _excite(env, sigma, **kwargs):
    env.set_seed(2)
    return excite(env, 480, sigma, generator=torch.Generator().manual_seed(3), **kwargs)


def test_excitation_the_limits_suit_is_not_changed_by_the_back_off():
    """On the arm at 15 % of its limits no round loses half its transitions: the forces equal a fixed std's."""
    backed, fixed = (_excite(Arm2DOFEnv("random_sine", batch_size=8, max_tracking_error=1.0), [4.5, 4.5], min_kept=m,
                             settle_kept=m) for m in (0.5, 0.0))
    assert (backed["excitation_sigma"] == 4.5).all()
    assert torch.equal(backed["action"], fixed["action"]) and torch.equal(backed["next", "q"], fixed["next", "q"])


def _light_wrist(bound=1.0):
    """A 2-link arm whose second link weighs 20 g: ~50x the first joint's acceleration per N m."""
    return PlanarArmEnv(2, "sine", masses=[1.0, 0.02], lengths=[0.5, 0.5], torque_limit=30.0, batch_size=8,
                        max_tracking_error=bound)


def test_excitation_backs_off_the_light_joint_most_until_the_bursts_stay_in_bounds():
    """At the 30 N m limit the light link leaves a 1 rad bound within a few steps (a fixed std keeps under 30 % of
    each round); the back-off brings its std down first and furthest, and the last two rounds keep >= 80 %."""
    env = _light_wrist()
    data, fixed = _excite(env, [30.0, 30.0]), _excite(env, [30.0, 30.0], min_kept=0.0, settle_kept=0.0)
    sigma = data["excitation_sigma"]
    assert sigma[0, 0].tolist() == [30.0, 30.0] and sigma[0, 12].tolist() == [30.0, 7.5]  # round 2: the light one
    assert sigma[0, -1, 1] < 0.05 * sigma[0, -1, 0]
    kept = lambda d: float(1.0 - d["next", "terminated"][:, -24:].float().mean())  # noqa: E731  (the last 2 rounds)
    assert kept(fixed) < 0.3 and kept(data) >= 0.8
    with pytest.raises(ValueError, match="min_kept <= settle_kept"):
        _excite(env, [30.0, 30.0], min_kept=0.9, settle_kept=0.5)


def test_the_collection_noise_is_capped_where_the_excitation_backed_off():
    """An identification that had to back off caps the force noise I_0 per joint at the std it ended with."""
    def trainer_for(masses, sigma, inertia=False):
        make = partial(PlanarArmEnv, 2, "sine", masses=masses, lengths=[0.5, 0.5], torque_limit=30.0, batch_size=8,
                       max_tracking_error=1.0)
        model = DeLaN(2, hidden_sizes=(8,))
        return _trainer(make(), model, updates_per_iteration=2, sigma=[sigma, sigma], inertia=model if inertia else None,
                        calibrate=True, identification=partial(_excite, make(), [sigma, sigma]))

    tight, loose, shaped = trainer_for([1.0, 0.02], 30.0), trainer_for([1.0, 1.0], 4.5), trainer_for([1.0, 0.02], 30.0, True)
    tight._identify(), loose._identify(), shaped._identify()
    # an inertia-shaped noise's I_0 (an acceleration) is left alone; where the excitation ended is recorded all the same
    assert shaped.excitation_sigma == tight.excitation_sigma and (shaped.noise.sigma_init == 30.0).all()
    assert loose.excitation_sigma is None and (loose.noise.sigma_init == 4.5).all()
    assert torch.allclose(tight.noise.sigma_init, torch.tensor(tight.excitation_sigma, dtype=torch.float32))
    assert (tight.noise.sigma_init < 30.0).all()
    assert tight.state_dict()["excitation_sigma"] == tight.excitation_sigma


def test_the_identification_sets_the_potential_unit_and_the_energy_unit_and_a_resume_restores_them():
    def trainer_for(unit, **kwargs):
        torch.manual_seed(0)
        make = partial(PlanarArmEnv, 2, "sine", lengths=[0.5, 0.5], torque_limit=30.0, batch_size=8,
                       max_tracking_error=1.0)
        return _trainer(make(), DeLaN(2, hidden_sizes=(8,)), updates_per_iteration=2, sigma=[4.5, 4.5],
                        calibrate=True, potential_unit=unit, identification=partial(_excite, make(), [4.5, 4.5]),
                        **kwargs)

    force, energy = trainer_for("force"), trainer_for("energy")
    force._identify(), energy._identify()
    typical = math.exp(sum(math.log(f) for f in force.scales["force_scale"]) / 2)
    assert force.controller.model.potential_scale == pytest.approx(typical) == force.scales["potential_scale"]
    assert energy.controller.model.potential_scale is None and energy.scales["potential_scale"] is None
    resumed = trainer_for("force")
    resumed.load_state_dict(force.state_dict())
    assert resumed.controller.model.potential_scale == pytest.approx(typical)
    with pytest.raises(ValueError, match="potential_unit: expected one of"):
        trainer_for("gravity")
    # the inertia behind the energy unit, fitted either way round from the same excitation
    inverse = trainer_for("force", inertia_fit="inverse")
    inverse._identify()
    assert inverse.scales["inertia_fit"] == "inverse" and force.scales["inertia_fit"] == "forward"
    assert inverse.controller.model.energy_scale == pytest.approx(inverse.scales["inertia_scale"])
    assert inverse.scales["inertia_scale"] != pytest.approx(force.scales["inertia_scale"])
    with pytest.raises(ValueError, match="inertia_fit: expected one of"):
        trainer_for("force", inertia_fit="sideways")
    # and the mass matrix started from it (inertia_prior), restored by a resume
    prior = trainer_for("force", inertia_fit="inverse", inertia_prior=True)
    prior._identify()
    assert prior.scales["inertia_prior_set"] is True
    torch.testing.assert_close(torch.tensor(prior.controller.model.inertia_prior),
                               torch.tensor(prior.scales["inertia_matrix"]))
    assert inverse.controller.model.inertia_prior is None and "inertia_prior_set" not in inverse.scales
    resumed = trainer_for("force", inertia_fit="inverse", inertia_prior=True)
    resumed.load_state_dict(prior.state_dict())
    q = torch.randn(5, 2)
    torch.testing.assert_close(resumed.controller.model.mass_matrix(q), prior.controller.model.mass_matrix(q))
    # the unit from one fit, the prior from the other
    mixed = trainer_for("force", inertia_prior="inverse")
    mixed._identify()
    assert mixed.scales["inertia_fit"] == "forward" and mixed.scales["prior_fit"] == "inverse"
    assert mixed.controller.model.energy_scale == pytest.approx(force.scales["inertia_scale"])
    torch.testing.assert_close(torch.tensor(mixed.controller.model.inertia_prior),
                               torch.tensor(inverse.scales["inertia_matrix"]))
    # auto: the inverse fit's matrix where its scale is above the threshold times the forward fit's, none elsewhere
    ratio = inverse.scales["inertia_scale"] / force.scales["inertia_scale"]
    fires, stays = (trainer_for("force", inertia_prior="auto", inertia_prior_ratio=ratio * f) for f in (0.9, 1.1))
    fires._identify(), stays._identify()
    assert fires.scales["prior_ratio"] == pytest.approx(ratio) == stays.scales["prior_ratio"]
    assert fires.scales["inertia_prior_set"] is True and stays.scales["inertia_prior_set"] is False
    torch.testing.assert_close(torch.tensor(fires.controller.model.inertia_prior),
                               torch.tensor(inverse.scales["inertia_matrix"]))
    assert stays.controller.model.inertia_prior is None
    assert fires.controller.model.energy_scale == pytest.approx(force.scales["inertia_scale"])
    # where auto does not fire, the run is the default's: the same weights after the identification round
    default = trainer_for("force")
    default._identify()
    again = trainer_for("force", inertia_prior="auto", inertia_prior_ratio=ratio * 1.1)
    again._identify()
    for (name, a), b in zip(default.controller.model.state_dict().items(), again.controller.model.state_dict().values()):
        assert torch.equal(a, b), name
    with pytest.raises(ValueError, match="inertia_prior: expected none, true, 'auto' or one of"):
        trainer_for("force", inertia_prior="exact")
    with pytest.raises(ValueError, match="inertia_prior_ratio: expected a positive ratio"):
        trainer_for("force", inertia_prior="auto", inertia_prior_ratio=0.0)


def test_the_identification_drops_an_auto_basis_where_the_excitation_shows_little_gravity_and_a_resume_follows():
    """``basis_min_share``: an ``auto`` basis stays where the arm's gravity share reaches the threshold and goes where
    it does not; the run without it is then the one built with no basis (the same weights after the identification
    round), and a resume drops it again. An explicit ``multilinear`` basis is never dropped."""
    def trainer_for(basis, identify=True, **kwargs):
        torch.manual_seed(0)
        make = partial(PlanarArmEnv, 2, "sine", lengths=[0.5, 0.5], torque_limit=30.0, batch_size=8,
                       max_tracking_error=1.0)
        trainer = _trainer(make(), DeLaN(2, hidden_sizes=(8,), potential_basis=basis), updates_per_iteration=2,
                           sigma=[4.5, 4.5], calibrate=True, identification=partial(_excite, make(), [4.5, 4.5]),
                           **kwargs)
        if identify:  # right after the seed is set: the updates draw their batches from it
            trainer._identify()
        return trainer

    kept, dropped = trainer_for("auto", basis_min_share=0.0), trainer_for("auto", basis_min_share=1e9)
    share = kept.scales["potential_share"]
    assert dropped.scales["potential_share"] == pytest.approx(share, rel=1e-9) and 0.1 < max(share) < 1e9
    assert kept.scales["basis_removed"] is False and kept.controller.model.potential_basis == "multilinear"
    assert dropped.scales["basis_removed"] is True and dropped.controller.model.potential_basis is None
    none = trainer_for(None)
    assert dropped.controller.model.state_dict().keys() == none.controller.model.state_dict().keys()
    for (name, a), b in zip(none.controller.model.state_dict().items(), dropped.controller.model.state_dict().values()):
        assert torch.equal(a, b), name
    assert dropped.state_dict()["potential_basis"] is None
    resumed = trainer_for("auto", identify=False, basis_min_share=1e9)
    resumed.load_state_dict(dropped.state_dict())
    assert resumed.controller.model.potential_basis is None
    explicit = trainer_for("multilinear", basis_min_share=1e9)
    assert explicit.controller.model.potential_basis == "multilinear" and "basis_removed" not in explicit.scales
    with pytest.raises(ValueError, match="basis_min_share: expected a share >= 0"):
        trainer_for("auto", identify=False, basis_min_share=-0.1)


def test_diverging_episodes_are_dropped_counted_and_training_goes_on():
    env = Arm2DOFEnv("quintic", batch_size=8, max_velocity=2.0)  # big exploratory torques exceed 2 rad/s quickly
    trainer = _trainer(env, DeLaN(2, hidden_sizes=(8,)), updates_per_iteration=2)
    summary = trainer.train()
    assert summary["diverged_transitions"] > 0
    assert summary["collected"] == 192 and summary["validation_steps"] > 0
    assert summary["samples"] == 192 + summary["validation_steps"]  # the validation rollouts are plant steps too
    # every collected step is either stored or dropped and counted; the validation rollouts stay held out
    assert summary["transitions_stored"] + summary["diverged_transitions"] == summary["collected"]
    assert summary["validation_fitted"] is False
    assert len(summary["validation_history"]) == summary["iterations"] == 2


def test_validation_rollouts_join_the_fit_only_when_asked():
    """``store_validation=True`` adds each validation rollout to the replay buffer (still counted either way)."""
    counts = {}
    for store in (False, True):
        torch.manual_seed(0)
        env = Arm2DOFEnv("quintic", batch_size=8)
        trainer = _trainer(env, DeLaN(2, hidden_sizes=(8,)), updates_per_iteration=1, sigma=1.0, store_validation=store)
        summary = trainer.train()
        assert summary["validation_fitted"] is store and summary["diverged_transitions"] == 0
        counts[store] = (summary["transitions_stored"], summary["samples"], summary["validation_steps"])
    (held_out, samples, validation), (fitted, samples_fitted, _) = counts[False], counts[True]
    assert samples == samples_fitted == 192 + validation and validation == 2 * 48
    assert held_out == 192 and fitted == 192 + validation


def test_nan_loss_stops_training_and_keeps_the_last_good_state():
    saved = []
    trainer = _trainer(Arm2DOFEnv("quintic", batch_size=8), DeLaN(2, hidden_sizes=(8,)), total=288,
                       updates_per_iteration=2, sigma=1.0,
                       on_iteration=lambda t, record: saved.append(t.state_dict()))
    original = trainer.loss_module.forward

    def poisoned(td):
        out = original(td)
        if trainer.iteration >= 2:
            out["loss_delan"] = out["loss_delan"] * float("nan")
        return out

    trainer.loss_module.forward = poisoned
    with pytest.raises(FloatingPointError, match="iteration 2"):
        trainer.train()
    assert len(saved) == 1 and saved[0]["iteration"] == 1
    assert all(torch.isfinite(v).all() for v in saved[0]["model"].values())


def test_true_model_unaffected_by_observation_noise_bounds():
    """Sensor noise on q and qdot: the loop stays bounded (robustness benchmark's sensor case, in miniature)."""
    env = Arm2DOFEnv("quintic", observation_noise=(0.001, 0.01))
    controller = LyapunovController(TwoLinkArm(), 20.0, 5.0, action_low=-30.0, action_high=30.0)
    from llearn_torchrl.evaluation import evaluate_tracking
    metrics, rollout = evaluate_tracking(env, controller)
    assert rollout.shape[0] == env.horizon and metrics["rmse"] < 0.01


@pytest.mark.parametrize("select_by", ["rmse", "itae", "last"])
def test_the_kept_model_is_the_one_select_by_names(select_by):
    torch.manual_seed(3)  # a run whose best validation score is not its last one's (iteration 2 of 3 here)
    trainer = _trainer(Arm2DOFEnv("quintic", batch_size=8), DeLaN(2, hidden_sizes=(8,)), total=288, per_batch=96,
                       updates_per_iteration=5, sigma=2.0, select_by=select_by)
    summary = trainer.train()
    history = trainer.history
    assert len(history) == 3
    if select_by == "last":
        expected = 3
    else:
        expected = min(history, key=lambda record: record[select_by])["iteration"]
        assert expected != 3, f"the best {select_by} is the last one's: the choice would not show ({history})"
    assert summary["selected_iteration"] == expected
    with pytest.raises(ValueError, match="select_by"):
        _trainer(Arm2DOFEnv("quintic", batch_size=8), DeLaN(2, hidden_sizes=(8,)), updates_per_iteration=1, select_by="loss")


def test_a_run_whose_validation_rollouts_all_diverge_stops_with_what_to_change():
    """The runaway guard's last line: no silent "best model = iteration 0, RMSE inf"."""
    env = Arm2DOFEnv("quintic", batch_size=8)
    model = DeLaN(2, hidden_sizes=(8,))
    controller = make_controller(model, env, Lambda=20.0, H=5.0)
    noise = make_noise(env, sigma_init=1.0, total_frames=96, frames_per_batch=96)
    trainer = LLearningTrainer(
        collector=make_collector(env, controller, noise, frames_per_batch=96, total_frames=96),
        loss_module=DeLaNLoss(model, control_dt=1 / 48), optimizer=make_optimizer(model, lr=1e-3),
        replay_buffer=make_replay_buffer(2000, 32), controller=controller,
        # a validation system that loses track at once, whatever the model: every validation score is inf
        validation_env=Arm2DOFEnv("quintic", max_tracking_error=1e-9), updates_per_iteration=1, progress=False)
    with pytest.raises(FloatingPointError, match="every validation rollout diverged.*sliding_rate"):
        trainer.train()


def _fitted(fit_tolerance, **kwargs):
    torch.manual_seed(0)
    env, model = Arm2DOFEnv("quintic", batch_size=8), DeLaN(2, hidden_sizes=(8,))
    trainer = _trainer(env, model, updates_per_iteration=3, sigma=1.0, select_by="last", fit_tolerance=fit_tolerance,
                       **kwargs)
    trainer.lr_scheduler = make_lr_scheduler(trainer.optimizer, total_updates=6, warmup_updates=0, final_fraction=0.5)
    return trainer, trainer.train()


def test_fit_to_a_tolerance_runs_extra_chunks_only_while_the_fit_is_short():
    """A tolerance no fit reaches runs every chunk of every round, at the rate the schedule reached (the schedule
    steps only in the first chunk); one every fit meets changes nothing, to the bit."""
    _, fixed = _fitted(None)
    _, summary_met = _fitted(1e9, max_update_chunks=4)
    short, summary_short = _fitted(1e-12, max_update_chunks=4)
    assert fixed["updates"] == summary_met["updates"] == 6 and summary_met["extra_update_chunks"] == 0
    assert summary_met["rmse"] == fixed["rmse"]
    assert summary_short["updates"] == 2 * 4 * 3 and summary_short["extra_update_chunks"] == 2 * 3
    assert short.lr_scheduler.last_epoch == 6 and short.state_dict()["extra_update_chunks"] == 6
    with pytest.raises(ValueError, match="fit_tolerance"):
        _fitted(0.0)
    with pytest.raises(ValueError, match="max_update_chunks"):
        _fitted(0.05, max_update_chunks=0)


@pytest.mark.parametrize("refit", ["continue", "restart", "reset"])
def test_refit_starts_each_rounds_fit_from_what_it_says(refit):
    """``refit``: ``continue`` keeps the weights and one schedule; ``restart`` keeps the weights and starts the schedule
    again; ``reset`` starts from the initial weights, with no optimiser moments, and the schedule again."""
    env, model = Arm2DOFEnv("quintic", batch_size=8), DeLaN(2, hidden_sizes=(8,))
    initial = {k: v.detach().clone() for k, v in model.named_parameters()}
    # every round runs its two chunks (the tolerance is never met): 6 updates, the schedule built over them
    trainer = _trainer(env, model, updates_per_iteration=3, select_by="last", refit=refit, fit_tolerance=1e-9,
                       max_update_chunks=2)
    trainer.lr_scheduler = make_lr_scheduler(trainer.optimizer, total_updates=6, warmup_updates=2, final_fraction=0.1)
    starts, steps = [], []
    start_round, update = trainer._start_round, trainer._update

    def record():
        start_round()
        starts.append({"initial": all(torch.equal(v, initial[k]) for k, v in model.named_parameters()),
                       "lr": trainer.optimizer.param_groups[0]["lr"], "moments": len(trainer.optimizer.state)})

    def counted():
        out = update()
        steps.append(trainer.lr_scheduler.last_epoch)
        return out

    trainer._start_round, trainer._update = record, counted
    trainer.train()
    assert len(starts) == 2 and trainer.updates == 12  # two collection rounds of two chunks, no identification
    # continue: the extra chunk holds the run's rate (3 steps a round); afresh: it goes on down the round's schedule
    assert steps == ([3, 6] if refit == "continue" else [6, 6])
    first, second = starts
    assert first["initial"] and first["lr"] == pytest.approx(0.5e-3)  # the warm-up's first step: 1 / 2 of the rate
    assert second["initial"] == (refit == "reset")
    assert (second["lr"] == pytest.approx(first["lr"])) == (refit != "continue")
    assert (second["moments"] == 0) == (refit == "reset")
    with pytest.raises(ValueError, match="refit: expected one of"):
        _trainer(env, model, updates_per_iteration=1, refit="again")


def test_a_resumed_reset_run_restarts_its_rounds_from_its_own_initial_weights():
    """``refit="reset"`` after a resume: the checkpoint carries the weights the run started from, so the resumed
    trainer resets to those, not to whatever its freshly built model was initialised with."""
    env = Arm2DOFEnv("quintic", batch_size=8)
    first = _trainer(env, DeLaN(2, hidden_sizes=(8,)), updates_per_iteration=1, refit="reset")
    started = {k: v.clone() for k, v in first.controller.model.named_parameters()}
    torch.manual_seed(1)  # another initialisation for the model the resumed run builds
    resumed = _trainer(env, DeLaN(2, hidden_sizes=(8,)), updates_per_iteration=1, refit="reset")
    assert not all(torch.equal(v, started[k]) for k, v in resumed.controller.model.named_parameters())
    resumed.load_state_dict(first.state_dict())
    resumed._start_round()
    assert all(torch.equal(v, started[k]) for k, v in resumed.controller.model.named_parameters())


def _fallback_trainer(tolerance, seed=0):
    torch.manual_seed(seed)
    env, model = Arm2DOFEnv("quintic", batch_size=8), DeLaN(2, hidden_sizes=(8,))
    trainer = _trainer(env, model, updates_per_iteration=3, select_by="last", refit="fallback",
                       fit_tolerance=tolerance, max_update_chunks=2,
                       fresh_lr_scheduler=partial(make_lr_scheduler, total_updates=6, warmup_updates=2,
                                                  final_fraction=0.1))
    trainer.lr_scheduler = make_lr_scheduler(trainer.optimizer, total_updates=6, warmup_updates=2, final_fraction=0.1)
    return trainer


def test_fallback_is_continue_where_every_round_meets_the_tolerance():
    """``refit="fallback"`` changes nothing where no round falls short: the same weights as ``continue``."""
    runs = []
    for refit in ("continue", "fallback"):
        trainer = _fallback_trainer(tolerance=1e9)
        trainer.refit = refit
        summary = trainer.train()
        runs.append(({k: v.clone() for k, v in trainer.controller.model.state_dict().items()}, summary))
    (continued, _), (fallback, summary) = runs
    assert summary["fallback_refits"] == 0 and summary["updates"] == 6  # two rounds of one chunk
    assert all(torch.equal(continued[k], fallback[k]) for k in continued)


@pytest.mark.parametrize("refit_better", [True, False])
def test_fallback_refits_a_short_round_from_the_start_and_keeps_the_better_fit(refit_better):
    """A round short of the tolerance after its chunks fits again from the initial weights (as many updates, on the
    fresh schedule) and keeps the refit only where its force error on the same batches is lower; either way the
    run's own schedule and rate go on where they were."""
    trainer = _fallback_trainer(tolerance=1e-9)  # never met: every round falls back
    initial = {k: v.clone() for k, v in trainer.controller.model.named_parameters()}
    seen, measure = [], trainer._relative_error

    def relative_error(batches):
        measure(batches)  # the real figure is computed; the test decides which fit wins
        state = {k: v.clone() for k, v in trainer.controller.model.state_dict().items()}
        if len(seen) % 2 == 0:  # a round's first call: the continued fit, about to be set aside
            seen.append({"weights": state, "epoch": trainer.lr_scheduler.last_epoch,
                         "lr": trainer.optimizer.param_groups[0]["lr"]})
            return 1.0
        seen.append({"refit": state})  # the second: the refit, from the initial weights
        return 0.5 if refit_better else 2.0

    trainer._relative_error = relative_error
    update = trainer._update

    def round_():
        out = update()
        continued, refit = seen[-2], seen[-1]
        now = trainer.controller.model.state_dict()
        kept = refit["refit"] if refit_better else continued["weights"]
        assert all(torch.equal(now[k], kept[k]) for k in now)
        assert trainer.lr_scheduler.last_epoch == continued["epoch"]
        assert trainer.optimizer.param_groups[0]["lr"] == continued["lr"]
        return out

    trainer._update = round_
    summary = trainer.train()
    assert summary["fallback_refits"] == 2 and summary["fallback_kept"] == (2 if refit_better else 0)
    # each round: its two chunks, then the refit's two; the extra chunks counted are the continued fit's
    assert summary["updates"] == 2 * (6 + 6) and summary["extra_update_chunks"] == 2
    assert not all(torch.equal(seen[1]["refit"][k], initial[k]) for k in initial)  # the refit did train


def test_a_fallback_refit_that_blows_up_is_not_kept_and_the_run_goes_on():
    trainer = _fallback_trainer(tolerance=1e-9)
    initial = {k: v.clone() for k, v in trainer.controller.model.named_parameters()}
    fit, calls = trainer._fit, []

    def fit_then_blow_up(scheduler, *, extras_step):
        calls.append(extras_step)
        if len(calls) % 2 == 0:  # every refit (the second fit of a round) raises as a non-finite loss would
            raise FloatingPointError("DeLaN loss became nan")
        return fit(scheduler, extras_step=extras_step)

    trainer._fit = fit_then_blow_up
    summary = trainer.train()
    assert summary["fallback_refits"] == 2 and summary["fallback_kept"] == 0 and len(calls) == 4
    assert summary["updates"] == 2 * 6  # only the continued fits' updates ran
    # the continued fit is back (the refit had reset the weights to the initial ones before it blew up)
    assert not all(torch.equal(v, initial[k]) for k, v in trainer.controller.model.named_parameters())
