"""Recipes: bases, overrides, and errors that name the key."""
from pathlib import Path

import pytest

from torchrl_goalmap.config import describe_keys, load_recipe
from torchrl_goalmap.errors import ConfigError

RECIPES = sorted((Path(__file__).parents[1] / "recipes").glob("*.yaml"))


def test_task_recipe_overrides_base():
    recipe = load_recipe(Path(__file__).parents[1] / "recipes" / "fetch_reach.yaml")
    assert recipe.env.task == "FetchReach-v4"
    assert recipe.policy.num_cells == [256, 256, 256]  # from base.yaml


def test_command_line_overrides():
    recipe = load_recipe(RECIPES[0], ["policy.lr_actor=3e-4", "seed=7", "policy.num_cells=[8, 8]"])
    assert recipe.policy.lr_actor == 3e-4 and recipe.seed == 7 and recipe.policy.num_cells == [8, 8]


def test_unknown_key_suggests_the_nearest(tmp_path):
    (tmp_path / "r.yaml").write_text("policy:\n  lr_actr: 0.1\n")
    with pytest.raises(ConfigError, match="unknown recipe key 'policy.lr_actr'; did you mean 'policy.lr_actor'"):
        load_recipe(tmp_path / "r.yaml")
    with pytest.raises(ConfigError, match="did you mean 'planner'"):
        load_recipe(None, ["planer.population=3"])


def test_wrong_type_names_the_key():
    with pytest.raises(ConfigError, match="'policy.batch_size': expected int"):
        load_recipe(None, ["policy.batch_size=big"])
    with pytest.raises(ConfigError, match="'seed': expected int"):
        load_recipe(None, ["seed=true"])


def test_every_key_is_documented():
    lines = describe_keys()
    assert any(line.startswith("seed = 0:") for line in lines)
    assert any(line.startswith("env.task = ") for line in lines)
    assert all(line.split(": ", 1)[1].strip() for line in lines)


@pytest.mark.parametrize("path", RECIPES, ids=lambda p: p.name)
def test_every_recipe_loads(path):
    load_recipe(path)
