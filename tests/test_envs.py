"""Env factory: float32 goal-based envs; instruction mode hides g* from the policy."""
import pytest
import torch

from torchrl_goalmap import keys
from torchrl_goalmap.envs import TASKS, goal_box, make_env
from torchrl_goalmap.errors import UnknownTaskError
from torchrl_goalmap.instructions import load_demonstrations


def test_training_env_exposes_goal(reach_env):
    td = reach_env.rollout(3)
    for key in (keys.OBSERVATION, keys.GOAL, keys.ACHIEVED_GOAL):
        assert td[key].dtype == torch.float32
    assert keys.SUCCESS in td[keys.NEXT].keys()


def test_instruction_mode_uses_gstar_and_hides_it():
    iset = load_demonstrations("fetch_reach_places.jsonl")
    env = make_env("FetchReach-v4", seed=0, instructions=iset)
    td = env.rollout(5)
    assert keys.GOAL not in td.keys() and keys.GOAL not in td[keys.NEXT].keys()
    assert keys.INSTRUCTION in td.keys()
    # the env's own goal is g* of the instruction it exposes
    index = td[keys.INSTRUCTION][0].item()
    torch.testing.assert_close(td[keys.TARGET_GOAL][0], iset.goals[index])
    torch.testing.assert_close(env.base_env._env.unwrapped.goal, iset.goals[index].double().numpy(),
                               check_dtype=False)
    d = (td[keys.NEXT, keys.ACHIEVED_GOAL] - td[keys.TARGET_GOAL]).norm(dim=-1, keepdim=True)
    torch.testing.assert_close(td[keys.NEXT, keys.REWARD], -(d > 0.05).float())
    env.close()


def test_cycle_order_visits_every_instruction():
    iset = load_demonstrations("fetch_reach_places.jsonl")
    env = make_env("FetchReach-v4", seed=0, instructions=iset, instruction_order="cycle")
    seen = {env.reset()[keys.INSTRUCTION].item() for _ in range(len(iset))}
    assert seen == set(range(len(iset)))
    env.close()


@pytest.mark.parametrize("task", TASKS)
def test_goal_box_contains_sampled_goals(task):
    low, high = goal_box(task)
    env = make_env(task, seed=1)
    for _ in range(5):
        g = env.reset()[keys.GOAL]
        assert torch.all(g >= low - 1e-5) and torch.all(g <= high + 1e-5)
    env.close()


def test_unknown_task_suggests():
    with pytest.raises(UnknownTaskError, match="did you mean 'FetchReach-v4'"):
        make_env("FetchReach-v3")
