"""Property tests of what the user hands the library: recipes and the planner's inputs.

hypothesis runs a fixed, seeded number of examples (``derandomize``) so CI stays deterministic.
"""

import math

import pytest
import torch
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from torchrl_goalmap.config import Recipe, load_recipe
from torchrl_goalmap.errors import ConfigError

FUZZ = settings(
    max_examples=40,
    derandomize=True,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)

scalars = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(2**70), 2**70),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=20),
)
trees = st.recursive(
    scalars,
    lambda kids: st.one_of(
        st.lists(kids, max_size=4), st.dictionaries(st.text(max_size=12), kids, max_size=4)
    ),
    max_leaves=20,
)
SECTIONS = [
    "seed",
    "env",
    "policy",
    "collector",
    "buffer",
    "optim",
    "loss",
    "planner",
    "distance",
    "evaluation",
    "checkpoint",
    "logger",
    "instructions",
    "baseline",
    "exploration",
]


@pytest.mark.slow
@FUZZ
@given(st.dictionaries(st.sampled_from(SECTIONS), trees, max_size=4))
def test_any_yaml_tree_is_a_recipe_or_one_config_error(tmp_path, data):
    path = tmp_path / "r.yaml"
    path.write_text(yaml.safe_dump(data, allow_unicode=True))
    try:
        recipe = load_recipe(path)
    except ConfigError as err:
        assert "\n" not in str(err)
    else:
        assert isinstance(recipe, Recipe)


KEYS = [
    "buffer.batch_size",
    "loss.gamma",
    "optim.lr_actor",
    "planner.population",
    "planner.elites",
    "planner.tolerance",
    "distance.steps",
    "buffer.her_ratio",
    "seed",
    "collector.workers",
    "policy.num_cells",
    "distance.output",
    "env.task",
    "collector.kind",
]


@pytest.mark.slow
@FUZZ
@given(st.sampled_from(KEYS), st.one_of(scalars, st.lists(st.integers(-5, 5), max_size=3)))
def test_any_override_is_valid_or_one_config_error(key, value):
    try:
        recipe = load_recipe(
            None, [f"{key}={yaml.safe_dump(value).strip().removesuffix('...').strip()}"]
        )
    except ConfigError as err:
        assert "\n" not in str(err)
        return
    for section in ("loss", "optim", "buffer", "planner"):  # what was accepted is in range
        for name, v in vars(getattr(recipe, section)).items():
            if isinstance(v, float):
                assert math.isfinite(v), (section, name, v)
    assert recipe.planner.elites <= recipe.planner.population


@pytest.mark.parametrize(
    "text",
    [
        "!!python/object/apply:os.system ['touch /tmp/x']",
        "a: &a [*a]",
        "\x00\x01\x02",
        "- 1\n- 2",
        "",
    ],
)
def test_hostile_recipe_files_are_one_line(tmp_path, text):
    path = tmp_path / "r.yaml"
    path.write_text(text)
    try:
        load_recipe(path)
    except ConfigError as err:
        assert "\n" not in str(err)


def test_binary_directory_and_huge_recipes_are_one_line(tmp_path):
    (tmp_path / "bin.yaml").write_bytes(b"\xff\xfe\x00\x81" * 10)
    (tmp_path / "dir.yaml").mkdir()
    (tmp_path / "huge.yaml").write_text("seed: 0\n" + "# x\n" * 400_000)
    for name, message in (
        ("bin.yaml", "UTF-8"),
        ("dir.yaml", "not a file"),
        ("huge.yaml", "at most"),
    ):
        with pytest.raises(ConfigError, match=message):
            load_recipe(tmp_path / name)


@pytest.mark.slow
@FUZZ
@given(st.sampled_from(["random", "nan", "constant", "huge"]), st.integers(0, 2**16))
def test_the_planner_stays_in_the_box_or_refuses(kind, seed):
    from torchrl_goalmap.modules import CEMGoalPlanner, DistanceHead

    torch.manual_seed(seed)
    low, high = torch.tensor([1.0, 0.4, 0.4]), torch.tensor([1.5, 1.1, 0.9])
    head = DistanceHead(4, low, high, (8,))
    with torch.no_grad():
        for p in head.parameters():
            if kind == "nan":
                p.fill_(float("nan"))
            elif kind == "constant":
                p.zero_()
            elif kind == "huge":
                p.mul_(1e30)
    planner = CEMGoalPlanner(
        head, low, high, population=32, elites=4, iterations=3, refusal_threshold=0.2
    )
    goal, dist = planner.plan(torch.randn(5, 4))
    out_of_box = ~torch.isfinite(goal).all(-1) | ((goal < low) | (goal > high)).any(-1)
    refused = ~(dist.squeeze(-1) <= 0.2)  # a NaN distance is never under the threshold
    assert not (out_of_box & ~refused).any(), (goal, dist)
