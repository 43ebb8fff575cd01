"""Property tests of what the user hands the library: recipes and the planner's inputs.

hypothesis runs a fixed, seeded number of examples (``derandomize``) so CI stays deterministic.
"""

import json
import math
import shutil

import pytest
import torch
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from torchrl.checkpoint import Checkpoint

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


# --- demonstrations files

goal_values = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(-1e6, 1e6),
    st.floats(0.5, 1.5),
    st.integers(-(2**70), 2**70),
    st.text(max_size=5),
    st.none(),
)
instruction_values = st.one_of(
    st.text(max_size=30),
    st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=5),
    st.integers(),
    st.none(),
    st.booleans(),
)
demo_lines = st.one_of(
    st.builds(
        lambda i, g: json.dumps({"instruction": i, "goal": g}),
        instruction_values,
        st.lists(goal_values, max_size=5),
    ),
    st.builds(lambda i: json.dumps({"instruction": i}), instruction_values),
    st.text(max_size=40),
    st.just('{"instruction": "a", "goal": [1.3, 0.75, 0.5]}'),
    st.just('{"instruction": "a", "goal": [1.1, 0.6, 0.45]}'),  # a conflicting duplicate
    st.just('{"instruction": "b", "goal": [101.3, 0.75, 0.5]}'),  # 100 m outside the box
    st.just("[" * 5000),
)


@pytest.mark.slow
@FUZZ
@given(st.lists(demo_lines, max_size=8), st.sampled_from(["auto", "symbolic", "numeric"]))
def test_any_demonstrations_file_is_a_set_or_one_line(tmp_path, lines, encoder):
    from torchrl_goalmap.data.instructions import load_demonstrations
    from torchrl_goalmap.envs import goal_box
    from torchrl_goalmap.errors import DemonstrationsError

    path = tmp_path / "demos.jsonl"
    path.write_text("\n".join(lines), encoding="utf-8", errors="surrogatepass")
    box = goal_box("FetchReach-v4")
    try:
        demos = load_demonstrations(path, encoder=encoder, goal_box=box)
    except DemonstrationsError as err:
        assert "\n" not in str(err)
        return
    goals = demos.goals
    assert torch.isfinite(goals).all()
    margin = 0.05 + 1e-6
    assert ((goals >= box[0] - margin) & (goals <= box[1] + margin)).all()


def test_binary_huge_and_directory_demonstrations_are_one_line(tmp_path, monkeypatch):
    from torchrl_goalmap.data import instructions as module
    from torchrl_goalmap.errors import DemonstrationsError

    (tmp_path / "bin.jsonl").write_bytes(b"\xff\xfe\x00\x81" * 10)
    (tmp_path / "dir.jsonl").mkdir()
    (tmp_path / "huge.jsonl").write_text('{"instruction": "a", "goal": [1.3, 0.7, 0.5]}\n' * 50)
    monkeypatch.setattr(module, "MAX_DEMOS_BYTES", 1000)
    for name, message in (("bin", "UTF-8"), ("dir", "not a file"), ("huge", "at most")):
        with pytest.raises(DemonstrationsError, match=message):
            module.load_demonstrations(tmp_path / f"{name}.jsonl")


# --- instructions typed at `goalmap follow`

typed = st.one_of(
    st.text(max_size=60),
    st.text(alphabet=st.characters(codec="utf-8"), max_size=60),
    st.text(alphabet=st.characters(max_codepoint=31), max_size=20),  # control characters
    st.builds(lambda xs: json.dumps(xs), st.lists(st.floats(allow_nan=True), max_size=6)),
    st.builds(lambda s: "[" + s, st.text(max_size=20)),
    st.sampled_from(["", "   ", "x" * 100_000, "[left", "[]", "[true, 1]", "[1e999, 0]"]),
)


@pytest.fixture(scope="module")
def typed_sets():
    """A symbolic, a numeric and an English set, with a planner over a random head each."""
    from torchrl_goalmap.data.instructions import load_demonstrations
    from torchrl_goalmap.envs import goal_box
    from torchrl_goalmap.modules import CEMGoalPlanner, DistanceHead

    low, high = goal_box("FetchReach-v4")
    out = []
    for name, encoder in (
        ("fetch_reach_places.jsonl", "auto"),
        ("fetch_reach_codes_train.jsonl", "auto"),
        ("fetch_reach_english_train.jsonl", "language"),
    ):
        demos = load_demonstrations(name, encoder=encoder)
        torch.manual_seed(0)
        head = DistanceHead(demos.embedding_dim, low, high, (8,))
        planner = CEMGoalPlanner(head, low, high, population=16, elites=4, iterations=2)
        out.append((demos, planner))
    return out


