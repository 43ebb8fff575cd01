"""The end-to-end baselines: no goal reaches their networks or their buffers; BC's dataset holds
exactly N pairs of the expert's."""

import warnings

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictSequential

from torchrl_goalmap import keys
from torchrl_goalmap.config import load_recipe
from torchrl_goalmap.data.expert import PAIR_KEYS, expert_pairs, make_pairs_buffer
from torchrl_goalmap.data.instructions import load_demonstrations
from torchrl_goalmap.envs import make_env
from torchrl_goalmap.modules.agent import make_instruction_agent
from torchrl_goalmap.modules.exploration import GaussianEpsilonNoise
from torchrl_goalmap.objectives.ddpg import GoalDDPGLoss
from torchrl_goalmap.training.factories import instruction_keys
from torchrl_goalmap.workflows.train import train_policy

GOAL_KEYS = {keys.GOAL, keys.TARGET_GOAL, keys.ACHIEVED_GOAL, "desired_goal"}


def _leaf(k):
    return k[-1] if isinstance(k, tuple) else k


@pytest.fixture(scope="module")
def instructed():
    iset = load_demonstrations("fetch_reach_places.jsonl")
    env = make_env("FetchReach-v4", seed=0, instructions=iset)
    agent = make_instruction_agent(env, iset.embedding_dim, (16,))
    yield iset, env, agent
    env.close()


def test_baseline_networks_read_the_instruction_never_a_goal(instructed):
    iset, env, agent = instructed
    assert agent.actor.in_keys == [keys.OBSERVATION, keys.INSTRUCTION_EMBEDDING]
    assert agent.critic.in_keys == [keys.OBSERVATION, keys.INSTRUCTION_EMBEDDING, keys.ACTION]
    loss = GoalDDPGLoss(agent.actor, agent.critic)
    assert not {_leaf(k) for k in loss.in_keys} & GOAL_KEYS
    policy = TensorDictSequential(iset.make_encoder(), agent.actor)
    assert not {_leaf(k) for k in policy.in_keys} & GOAL_KEYS
    assert keys.INSTRUCTION in policy.in_keys


def test_baseline_buffer_stores_no_goal(instructed):
    iset, env, agent = instructed
    policy = TensorDictSequential(
        iset.make_encoder(), agent.actor, GaussianEpsilonNoise(env.action_spec)
    )
    batch = env.rollout(50, policy, break_when_any_done=False)
    batch["next", keys.INSTRUCTION_EMBEDDING] = batch[keys.INSTRUCTION_EMBEDDING]
    assert keys.TARGET_GOAL in batch.keys()  # the env carries g*, for metrics ...
    loss = GoalDDPGLoss(agent.actor, agent.critic)
    stored = instruction_keys(batch, loss.in_keys)
    assert not {_leaf(k) for k in stored} & GOAL_KEYS  # ... and the buffer never sees it
    assert (keys.NEXT, keys.REWARD) in stored and keys.INSTRUCTION_EMBEDDING in stored
    with pytest.raises(ValueError, match="goal keys"):
        instruction_keys(batch, [*loss.in_keys, keys.TARGET_GOAL])


@pytest.mark.slow
def test_training_loop_keeps_goals_out_of_the_baselines_buffer(monkeypatch, tmp_path):
    """A real (tiny) RL baseline run: every batch the buffer is extended with is goal-free."""
    from torchrl_goalmap.data import her
    from torchrl_goalmap.training import factories
    from torchrl_goalmap.workflows.train import load_instructions

    seen = []
    real = her.make_plain_buffer

    def spy(*a, **k):
        buffer = real(*a, **k)
        extend = buffer.extend
        buffer.extend = lambda data: (seen.append(set(data.keys(True, True))), extend(data))[1]
        return buffer

    monkeypatch.setattr(factories, "make_plain_buffer", spy)
    recipe = load_recipe(
        None,
        [
            "collector.total_frames=100",
            "optim.updates_per_batch=1",
            "buffer.batch_size=8",
            "policy.num_cells=[8]",
            "evaluation.every_frames=0",
            "evaluation.train_episodes=1",
        ],
    )
    result = train_policy(recipe, instructions=load_instructions(recipe), progress=False)
    assert result.env_steps == 100 and seen
    for stored in seen:
        assert not {_leaf(k) for k in stored} & GOAL_KEYS, stored


