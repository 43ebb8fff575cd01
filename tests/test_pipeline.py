"""Key algebra of the evaluation pipelines, and planning once per episode."""

import torch
from tensordict import TensorDict

from torchrl_goalmap import keys
from torchrl_goalmap.data.instructions import load_demonstrations
from torchrl_goalmap.envs import env_goal_box
from torchrl_goalmap.modules.agent import make_agent
from torchrl_goalmap.modules.distance_head import DistanceHead
from torchrl_goalmap.modules.pipeline import instruction_pipeline, oracle_pipeline
from torchrl_goalmap.modules.planner import CEMGoalPlanner


def _pipeline(env):
    iset = load_demonstrations("fetch_reach_places.jsonl")
    low, high = env_goal_box(env)
    head = DistanceHead(iset.embedding_dim, low, high)
    agent = make_agent(env, (32, 32))
    planner = CEMGoalPlanner(head, low, high, population=64, elites=8, iterations=3)
    return iset, instruction_pipeline(iset.make_encoder(), planner, agent.actor), agent


def test_goal_is_an_output_not_an_input(reach_env):
    _, pipe, agent = _pipeline(reach_env)
    assert keys.GOAL in pipe.out_keys
    assert keys.GOAL not in pipe.in_keys
    assert keys.TARGET_GOAL not in pipe.in_keys
    assert set(pipe.in_keys) >= {keys.INSTRUCTION, keys.OBSERVATION}
    oracle = oracle_pipeline(agent.actor)
    assert keys.TARGET_GOAL in oracle.in_keys and keys.GOAL not in oracle.in_keys


def test_stages_are_named(reach_env):
    _, pipe, _ = _pipeline(reach_env)
    names = [name for name, _ in pipe.module.named_children()]
    assert names == ["encoder", "planner", "actor", "hold"]


def test_plans_once_per_episode(reach_env):
    iset, pipe, _ = _pipeline(reach_env)
    planner = pipe.module.planner
    calls = []
    original = planner.plan
    planner.plan = lambda emb: calls.append(emb.shape[0]) or original(emb)
    td = TensorDict(
        {
            keys.INSTRUCTION: iset.codes[:2],
            keys.OBSERVATION: torch.zeros(2, 10),
            keys.IS_INIT: torch.ones(2, 1, dtype=torch.bool),
        },
        [2],
    )
    first = pipe(td.clone())[keys.GOAL]
    td[keys.IS_INIT] = torch.zeros(2, 1, dtype=torch.bool)
    again = pipe(td.clone())[keys.GOAL]
    assert calls == [2] and torch.equal(first, again)
    td[keys.IS_INIT] = torch.tensor([[False], [True]])
    pipe(td.clone())
    assert calls == [2, 1], "only the entry whose episode restarted is replanned"


def test_not_understood_instructions_hold_position(reach_env):
    iset, pipe, _ = _pipeline(reach_env)
    planner = pipe.module.planner
    td = TensorDict({keys.INSTRUCTION: iset.codes[:2], keys.OBSERVATION: torch.randn(2, 10)}, [2])
    planner.refusal_threshold = None
    moving = pipe(td.clone())
    assert moving[keys.UNDERSTOOD].all() and moving[keys.ACTION].abs().sum() > 0
    planner.refusal_threshold = -1.0  # nothing is close enough: refuse everything
    held = pipe(td.clone())
    assert not held[keys.UNDERSTOOD].any()
    assert torch.equal(held[keys.ACTION], torch.zeros_like(held[keys.ACTION]))