@pytest.mark.slow
@FUZZ
@given(typed)
def test_any_typed_instruction_is_planned_refused_or_one_line(typed_sets, text):
    from torchrl_goalmap.errors import DemonstrationsError
    from torchrl_goalmap.workflows.common import plan_instructions
    from torchrl_goalmap.workflows.follow import parse_instruction

    try:
        instruction = parse_instruction(text)
    except DemonstrationsError as err:
        assert "\n" not in str(err)
        return
    for demos, planner in typed_sets:
        (row,) = plan_instructions(demos, planner, [instruction])
        assert isinstance(row["understood"], bool)
        if row["understood"]:
            assert all(math.isfinite(x) for x in row["chosen_goal"])


# --- checkpoint files


def _evil_pickle(path, marker):
    import pickle

    class Evil:
        def __reduce__(self):
            return (open, (str(marker), "w"))

    path.write_bytes(pickle.dumps({"format": "x", "payload": Evil()}))


checkpoint_bodies = st.one_of(
    st.binary(max_size=200),
    st.builds(
        lambda d: ("dict", d),
        st.dictionaries(
            st.sampled_from(["format", "task", "actor", "state_dict", "embedding_dim", "x"]),
            st.one_of(st.integers(), st.text(max_size=8), st.none(), st.just("FORMAT")),
            max_size=5,
        ),
    ),
    st.integers(0, 400).map(lambda n: ("truncated", n)),
)


@pytest.mark.slow
@FUZZ
@given(checkpoint_bodies, st.sampled_from(["policy", "distance", "pairs", "train_state"]))
def test_any_checkpoint_file_loads_or_is_one_line(tmp_path, body, kind):
    from torchrl_goalmap import checkpoint
    from torchrl_goalmap.assets import zoo_path
    from torchrl_goalmap.data.goal_pairs import load_goal_pairs
    from torchrl_goalmap.envs import make_env
    from torchrl_goalmap.errors import GoalmapError
    from torchrl_goalmap.modules.agent import load_policy
    from torchrl_goalmap.modules.distance_head import load_distance_head
    from torchrl_goalmap.training.checkpointer import RunCheckpoint

    path = tmp_path / "file.pt"
    formats = {
        "policy": checkpoint.POLICY_FORMAT,
        "distance": checkpoint.DISTANCE_FORMAT,
        "pairs": "",
        "train_state": "",
    }
    if isinstance(body, bytes):
        path.write_bytes(body)
    elif body[0] == "dict":
        d = {k: formats[kind] if v == "FORMAT" else v for k, v in body[1].items()}
        torch.save(d, path)
    else:
        path.write_bytes(zoo_path("FetchReach-v4").read_bytes()[: body[1]])
    try:
        if kind == "policy":
            load_policy(path, make_env("FetchReach-v4", seed=0), "FetchReach-v4")
        elif kind == "distance":
            load_distance_head(path, 8)
        elif kind == "pairs":
            load_goal_pairs(path)
        else:  # one part of a training checkpoint
            run = tmp_path / "run"
            shutil.rmtree(run, ignore_errors=True)
            checkpoints = RunCheckpoint(run, "train")
            found = checkpoints.save(0, {"updater": torch.nn.Linear(2, 1)}, {"env_steps": 0})
            part = found / Checkpoint.manifest(found)["components"]["updater"]["path"]
            shutil.copy(path, part / "state.pt")
            checkpoints.restore({"updater": torch.nn.Linear(2, 1)})
    except GoalmapError as err:
        assert "\n" not in str(err)


def test_a_pickle_that_runs_code_is_refused_by_every_loader(tmp_path):
    from torchrl_goalmap import checkpoint
    from torchrl_goalmap.errors import CheckpointError

    marker = tmp_path / "ran"
    _evil_pickle(tmp_path / "evil.pt", marker)
    with pytest.raises(CheckpointError, match="corrupt or not a torch file"):
        checkpoint.read(tmp_path / "evil.pt")
    assert not marker.exists()