def test_expert_dataset_holds_exactly_n_pairs():
    rollouts = [
        TensorDict(
            {
                keys.INSTRUCTION: torch.full((50, 1), i),
                keys.OBSERVATION: torch.randn(50, 10),
                keys.ACTION: torch.randn(50, 4),
                keys.TARGET_GOAL: torch.randn(50, 3),
                keys.GOAL: torch.randn(50, 3),
            },
            [50],
        )
        for i in range(3)
    ]
    for n in (1, 8, 50, 77, 150):
        data = expert_pairs(rollouts, n)
        assert data.shape == (n,) and set(data.keys()) == set(PAIR_KEYS)
        assert (data[keys.INSTRUCTION][:50] == 0).all()  # in order, whole episodes first
    with pytest.raises(ValueError, match="151"):
        expert_pairs(rollouts, 151)
    buffer = make_pairs_buffer(expert_pairs(rollouts, 77), batch_size=32)
    drawn = torch.cat([buffer.sample()[keys.OBSERVATION] for _ in range(3)])  # one epoch: 32+32+13
    assert drawn.shape[0] == 77
    assert torch.unique(drawn, dim=0).shape[0] == 77  # without replacement: every pair once


@pytest.mark.slow
def test_bc_reproduces_most_of_the_experts_success_on_reach():
    from torchrl_goalmap.workflows.train import (
        evaluate_instruction_policy,
        load_instructions,
        record_expert,
        train_bc,
    )

    recipe = load_recipe(None, ["baseline.bc_steps=800"])
    iset = load_instructions(recipe)
    data = record_expert(recipe, iset, 1600)
    assert data.pairs.shape == (1600,) and data.expert_success_rate >= 0.9
    with warnings.catch_warnings(record=True) as said:
        warnings.simplefilter("always")
        result = train_bc(recipe, iset, data.pairs)
    # TorchRL's complaint that BCLoss annotates no target network is not the user's to read
    assert not [w for w in said if "annotations" in str(w.message)]
    success = evaluate_instruction_policy(recipe, iset, result.policy, 16)["success_rate"]
    assert success >= 0.75 * data.expert_success_rate, success


@pytest.mark.slow
def test_baseline_cli_writes_evaluates_summary_fields(tmp_path):
    import json

    from torchrl_goalmap.cli import main

    out = tmp_path / "bc"
    assert (
        main(
            [
                "baseline",
                "recipes/fetch_reach.yaml",
                "baseline.kind=bc",
                "baseline.bc_pairs=100",
                "baseline.bc_steps=20",
                "evaluation.episodes=2",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    summary = json.loads((out / "summary.json").read_text())
    assert {
        "commit",
        "machine",
        "task",
        "env_steps",
        "wall_time_s",
        "success_rate",
        "oracle_success_rate",
        "goal_error_m",
        "episodes",
    } <= set(summary)
    assert summary["baseline"] == "bc" and summary["pairs"] == 100
    out = tmp_path / "rl"
    assert (
        main(
            [
                "baseline",
                "recipes/fetch_reach.yaml",
                "baseline.kind=rl",
                "collector.total_frames=100",
                "optim.updates_per_batch=1",
                "evaluation.every_frames=0",
                "evaluation.train_episodes=1",
                "evaluation.episodes=2",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    summary = json.loads((out / "summary.json").read_text())
    assert summary["baseline"] == "rl" and summary["env_steps"] == 100
    assert (out / "policy.pt").exists()
