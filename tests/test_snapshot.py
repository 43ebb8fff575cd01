"""An env's and a process's random state as a checkpoint holds it: restored into a fresh env,
the reset it was taken before happens again, and every step after it, to the bit."""

from pathlib import Path

import numpy as np
import pytest
import torch

from torchrl_goalmap.config import load_recipe
from torchrl_goalmap.envs import make_env
from torchrl_goalmap.envs.snapshot import (
    env_state,
    load_env_state,
    load_process_rng_state,
    process_rng_state,
    resumable_envs,
)
from torchrl_goalmap.errors import CheckpointError

ROOT = Path(__file__).parents[1]
USER_TASK = [
    "env.task=UserPoint2d-v0",
    "env.gym_packages=[user_goal_env]",
    "env.success_key=success",
]


def _env(which: str, seed: int):
    if which == "maze":
        return make_env(
            load_recipe(ROOT / "recipes" / "point_maze_umaze.yaml", []).env,
            seed=seed,
            resumable=True,
        )
    if which == "user":
        return make_env(load_recipe(None, USER_TASK).env, seed=seed, resumable=True)
    return make_env(which, seed=seed, resumable=True)


@pytest.mark.parametrize("which", ["FetchPush-v4", "maze", "user"])
def test_a_saved_reset_replays_in_a_fresh_env_with_every_step_after_it(which):
    torch.manual_seed(0)
    env = _env(which, seed=3)
    steps = env.goal_task.episode_steps  # a maze's episodes may end sooner, at the goal
    run = env.rollout(2 * steps + 7, break_when_any_done=False)  # two episodes and a bit
    saved = env.transform.state_dict()  # as a collector hands it to a checkpoint
    start = run["is_init"].squeeze(-1).nonzero().flatten()[-1].item()  # the last episode's
    assert start > 0 and bool(next(iter(saved.values()))["mid_episode"])
    fresh = _env(which, seed=99)  # another seed: only the restored state can make them agree
    fresh.transform.load_state_dict(saved)
    td = fresh.reset()
    last = run[start:]
    for key in ("observation", "goal", "achieved_goal"):
        assert torch.equal(td[key], last[0][key]), key
    for t in range(len(last)):
        td["action"] = last[t]["action"]
        td = fresh.step(td)
        assert torch.equal(td["next", "observation"], last[t]["next", "observation"]), t
        td = td["next"]


def test_the_state_of_another_env_is_refused():
    push, maze = _env("FetchPush-v4", 0), _env("maze", 0)
    push.reset()
    with pytest.raises(CheckpointError, match="not the one that was saved"):
        load_env_state(resumable_envs(maze)[0].env, env_state(resumable_envs(push)[0].env))


def test_process_generators_come_back_as_they_were():
    import random

    saved = process_rng_state()
    first = (torch.rand(3), np.random.rand(3), random.random())
    load_process_rng_state(saved)
    again = (torch.rand(3), np.random.rand(3), random.random())
    assert torch.equal(first[0], again[0]) and np.array_equal(first[1], again[1])
    assert first[2] == again[2]


def test_an_observation_zeroed_in_place_leaves_the_instruction_table_whole():
    from torchrl_goalmap.workflows.train import load_instructions

    iset = load_instructions(load_recipe(ROOT / "recipes" / "fetch_reach.yaml", []))
    env = make_env(
        "FetchReach-v4", seed=0, instructions=iset, instruction_order="cycle", resumable=True
    )
    codes = iset.codes.clone()
    for _ in range(2 * len(iset)):
        env.reset().zero_()  # what a collector's reset does to its carrier
    assert torch.equal(iset.codes, codes)


def test_the_resume_message_names_what_keeps_a_resume_from_the_bit():
    from torchrl_goalmap.training.policy import resume_message

    state = {"collector_saved": True, "inexact": None}
    exact = load_recipe(None, [])
    assert resume_message(Path("ck"), 100, state, exact.collector, "csv").endswith(
        "to the bit (every part of its state as saved)"
    )
    asynchronous = load_recipe(None, ["collector.workers=2", "collector.kind=async"])
    line = resume_message(
        Path("ck"), 100, {"collector_saved": False, "inexact": None}, asynchronous.collector, "csv"
    )
    assert "not to the bit: collector.kind=async" in line
    mid = {"collector_saved": False, "inexact": "an episode was in progress at the checkpoint"}
    assert "episode was in progress" in resume_message(Path("ck"), 100, mid, exact.collector, "csv")
    tb = load_recipe(None, ["logger.backend=tensorboard"])
    line = resume_message(Path("ck"), 100, state, tb.collector, tb.logger.backend)
    assert "logger.backend=tensorboard" in line


def test_only_a_training_runs_envs_carry_the_resume_wrappers():
    from torchrl_goalmap.envs import EnvFactory
    from torchrl_goalmap.envs.snapshot import ResumeState

    def wrapped(env) -> tuple[int, bool]:
        return len(resumable_envs(env)), any(isinstance(t, ResumeState) for t in env.transform)

    assert wrapped(make_env("FetchReach-v4", seed=0)) == (0, False)  # evaluate, follow, record
    envs = EnvFactory("FetchReach-v4")
    assert wrapped(envs(0)) == (1, True) and wrapped(envs(0, num_envs=2)) == (2, True)
    assert wrapped(envs.evaluation(1)) == (1, True)
