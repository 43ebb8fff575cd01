"""FetchReach learns with DDPG + HER on a small budget; without HER it clearly does worse."""
import pytest

from torchrl_goalmap.config import load_recipe
from torchrl_goalmap.training.policy import train_policy

BUDGET = ["policy.total_frames=4000", "policy.eval_every_frames=0", "policy.eval_episodes=50",
          "policy.goal_pairs_episodes=0"]


@pytest.fixture(scope="module")
def her_success():
    result = train_policy(load_recipe(None, BUDGET), progress=False)
    return result.evals[-1]["success_rate"]


def test_fetch_reach_learns_with_her(her_success):
    assert her_success >= 0.9


def test_without_her_it_does_clearly_worse(her_success):
    result = train_policy(load_recipe(None, [*BUDGET, "policy.her_ratio=0"]), progress=False)
    assert result.evals[-1]["success_rate"] <= her_success - 0.3


def test_bfloat16_updates_learn_as_well(her_success):
    """policy.update_precision=bfloat16 (hidden layers under autocast) learns FetchReach too."""
    result = train_policy(load_recipe(None, [*BUDGET, "policy.update_precision=bfloat16"]),
                          progress=False)
    assert result.evals[-1]["success_rate"] >= min(0.9, her_success - 0.1)
