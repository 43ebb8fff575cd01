"""Every recipe runs end to end with tiny overrides and leaves a complete run directory."""

import json
from pathlib import Path

import pytest
import torch

from torchrl_goalmap.assets import zoo_index
from torchrl_goalmap.cli import TRAINING_ONLY_KEYS, main
from torchrl_goalmap.config import load_recipe
from torchrl_goalmap.envs import TASKS

RECIPES = [
    p
    for p in sorted((Path(__file__).parents[1] / "recipes").glob("*.yaml"))
    if p.name != "base.yaml"
]
TINY = [
    "policy.source=train",
    "collector.total_frames=100",
    "collector.frames_per_batch=100",
    "evaluation.every_frames=0",
    "evaluation.train_episodes=1",
    "evaluation.goal_pairs_episodes=3",
    "optim.updates_per_batch=2",
    "buffer.batch_size=16",
    "policy.num_cells=[16]",
    "distance.steps=5",
    "evaluation.episodes=2",
]
# TINY for the zoo's policy: none of the keys only training reads (the CLI refuses them there)
ZOO_TINY = [o for o in TINY[1:] if not o.startswith(TRAINING_ONLY_KEYS)]
SUMMARY_KEYS = {
    # where the figures come from (record.write_result, every result file's writer)
    "commit",
    "library",
    "machine",
    "task",
    "env_steps",
    "wall_time_s",
    "success_rate",
    "oracle_success_rate",
    "goal_error_m",
    "episodes",
}


@pytest.mark.parametrize("device", ["auto", "cpu"])
@pytest.mark.parametrize("recipe", RECIPES, ids=lambda p: p.name)
def test_recipe_smoke_runs(recipe, device, tmp_path):
    if device == "cpu" and not torch.cuda.is_available():
        pytest.skip("auto is cpu on this machine: the auto case runs it")
    out = tmp_path / "run"
    # One worker of the recipe's envs, an episode each: starting worker processes is most of a
    # tiny run's time, and the recipes' multi-process layouts are tested in test_collection
    # (which holds that every recipe's layout is among those it tests).
    collector = load_recipe(recipe).collector
    frames = max(50 * collector.envs_per_worker, 100)
    sized = [
        "collector.workers=1",
        f"collector.total_frames={frames}",
        f"collector.frames_per_batch={frames}",
    ]
    run = ["run", str(recipe), *TINY, *sized, f"device={device}", "--out", str(out)]
    assert main(run) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert SUMMARY_KEYS <= set(summary)
    assert summary["episodes"] == 2 and summary["env_steps"] == frames
    for name in ("recipe.yaml", "policy.pt", "goal_pairs.pt", "distance_head.pt"):
        assert (out / name).exists(), name
    assert list((out / "metrics").rglob("*.csv")), "CSV metrics written"


def test_wandb_offline_backend(tmp_path, monkeypatch):
    monkeypatch.setenv("WANDB_MODE", "offline")
    out = tmp_path / "run"
    reach = next(p for p in RECIPES if p.name == "fetch_reach.yaml")
    assert main(["train-policy", str(reach), *TINY, "logger.backend=wandb", "--out", str(out)]) == 0
    assert list((out / "metrics").rglob("*.wandb")), "an offline wandb run was written"


ZOO_RECIPES = [p for p in RECIPES if load_recipe(p).policy.source == "zoo"]


@pytest.mark.parametrize("recipe", ZOO_RECIPES, ids=lambda p: p.name)
def test_zoo_recipes_run_with_no_policy_training(recipe, tmp_path):
    out = tmp_path / "run"
    assert (
        main(["run", str(recipe), "distance.steps=5", "evaluation.episodes=2", "--out", str(out)])
        == 0
    )
    stages = json.loads((out / "stages.json").read_text())
    assert (
        stages["train_policy"]["source"] == "zoo" and stages["train_policy"]["wall_time_s"] == 0.0
    )
    assert not list((out / "metrics").rglob("policy/**/*.csv")), "no policy training ran"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["episodes"] == 2
    assert summary["env_steps"] == zoo_index()[load_recipe(recipe).env.task]["env_steps"], (
        "the zoo policy's"
    )


