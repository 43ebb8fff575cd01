"""A stopped policy run resumes from its checkpoint: same weights, same buffer, steps go on."""

import torch

from torchrl_goalmap.config import load_recipe
from torchrl_goalmap.record import commit, cpu_model
from torchrl_goalmap.training.checkpointer import RunCheckpoint
from torchrl_goalmap.workflows.train import train_policy

TINY = [
    "evaluation.every_frames=100",
    "evaluation.train_episodes=1",
    "evaluation.goal_pairs_episodes=0",
    "optim.updates_per_batch=2",
    "buffer.batch_size=16",
    "policy.num_cells=[16]",
    "checkpoint.every_frames=100",
    "logger.backend=none",
]


def test_resume_continues_where_the_checkpoint_left(tmp_path):
    first = train_policy(
        load_recipe(None, [*TINY, "collector.total_frames=200"]), tmp_path, progress=False
    )
    assert RunCheckpoint(tmp_path, "train").latest() is not None
    saved = {k: v.clone() for k, v in first.agent.actor.state_dict().items()}
    seen = []
    second = train_policy(
        load_recipe(None, [*TINY, "collector.total_frames=400"]),
        tmp_path,
        progress=False,
        resume=True,
        on_eval=seen.append,
    )
    assert second.env_steps == 400
    assert [e["env_steps"] for e in second.evals] == [100, 200, 300, 400]
    assert [e["env_steps"] for e in seen] == [300, 400], "only new steps are trained"
    # the restored evaluations keep the processor that measured their wall seconds
    assert {e["cpu"] for e in second.evals} == {cpu_model()} and cpu_model()
    # and the library's code that trained each stretch: a run resumed across commits says so
    assert {e["commit"] for e in second.evals} == {commit()}
    changed = any(not torch.equal(saved[k], v) for k, v in second.agent.actor.state_dict().items())
    assert changed


def test_resume_restores_weights_exactly(tmp_path):
    first = train_policy(
        load_recipe(None, [*TINY, "collector.total_frames=200"]), tmp_path, progress=False
    )
    # total_frames equal to the checkpoint: nothing left to train, the loaded state is returned
    again = train_policy(
        load_recipe(None, [*TINY, "collector.total_frames=200"]),
        tmp_path,
        progress=False,
        resume=True,
    )
    for k, v in first.agent.actor.state_dict().items():
        torch.testing.assert_close(again.agent.actor.state_dict()[k], v)
    torch.testing.assert_close(
        again.agent.normalizer.observation.mean, first.agent.normalizer.observation.mean
    )
