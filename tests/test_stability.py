"""The stability report is evidence: measured along the plant's own closed loop, it passes on the true model and
fails on deliberately wrong ones (issue 7: "a certificate must be able to fail")."""
import pytest
import torch

from llearn_torchrl.envs import TrajectoryStack, TwoLinkArm
from llearn_torchrl.envs.registry import make_env, reference
from llearn_torchrl.evaluation import evaluate_suite
from llearn_torchrl.models import DeLaN
from llearn_torchrl.modules import LyapunovController, lyapunov_gains
from llearn_torchrl.stability import stability_report
from llearn_torchrl.systems import LagrangianSystem


class Distorted(LagrangianSystem):
    """The true arm with its inertia (and Coriolis) scaled by ``inertia`` and its gravity by ``gravity``."""

    def __init__(self, inertia=1.0, gravity=1.0):
        super().__init__()
        self.base, self.n_dof, self.inertia, self.gravity_factor = TwoLinkArm(), 2, inertia, gravity

    def terms(self, q, qdot):
        D, C, G = self.base.terms(q, qdot)
        return self.inertia * D, self.inertia * C, self.gravity_factor * G


@pytest.fixture(scope="module")
def suite():
    names = ["quintic", "chirp", "fast_sine"]
    env = make_env("arm2dof", TrajectoryStack({n: reference("arm2dof", n) for n in names}), batch_size=3)
    gains = lyapunov_gains(TwoLinkArm(), torch.zeros(1, 2), env.control_dt)
    return env, gains


def _report(suite, model):
    env, gains = suite
    controller = LyapunovController(model, **gains, action_low=-30.0, action_high=30.0)
    result = evaluate_suite(controller.wrap_env(env), controller)
    return stability_report(controller, result.rollout, valid=result.valid, true_model=TwoLinkArm()), result


def test_true_model_passes(suite):
    report, _ = _report(suite, TwoLinkArm())
    assert report["passed"] is True
    assert report["min_eig_mass_matrix"] == pytest.approx(0.0662, abs=1e-3)  # the arm's D over these states


@pytest.mark.parametrize("wrong", [Distorted(inertia=0.05), Distorted(gravity=-1.0)], ids=["D*0.05", "G flipped"])
def test_a_wrong_model_fails(suite, wrong):
    report, result = _report(suite, wrong)
    assert all(m["rmse"] < 0.1 for m in result.metrics.values())  # the loop stays bounded: only the report can tell
    assert report["passed"] is False and report["v_decrease_share"] < report["min_share"]
    assert report["steps_above_floor"] > 100
    assert report["true_model_v_decrease_share"] < report["min_share"]


def test_black_box_model_has_no_energy_to_report():
    from llearn_torchrl.models import InverseDynamicsMLP

    env = make_env("arm2dof", "quintic")
    controller = LyapunovController(InverseDynamicsMLP(2, hidden_sizes=(4,)), 24.0, 5.0, action_low=-30, action_high=30)
    result = evaluate_suite(env, controller)
    report = stability_report(controller, result.rollout, valid=result.valid)
    assert report["passed"] is None and report["min_eig_mass_matrix"] is None


def test_saturated_steps_are_left_out_and_counted():
    """A learned model on a plant it cannot drive within the limits: the clipped steps are not claimed."""
    model = DeLaN(2, hidden_sizes=(16, 16))
    controller = LyapunovController(model, 20.0, 5.0, action_low=-0.1, action_high=0.1)
    result = evaluate_suite(make_env("arm2dof", "quintic"), controller)
    report = stability_report(controller, result.rollout, valid=result.valid)
    assert report["saturated_steps"] > 0.9 * report["n_states"]