def test_every_task_recipe_defaults_to_the_zoo():
    tasks = {load_recipe(p).env.task for p in ZOO_RECIPES}
    assert tasks == set(TASKS)


@pytest.mark.parametrize(
    "override, message",
    [
        (
            "policy.source=borrow",
            "'policy.source': 'borrow' is not a valid choice; valid: train, zoo",
        ),
        (
            "env.action_frame=mirror_y",
            "acts in action frame 'identity'; this recipe asks for env.action_frame='mirror_y'",
        ),
    ],
)
def test_bad_policy_source_is_a_clear_error(tmp_path, capsys, override, message):
    reach = next(p for p in RECIPES if p.name == "fetch_reach.yaml")
    assert (
        main(["train-policy", str(reach), "policy.source=zoo", override, "--out", str(tmp_path)])
        == 2
    )
    assert message in capsys.readouterr().err


def test_task_missing_from_the_zoo_is_a_clear_error(tmp_path, capsys, monkeypatch):
    index = {k: v for k, v in zoo_index().items() if k != "FetchSlide-v4"}
    monkeypatch.setattr("torchrl_goalmap.assets.zoo_index", lambda: index)
    reach = next(p for p in RECIPES if p.name == "fetch_reach.yaml")
    assert (
        main(
            [
                "train-policy",
                str(reach),
                "policy.source=zoo",
                "env.task=FetchSlide-v4",
                "instructions.demonstrations=fetch_slide_places.jsonl",  # in Slide's goal box
                "--out",
                str(tmp_path),
            ]
        )
        == 2
    )
    assert (
        "no zoo policy for 'FetchSlide-v4'; the zoo has: FetchReach-v4" in capsys.readouterr().err
    )


def test_tensorboard_backend_writes_the_same_metric_names(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    out = tmp_path / "run"
    reach = next(p for p in RECIPES if p.name == "fetch_reach.yaml")
    args = [*TINY, "evaluation.every_frames=100", "logger.backend=tensorboard", "--out", str(out)]
    assert main(["train-policy", str(reach), *args]) == 0
    events = list((out / "metrics").rglob("events.out.tfevents.*"))
    assert events, "a TensorBoard event file was written"
    acc = EventAccumulator(str(events[0].parent))
    acc.Reload()
    assert {"eval/success_rate", "loss/actor", "loss/critic"} <= set(acc.Tags()["scalars"])


def test_evaluate_video_writes_the_pipelines_episodes(tmp_path):
    out = tmp_path / "run"
    reach = next(p for p in RECIPES if p.name == "fetch_reach.yaml")
    assert main(["run", str(reach), *ZOO_TINY, "distance.steps=5", "--out", str(out)]) == 0
    video = tmp_path / "eval.mp4"
    assert main(["evaluate", str(reach), *ZOO_TINY, "--out", str(out), "--video", str(video)]) == 0
    assert video.exists() and video.stat().st_size > 1000
    import imageio.v2 as imageio

    from torchrl_goalmap.envs import describe_task
    from torchrl_goalmap.workflows import load_instructions

    recipe = load_recipe(reach, ZOO_TINY)
    rendered = min(len(load_instructions(recipe)), 8, recipe.evaluation.episodes)
    steps = describe_task(recipe.env).episode_steps
    # each episode's start and the state after every one of its steps
    assert imageio.get_reader(str(video)).count_frames() == rendered * (steps + 1)


def test_follow_plans_an_instruction_as_evaluate_does(tmp_path):
    """Each instruction planned alone (``follow``) and among all of a run's (``evaluate``): the
    same goal, whatever else drew from torch's generator in either command."""
    from torchrl_goalmap.workflows.follow import follow

    out = tmp_path / "run"
    reach = next(p for p in RECIPES if p.name == "fetch_reach.yaml")
    assert main(["run", str(reach), *ZOO_TINY, "distance.steps=50", "--out", str(out)]) == 0
    rows = json.loads((out / "summary.json").read_text())["per_instruction"]
    recipe = load_recipe(reach, ZOO_TINY)
    for row in rows:
        alone = follow(recipe, row["instruction"], run_dir=str(out))
        torch.testing.assert_close(
            torch.tensor(alone["chosen_goal"]), torch.tensor(row["chosen_goal"]), atol=1e-6, rtol=0
        )
