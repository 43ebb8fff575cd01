"""Recipes: bases, overrides, and errors that name the key."""

from pathlib import Path

import pytest

from torchrl_goalmap.config import describe_keys, load_recipe
from torchrl_goalmap.errors import ConfigError

RECIPES = sorted((Path(__file__).parents[1] / "recipes").glob("*.yaml"))


def test_task_recipe_overrides_base():
    recipe = load_recipe(Path(__file__).parents[1] / "recipes" / "fetch_reach.yaml")
    assert recipe.env.task == "FetchReach-v4"
    assert recipe.policy.num_cells == [256, 256, 256]  # the default, through base.yaml


def test_base_recipe_states_only_what_differs_from_the_defaults():
    import yaml

    from torchrl_goalmap.config import recipe_to_dict

    base = yaml.safe_load((Path(__file__).parents[1] / "recipes" / "base.yaml").read_text())
    defaults = recipe_to_dict(load_recipe(None))

    def leaves(d, prefix=()):
        for k, v in (d or {}).items():
            yield from leaves(v, (*prefix, k)) if isinstance(v, dict) else [((*prefix, k), v)]

    for key, value in leaves(base):
        default = defaults
        for part in key:
            default = default[part]
        assert value != default, f"base.yaml sets {'.'.join(key)} to its default"


def test_command_line_overrides():
    recipe = load_recipe(RECIPES[0], ["optim.lr_actor=3e-4", "seed=7", "policy.num_cells=[8, 8]"])
    assert recipe.optim.lr_actor == 3e-4 and recipe.seed == 7 and recipe.policy.num_cells == [8, 8]


def test_unknown_key_suggests_the_nearest(tmp_path):
    (tmp_path / "r.yaml").write_text("optim:\n  lr_actr: 0.1\n")
    with pytest.raises(
        ConfigError, match="unknown recipe key 'optim.lr_actr'; did you mean 'optim.lr_actor'"
    ):
        load_recipe(tmp_path / "r.yaml")
    with pytest.raises(ConfigError, match="did you mean 'planner'"):
        load_recipe(None, ["planer.population=3"])
    # a key of another section: the suggestion searches every section
    with pytest.raises(ConfigError, match="'optim.gamma'; did you mean 'loss.gamma'"):
        load_recipe(None, ["optim.gamma=0.9"])
    with pytest.raises(ConfigError, match="did you mean 'exploration.noise_std'"):
        load_recipe(None, ["policy.noise_std=0.1"])


def test_wrong_type_names_the_key():
    with pytest.raises(ConfigError, match="'buffer.batch_size': expected int"):
        load_recipe(None, ["buffer.batch_size=big"])
    with pytest.raises(ConfigError, match="'seed': expected int"):
        load_recipe(None, ["seed=true"])


def test_every_key_is_documented():
    lines = describe_keys()
    assert any(line.startswith("seed = 0:") for line in lines)
    assert any(line.startswith("env.task = ") for line in lines)
    keys = [line for line in lines if not line.startswith("[")]
    assert all(line.split(": ", 1)[1].strip() for line in keys)
    sections = [line.split("]")[0][1:] for line in lines if line.startswith("[")]
    assert {"collector", "buffer", "optim", "loss", "evaluation", "checkpoint"} <= set(sections)


@pytest.mark.parametrize("path", RECIPES, ids=lambda p: p.name)
def test_every_recipe_loads(path):
    load_recipe(path)


BAD_VALUES = [
    "buffer.batch_size=-5",
    "loss.gamma=1.5",
    "optim.lr_critic=nan",
    "optim.lr_actor=inf",
    "buffer.her_strategy=sometimes",
    "planner.tolerance=-1",
    "planner.population=0",
    "planner.elites=300",
    "planner.elites=0",
    "planner.iterations=0",
    "seed=-1",
    "distance.output=bogus",
    "distance.batch_size=-1",
    "buffer.her_ratio=7",
    "policy.num_cells=[]",
    "loss.tau=0",
    "collector.kind=ray-ish",
    "collector.workers=0",
    "env.task=FetchRech-v4",
    "env.action_frame=upside_down",
    "collector.frames_per_batch=75",
    "policy.grasped_start=0.5",
    "logger.backend=tensorboardx",
    "instructions.encoder=bert",
    "optim.precision=float16",
]


@pytest.mark.parametrize("override", BAD_VALUES)
def test_every_bad_value_is_one_line_and_exit_2(override, capsys, tmp_path):
    from torchrl_goalmap.cli import main

    key = override.split("=")[0]
    out = tmp_path / "run"
    assert main(["run", str(RECIPES[0]), override, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and key in err[0], err
    assert not out.exists(), "nothing is written before the recipe is valid"
