"""The recipe's ``device``: the learner where it says, envs and collectors on CPU, checkpoints
loaded onto whichever device the learner is on (every recipe with ``cpu`` and ``auto``:
test_smoke)."""

import pytest
import torch

from torchrl_goalmap.config import load_recipe
from torchrl_goalmap.device import resolve_device
from torchrl_goalmap.errors import ConfigError
from torchrl_goalmap.modules.normalizer import GoalObsNormalizer
from torchrl_goalmap.workflows.train import train_policy


def test_auto_is_cuda_where_there_is_one_else_cpu():
    expected = "cuda" if torch.cuda.is_available() else "cpu"
    assert resolve_device("auto").type == expected
    assert resolve_device("cpu").type == "cpu"


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has CUDA")
def test_cuda_without_a_gpu_is_one_line_when_the_recipe_is_read():
    with pytest.raises(ConfigError, match="no CUDA device"):
        load_recipe(None, ["device=cuda"])


def test_normaliser_statistics_load_onto_the_normalisers_device():
    written = GoalObsNormalizer(4, 3)
    written.update(torch.randn(100, 4), torch.randn(100, 3))
    state = {k: {n: t.to("meta") for n, t in v.items()} for k, v in written.state_dict().items()}
    target = GoalObsNormalizer(4, 3)  # on CPU; the checkpoint's tensors on another device
    target.to("meta")
    target.load_state_dict(state)
    assert target.observation.mean.device.type == "meta"
    target = GoalObsNormalizer(4, 3)
    target.load_state_dict(written.state_dict())
    torch.testing.assert_close(target.observation.mean, written.observation.mean)


@pytest.mark.slow
def test_the_learner_lives_on_the_recipes_device(tmp_path):
    r = load_recipe(
        None,
        [
            "device=auto",
            "collector.total_frames=100",
            "optim.updates_per_batch=2",
            "evaluation.every_frames=0",
            "evaluation.train_episodes=1",
            "evaluation.goal_pairs_episodes=2",
            "buffer.batch_size=16",
        ],
    )
    result = train_policy(r, tmp_path, progress=False)
    learner = resolve_device("auto")
    assert next(result.agent.actor.parameters()).device.type == learner.type
    assert next(result.agent.critic.parameters()).device.type == learner.type
    assert result.agent.normalizer.observation.mean.device.type == learner.type
    assert (tmp_path / "policy.pt").exists()
