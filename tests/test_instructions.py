"""Demonstrations files and instruction encoders."""

import json
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

from torchrl_goalmap import keys
from torchrl_goalmap.assets import DEMOS_DIR
from torchrl_goalmap.data.instructions import load_demonstrations
from torchrl_goalmap.errors import DemonstrationsError


def _write(tmp_path, lines):
    path = tmp_path / "demos.jsonl"
    path.write_text(
        "".join((line if isinstance(line, str) else json.dumps(line)) + "\n" for line in lines)
    )
    return path


def test_bundled_set_loads():
    iset = load_demonstrations("fetch_reach_places.jsonl")
    assert iset.kind == "symbolic" and len(iset) >= 4
    assert iset.goals.shape == (len(iset), 3)
    emb = iset.make_encoder()(TensorDict({keys.INSTRUCTION: iset.codes}, [len(iset)]))
    torch.testing.assert_close(emb[keys.INSTRUCTION_EMBEDDING], torch.eye(len(iset)))


def test_numeric_instructions_are_vectors(tmp_path):
    iset = load_demonstrations(
        _write(
            tmp_path,
            [
                {"instruction": [0.5, -1], "goal": [1, 2, 3]},
                {"instruction": [2, 3], "goal": [1, 2, 3]},
            ],
        )
    )
    assert iset.kind == "numeric" and iset.embedding_dim == 2
    emb = iset.make_encoder()(TensorDict({keys.INSTRUCTION: iset.codes}, [2]))
    torch.testing.assert_close(emb[keys.INSTRUCTION_EMBEDDING], torch.tensor([[0.5, -1], [2, 3.0]]))


@pytest.mark.parametrize(
    "lines, message",
    [
        ([{"instruction": "a", "goal": [1, 2]}], "has length 2; expected 3"),
        ([{"instruction": "a", "goal": [1, "x", 3]}], "must be a list of 3 numbers"),
        ([{"instruction": "a", "goal": [1, float("nan"), 3]}], "must be a list of 3 numbers"),
        ([], "no demonstrations"),
        (["{not json"], "not valid JSON"),
        ([{"goal": [1, 2, 3]}], "keys 'instruction' and 'goal'"),
        ([{"instruction": "", "goal": [1, 2, 3]}], "empty instruction"),
        (
            [{"instruction": "a", "goal": [1, 2, 3]}, {"instruction": [1], "goal": [1, 2, 3]}],
            r":2: mixes string and numeric",
        ),
        (
            [{"instruction": [1], "goal": [1, 2, 3]}, {"instruction": [1, 2], "goal": [1, 2, 3]}],
            r":2: a numeric instruction of 2 numbers where line 1's has 1",
        ),
    ],
)
def test_malformed_files_name_the_problem(tmp_path, lines, message):
    with pytest.raises(DemonstrationsError, match=message):
        load_demonstrations(_write(tmp_path, lines))


def test_unknown_instruction_names_the_valid_ones():
    iset = load_demonstrations("fetch_reach_places.jsonl")
    with pytest.raises(
        DemonstrationsError, match="unknown instruction 'bake a cake'; known: 'centre'"
    ):
        iset.code_of("bake a cake")
    assert iset.code_of("centre").item() == 0


def test_missing_file_lists_bundled_sets():
    with pytest.raises(DemonstrationsError, match=r"fetch_reach_\{codes_test,.*places,"):
        load_demonstrations("no_such_file.jsonl")


def _task_of(name: str):
    """The env section of the recipe a bundled set belongs to."""
    from torchrl_goalmap.config import load_recipe

    recipes = Path(__file__).parents[1] / "recipes"
    for stem, recipe in (
        ("fetch_reach", "fetch_reach.yaml"),
        ("fetch_push", "fetch_push.yaml"),
        ("fetch_pick_and_place", "fetch_pick_and_place.yaml"),
        ("fetch_slide", "fetch_slide.yaml"),
        ("english_prior", "fetch_reach.yaml"),
        ("point_maze_umaze", "point_maze_umaze.yaml"),
    ):
        if name.startswith(stem):
            return load_recipe(recipes / recipe).env
    raise AssertionError(f"bundled file {name} names no task")


