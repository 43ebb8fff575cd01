"""FetchReach learns with DDPG + HER on a small budget; without HER it clearly does worse."""

import pytest

from torchrl_goalmap.config import load_recipe
from torchrl_goalmap.training.policy import train_policy

# Two hidden layers of 64 learn FetchReach within this budget as 3 x 256 does; the learning
# claims below do not depend on the width, and the tier's time does.
BUDGET = [
    "policy.num_cells=[64,64]",
    "collector.total_frames=4000",
    "evaluation.every_frames=0",
    "evaluation.train_episodes=30",
    "evaluation.goal_pairs_episodes=0",
]


@pytest.fixture(scope="module")
def her_success():
    result = train_policy(load_recipe(None, BUDGET), progress=False)
    return result.evals[-1]["success_rate"]


def test_fetch_reach_learns_with_her(her_success):
    assert her_success >= 0.9


def test_without_her_it_does_clearly_worse(her_success):
    result = train_policy(load_recipe(None, [*BUDGET, "buffer.her_ratio=0"]), progress=False)
    assert result.evals[-1]["success_rate"] <= her_success - 0.3


def test_bfloat16_updates_learn_as_well(her_success):
    """optim.precision=bfloat16 (hidden layers under autocast) learns FetchReach too."""
    result = train_policy(load_recipe(None, [*BUDGET, "optim.precision=bfloat16"]), progress=False)
    assert result.evals[-1]["success_rate"] >= min(0.9, her_success - 0.1)
