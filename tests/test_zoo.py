"""The checkpoint zoo: every committed entry is complete, loads with weights_only=True into its
task's env, and every recipe that defaults to the zoo has a policy there."""

import re
from pathlib import Path

import pytest
import torch

from torchrl_goalmap import checkpoint
from torchrl_goalmap.assets import ZOO_DIR, zoo_env, zoo_goal_pairs_path, zoo_index, zoo_path
from torchrl_goalmap.collectors.episodes import run_episodes
from torchrl_goalmap.config import load_recipe
from torchrl_goalmap.data.goal_pairs import load_goal_pairs
from torchrl_goalmap.envs import TASKS, as_task, make_env
from torchrl_goalmap.errors import CheckpointError
from torchrl_goalmap.workflows.zoo import load_zoo_policy

INDEX = zoo_index()
RECIPES = sorted((Path(__file__).parents[1] / "recipes").glob("*.yaml"))


@pytest.mark.parametrize("task", sorted(INDEX))
def test_zoo_entry_is_complete_and_loads_weights_only(task):
    entry = INDEX[task]
    described = as_task(zoo_env(task))  # a task beyond Fetch stores the env it acts in
    assert described.id == task and (task in TASKS or "env" in entry)
    assert 0.0 <= entry["recorded_success_rate"] <= 1.0
    assert entry["recorded_episodes"] >= 100 and entry["env_steps"] > 0
    assert entry["train_command"].startswith("goalmap ")
    state = torch.load(zoo_path(task), map_location="cpu", weights_only=True)
    assert state["format"] == checkpoint.POLICY_FORMAT and state["task"] == task
    assert "critic" not in state, "the zoo ships the actor and normaliser only"
    pairs = load_goal_pairs(zoo_goal_pairs_path(task))
    assert pairs.batch_size[0] >= 100 and pairs["asked_goal"].shape[-1] == described.goal_dim


@pytest.mark.parametrize("task", sorted(INDEX))
def test_zoo_commands_name_todays_recipe_keys(task):
    """Every section.key=value a zoo entry's commands pass is a key a recipe has today."""
    from torchrl_goalmap.config import leaf_keys

    known = set(leaf_keys())
    entry = INDEX[task]
    for text in (entry["train_command"], entry.get("made_by", "")):
        for key in re.findall(r"\b([a-z_]+\.[a-z_0-9]+)=", text):
            assert key in known, f"{task}: {key!r} is no recipe key today"


@pytest.mark.parametrize("task", sorted(INDEX))
def test_zoo_policy_acts_in_its_env(task):
    env = make_env(zoo_env(task), seed=0)
    agent, info = load_zoo_policy(task, env)
    assert info["env_steps"] == INDEX[task]["env_steps"]
    (episode,) = run_episodes(env, agent.actor, 1, max_steps=5)
    env.close()
    action = episode["action"]
    assert action.shape == (5, env.action_spec.shape[-1]) and torch.isfinite(action).all()
    assert action.abs().max() <= 1.0


@pytest.mark.parametrize("path", RECIPES, ids=lambda p: p.name)
def test_recipes_that_default_to_the_zoo_have_a_zoo_policy(path):
    recipe = load_recipe(path)
    if recipe.policy.source == "zoo":
        assert recipe.env.task in INDEX, f"{path.name} uses the zoo, which has no {recipe.env.task}"


def test_every_fetch_task_and_the_maze_are_in_the_zoo():
    assert set(TASKS) | {"PointMaze_UMaze-v3"} <= set(INDEX)


@pytest.mark.parametrize(
    "content, message",
    [
        (b"not a torch file", "corrupt or not a torch file"),
        (
            {"asked": torch.zeros(3, 3)},
            "hold \\['asked'\\]; expected 'asked_goal' and 'reached_goal'",
        ),
        (
            {"asked_goal": torch.zeros(3, 3), "reached_goal": torch.zeros(2, 3)},
            "asked_goal \\(3, 3\\) and reached_goal \\(2, 3\\) must both be \\[pairs, goal_dim\\]",
        ),
    ],
)
def test_bad_goal_pairs_file_is_a_clear_error(tmp_path, content, message):
    path = tmp_path / "pairs.pt"
    if isinstance(content, bytes):
        path.write_bytes(content)
    else:
        torch.save(content, path)
    with pytest.raises(CheckpointError, match=message):
        load_goal_pairs(path)
    with pytest.raises(CheckpointError, match="not found"):
        load_goal_pairs(tmp_path / "missing.pt")


def test_zoo_files_are_small():
    assert sum(p.stat().st_size for p in ZOO_DIR.glob("*.pt")) < 10 * 2**20
