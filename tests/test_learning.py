"""FetchReach learns with DDPG + HER on a small budget; without HER it clearly does worse.

The bfloat16 update's agreement with float32 is held in test_precision (losses, gradients, the
float32 output layer); its learning curves are measured in benchmarks/policy_learning.py."""

import pytest

from torchrl_goalmap.config import load_recipe
from torchrl_goalmap.workflows.train import train_policy

# Two hidden layers of 64 learn FetchReach within this budget as 3 x 256 does; the learning
# claims below do not depend on the width, and the tier's time does.
BUDGET = [
    "policy.num_cells=[64,64]",
    "collector.total_frames=3000",
    "evaluation.every_frames=0",
    "evaluation.train_episodes=20",
    "evaluation.goal_pairs_episodes=0",
]


@pytest.fixture(scope="module")
def her_success():
    """Success with HER at 2,000 env steps and at the end of the budget."""
    result = train_policy(
        load_recipe(None, [*BUDGET, "evaluation.every_frames=2000"]), progress=False
    )
    return {e["env_steps"]: e["success_rate"] for e in result.evals}


def test_fetch_reach_learns_with_her(her_success):
    assert her_success[3000] >= 0.9


def test_without_her_it_does_clearly_worse(her_success):
    """Compared at 2,000 env steps, where HER is already well along."""
    half = [*BUDGET, "collector.total_frames=2000", "buffer.her_ratio=0"]
    result = train_policy(load_recipe(None, half), progress=False)
    assert result.env_steps == 2000
    assert result.evals[-1]["success_rate"] <= her_success[2000] - 0.3