@pytest.mark.parametrize("path", sorted(DEMOS_DIR.glob("*.jsonl")), ids=lambda p: p.name)
def test_every_bundled_set_reads_and_its_goals_lie_in_the_task_box(path):
    from torchrl_goalmap.data.instructions import read_eval_lines
    from torchrl_goalmap.envs import goal_box

    env = _task_of(path.name)
    low, high = goal_box(env)
    goals = [g for _, g in read_eval_lines(path, low.numel()) if g is not None]
    assert goals
    goals = torch.tensor(goals)
    assert torch.all(goals >= low - 1e-3) and torch.all(goals <= high + 1e-3), path.name


def test_goals_outside_the_box_and_conflicting_duplicates_are_refused(tmp_path):
    import json as _json

    from torchrl_goalmap.config import load_recipe
    from torchrl_goalmap.envs import describe_task
    from torchrl_goalmap.workflows.train import load_instructions

    def write(lines):
        path = tmp_path / "d.jsonl"
        path.write_text("".join(_json.dumps(x) + "\n" for x in lines))
        return path

    recipe = load_recipe(None)
    good = {"instruction": "a", "goal": [1.34, 0.75, 0.53]}
    far = {"instruction": "b", "goal": [101.34, 0.75, 0.53]}  # 100 m out: would inflate refusal
    with pytest.raises(
        DemonstrationsError, match=r"d.jsonl:2: goal .* outside the task's goal box"
    ):
        load_instructions(recipe, write([good, far]))
    twin = {"instruction": "a", "goal": [1.44, 0.75, 0.53]}
    with pytest.raises(
        DemonstrationsError, match="demonstrated at line 1 with a goal 0.100 away, more than 0.05"
    ):
        load_instructions(recipe, write([good, twin]))
    # two goals of one instruction within the task's success radius are one place to it
    near = {"instruction": "a", "goal": [1.37, 0.75, 0.53]}
    assert len(load_instructions(recipe, write([good, near]))) == 2
    maze = load_recipe(Path(__file__).parents[1] / "recipes" / "point_maze_umaze.yaml")
    spot, apart = [0.5, 0.5], [0.5, 0.8]  # 0.3 apart: within the maze's 0.45
    lines = [{"instruction": "a", "goal": spot}, {"instruction": "a", "goal": apart}]
    assert len(load_instructions(maze, write(lines))) == 2
    lines[1]["goal"] = [-0.5, 0.8]
    with pytest.raises(DemonstrationsError, match="more than 0.45"):
        load_instructions(maze, write(lines))
    # a goal within the success radius of the box is met by one inside it: 0.4 out on the
    # maze (radius 0.45) is kept, 0.06 out on Fetch (radius 0.05) is not
    edge = [{"instruction": "a", "goal": [1.65, 0.0]}]
    assert len(load_instructions(maze, write(edge))) == 1
    edge[0]["goal"] = [1.75, 0.0]
    with pytest.raises(DemonstrationsError, match=r"\+- 0.45\)"):
        load_instructions(maze, write(edge))
    box_high = describe_task(recipe.env).goal_high.tolist()
    out = {"instruction": "a", "goal": [box_high[0] + 0.06, *box_high[1:]]}
    with pytest.raises(DemonstrationsError, match=r"outside the task's goal box on axis 0"):
        load_instructions(recipe, write([out]))
    out["goal"][0] = box_high[0] + 0.04
    assert len(load_instructions(recipe, write([out]))) == 1
    same = {"instruction": "a", "goal": [1.341, 0.75, 0.53]}  # a repeat within a centimetre is fine
    assert len(load_instructions(recipe, write([good, same]))) == 2
    (tmp_path / "bin.jsonl").write_bytes(b"\xff\xfe\x81")
    with pytest.raises(DemonstrationsError, match="not UTF-8"):
        load_instructions(recipe, tmp_path / "bin.jsonl")
    (tmp_path / "dir.jsonl").mkdir()
    with pytest.raises(DemonstrationsError, match="not a file"):
        load_instructions(recipe, tmp_path / "dir.jsonl")
