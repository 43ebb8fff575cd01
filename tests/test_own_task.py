"""A user's own goal task, networks and recipe: the library reads the task from its env (goal
dimension and box, episode length, success key, its own reward) and assumes nothing of Fetch."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from torchrl_goalmap import keys
from torchrl_goalmap.config import EnvConfig, load_recipe
from torchrl_goalmap.envs import describe_task, goal_box, make_env
from torchrl_goalmap.errors import ConfigError

ROOT = Path(__file__).parents[1]
TESTS = Path(__file__).parent
BASE = ROOT / "recipes" / "base.yaml"
USER_2D = ["env.task=UserPoint2d-v0", "env.gym_packages=[user_goal_env]"]
USER_3D = ["env.task=UserPoint3d-v0", "env.gym_packages=[user_goal_env]"]
SMALL = [
    "policy.source=train",
    "collector.frames_per_batch=40",
    "collector.total_frames=80",
    "evaluation.every_frames=0",
    "evaluation.train_episodes=2",
    "evaluation.goal_pairs_episodes=4",
    "evaluation.episodes=2",
    "optim.updates_per_batch=2",
    "buffer.batch_size=16",
    "policy.num_cells=[16]",
    "distance.steps=5",
    "logger.backend=none",
]


@pytest.fixture(autouse=True)
def user_modules(monkeypatch):
    monkeypatch.syspath_prepend(str(TESTS))


def _demos(tmp_path, goals, name="demos.jsonl"):
    path = tmp_path / name
    path.write_text(
        "".join(
            json.dumps({"instruction": f"place {i}", "goal": list(g)}) + "\n"
            for i, g in enumerate(goals)
        )
    )
    return path


def test_the_task_is_read_from_the_env():
    import user_goal_env

    two = describe_task(EnvConfig(task="UserPoint2d-v0", gym_packages=["user_goal_env"]))
    assert (two.goal_dim, two.episode_steps, two.success_key) == (2, 20, "success")
    assert torch.equal(two.goal_low, -torch.ones(2)) and torch.equal(two.goal_high, torch.ones(2))
    assert (two.reward_at_goal, two.reward_away) == (user_goal_env.AT_GOAL, user_goal_env.AWAY)
    three = describe_task(EnvConfig(task="UserPoint3d-v0", gym_packages=["user_goal_env"]))
    assert (three.goal_dim, three.episode_steps, three.success_key) == (3, 30, "is_success")
    maze = describe_task(
        EnvConfig(
            task="PointMaze_UMaze-v3",
            kwargs={"continuing_task": False},
            goal_low=[-1.25, -1.25],
            goal_high=[1.25, 1.25],
        )
    )
    assert (maze.goal_dim, maze.episode_steps, maze.success_key) == (2, 300, "success")
    assert maze.terminates_at_goal and maze.reward_range == (0.0, 1.0)
    reach = describe_task("FetchReach-v4")
    assert (reach.goal_dim, reach.episode_steps, reach.success_key) == (3, 50, "is_success")
    assert reach.reward_range == (-1.0, 0.0) and not reach.terminates_at_goal
    assert describe_task(two) is two  # a description is handed down as it is


def test_the_success_radius_is_the_envs_own_or_the_recipes():
    import user_goal_env

    user = describe_task(EnvConfig(task="UserPoint2d-v0", gym_packages=["user_goal_env"]))
    assert user.radius == user_goal_env.RADIUS  # where its compute_reward steps
    assert describe_task("FetchPush-v4").radius == 0.05  # Fetch's distance_threshold, exactly
    assert describe_task("PointMaze_UMaze-v3").radius == 0.45

    def dense():
        env = user_goal_env.PointGoalEnv(dim=2)
        env.compute_reward = lambda a, d, info: -np.linalg.norm(np.subtract(a, d), axis=-1)
        return env

    with pytest.raises(ConfigError, match="'env.success_radius'"):
        _ = describe_task(EnvConfig(task="dense", max_episode_steps=20), factory=dense).radius
    assert (
        describe_task(
            EnvConfig(task="dense", max_episode_steps=20, success_radius=0.2), factory=dense
        ).radius
        == 0.2
    )


def test_goalmap_task_prints_what_was_read_from_the_env(capsys):
    import user_goal_env

    from torchrl_goalmap.cli import main

    assert main(["task", str(BASE), *USER_2D, "env.max_episode_steps=25"]) == 0
    read = json.loads(capsys.readouterr().out)
    assert (read["id"], read["goal_dim"], read["episode_steps"]) == ("UserPoint2d-v0", 2, 25)
    assert (read["success_key"], read["success_radius"]) == ("success", user_goal_env.RADIUS)
    assert (read["reward_at_goal"], read["reward_away"]) == (user_goal_env.AT_GOAL, 3.0)
    assert (read["goal_low"], read["goal_high"], read["action_dim"]) == ([-1, -1], [1, 1], 2)
    assert main(["task", str(BASE), "env.task=NoSuchEnv-v0"]) == 2


@pytest.mark.parametrize("task, dim, steps", [("UserPoint2d-v0", 2, 20), ("UserPoint3d-v0", 3, 30)])
def test_episodes_run_to_the_tasks_length_and_success_reaches_is_success(task, dim, steps):
    from torchrl_goalmap.collectors.episodes import run_episodes

    env = make_env(EnvConfig(task=task, gym_packages=["user_goal_env"]), seed=0)
    (episode,) = run_episodes(env, None, 1)
    assert episode.shape == (steps,) and episode[keys.GOAL].shape == (steps, dim)
    assert episode["next", keys.SUCCESS].dtype == torch.float32  # a Python float in info
    reached = (episode["next", keys.ACHIEVED_GOAL] - episode[keys.GOAL]).norm(dim=-1) <= 0.1
    assert torch.equal(episode["next", keys.SUCCESS].bool().reshape(-1), reached)
    env.close()


def test_her_reward_is_the_envs_own_compute_reward():
    """buffer.reward=env: every relabelled reward is one the env's compute_reward pays, and
    none is the threshold form's; at the env's radius the threshold form gives the same
    successes (Fetch: rewards equal)."""
    import user_goal_env

    from torchrl_goalmap.workflows.train import train_policy

    recipe = load_recipe(BASE, [*USER_2D, *SMALL, "collector.total_frames=200"])
    seen = []
    result = train_policy(
        recipe,
        progress=False,
        callbacks=[lambda info: seen.append(info.env_steps)],
    )
    assert result.env_steps == 200 and seen  # the per-update callback ran
    from torchrl_goalmap.envs import as_task
    from torchrl_goalmap.training.factories import make_buffer

    task = as_task(recipe.env)
    buffer = make_buffer(recipe.buffer, task, torch.device("cpu"))
    env = make_env(task, seed=0)
    batch = env.rollout(60, break_when_any_done=False).reshape(-1)
    buffer.extend(batch)
    rewards = buffer.sample(512)["next", keys.REWARD].unique().tolist()
    assert set(rewards) <= {user_goal_env.AT_GOAL, user_goal_env.AWAY}, rewards
    env.close()


def test_fetch_env_reward_equals_the_threshold_form_at_the_envs_radius():
    from torchrl_goalmap.data.her import EnvGoalReward, SparseGoalReward

    task = describe_task("FetchPush-v4")
    low, high = task.box
    gen = torch.Generator().manual_seed(0)
    achieved = low + (high - low) * torch.rand(4096, 3, generator=gen)
    desired = achieved + 0.03 * torch.randn(4096, 3, generator=gen)
    from tensordict import TensorDict

    td = TensorDict({keys.GOAL: desired, ("next", keys.ACHIEVED_GOAL): achieved}, [4096])
    env_reward = EnvGoalReward(task.compute_reward)(td)
    threshold = SparseGoalReward(0.05)(td)
    assert 0.05 < (env_reward == 0).float().mean() < 0.95  # both kinds of transition
    assert torch.equal(env_reward, threshold)


@pytest.mark.slow
def test_a_user_goal_env_through_goalmap_run(tmp_path):
    """A user's GoalEnv module, registered by env.gym_packages, with 2-d goals, 20-step
    episodes and success under "success": train-policy, train-distance and evaluate."""
    demos = _demos(tmp_path, [[0.5, 0.5], [-0.5, 0.2], [0.1, -0.6]])
    out = tmp_path / "run"
    env = {"PYTHONPATH": str(TESTS), "MUJOCO_GL": "egl", "WANDB_MODE": "offline"}
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "torchrl_goalmap",
            "run",
            str(BASE),
            *USER_2D,
            *SMALL,
            f"instructions.demonstrations={demos}",
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=600,
        env={**__import__("os").environ, **env},
    )
    assert run.returncode == 0, run.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["task"] == "UserPoint2d-v0" and summary["episodes"] == 2
    assert summary["env_steps"] == 80


@pytest.mark.slow
def test_user_networks_by_import_path_train_save_and_reload(tmp_path):
    """policy.actor and policy.critic by import path: trained, recorded in the policy file,
    rebuilt by evaluate and follow; a recipe that does not name them cannot load the file."""
    from torchrl_goalmap.cli import main
    from torchrl_goalmap.modules.agent import load_policy

    demos = _demos(tmp_path, [[0.5, 0.5, 0.1], [-0.5, 0.2, 0.0]])
    parts = ["policy.actor=user_parts:actor", "policy.critic=user_parts:critic"]
    frames = ["collector.frames_per_batch=60", "collector.total_frames=120"]  # 30-step episodes
    args = [*USER_3D, *SMALL, *frames, *parts, f"instructions.demonstrations={demos}"]
    out = tmp_path / "run"
    assert main(["run", str(BASE), *args, "--out", str(out)]) == 0
    state = torch.load(out / "policy.pt", weights_only=True)
    assert state["actor_factory"] == "user_parts:actor"
    assert main(["evaluate", str(BASE), *args, "--out", str(out)]) == 0
    follow = ["follow", str(BASE), *args, "--instruction", "place 1", "--run", str(out)]
    assert main(follow) == 0
    recipe = load_recipe(BASE, [*USER_3D, f"instructions.demonstrations={demos}"])
    env = make_env(recipe.env)
    with pytest.raises(Exception, match="policy.actor"):
        load_policy(out / "policy.pt", env, "UserPoint3d-v0")
    agent, _ = load_policy(
        out / "policy.pt",
        env,
        "UserPoint3d-v0",
        actor="user_parts:actor",
        critic="user_parts:critic",
    )
    assert isinstance(agent.actor.module.mlp, torch.nn.Sequential)
    assert goal_box(recipe.env)[0].numel() == 3


@pytest.mark.slow
def test_a_user_logger_gets_every_stages_metrics_and_the_video(tmp_path):
    import user_parts

    from torchrl_goalmap.cli import main

    demos = _demos(tmp_path, [[0.5, 0.5], [-0.5, 0.2]])
    args = [*USER_2D, *SMALL, f"instructions.demonstrations={demos}"]
    args += ["logger.backend=user_parts:ListLogger", "evaluation.every_frames=40"]
    out = tmp_path / "run"
    user_parts.LOGGED.clear()
    assert main(["run", str(BASE), *args, "--out", str(out)]) == 0
    video = ["--video", str(tmp_path / "v.gif")]
    assert main(["evaluate", str(BASE), *args, "--out", str(out), *video]) == 0
    logged = {(exp, name.split("/")[0]) for exp, name, _, _ in user_parts.LOGGED}
    assert {("policy", "train"), ("policy", "eval"), ("policy", "loss")} <= logged, logged
    assert any(exp == "distance" for exp, *_ in user_parts.LOGGED)
    videos = [v for exp, _, v, _ in user_parts.LOGGED if exp == "evaluate" and isinstance(v, tuple)]
    assert videos and len(videos[0]) == 5  # (1, T, C, H, W)
    assert not (out / "metrics" / "policy").exists()  # the user's logger, not the CSV one


@pytest.mark.parametrize(
    "override, message",
    [
        (["env.task=NoSuchEnv-v0"], "env.task"),
        (["env.gym_packages=[no_such_module]"], "env.gym_packages"),
        (["env.task=CartPole-v1"], "env.task"),
        (["env.kwargs={no_such_kwarg: 1}"], "env.kwargs"),
        (["env.success_key=nope", *USER_2D], "env.success_key"),
        (["env.goal_low=[0, 0, 0]", "env.goal_high=[1, 1, 1]", *USER_2D], "env.goal_low"),
        (["policy.actor=user_parts"], "policy.actor"),
        (["policy.actor=no_such_module:actor"], "policy.actor"),
        (["policy.actor=user_parts:missing"], "policy.actor"),
        (["policy.actor=user_parts:not_a_module"], "policy.actor"),
        (["policy.actor=user_parts:wrong_shape"], "policy.actor"),
        (["collector.frames_per_batch=30", *USER_2D], "collector.frames_per_batch"),
        (["logger.backend=mlflow"], "logger.backend"),
        (["logger.backend=user_parts:missing"], "logger.backend"),
        (["logger.backend=user_parts:not_a_logger"], "logger.backend"),
        (["logger.backend=user_parts:raising_logger"], "no tracking server"),
        (["logger.backend="], "no value"),
    ],
)
def test_bad_user_parts_are_one_line_and_exit_2(override, message, tmp_path, capsys):
    from torchrl_goalmap.cli import main

    args = (
        [*SMALL, *override] if "env.task" in " ".join(override) else [*USER_2D, *SMALL, *override]
    )
    demos = _demos(tmp_path, [[0.5, 0.5]])
    status = main(
        [
            "train-policy",
            str(BASE),
            *args,
            f"instructions.demonstrations={demos}",
            "--out",
            str(tmp_path / "r"),
        ]
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert status == 2 and len(err) == 1 and message in err[0], err
    assert not (tmp_path / "r").exists()  # refused: no run directory left behind


def test_the_refusal_hold_keeps_the_arm_still_under_an_action_space_whose_zero_moves_it():
    """A polar action space (user_parts.polar_step): the policy's zero is half a step east.
    A refused instruction holds with the action the transform maps to "no displacement"."""
    from tensordict.nn import TensorDictModule

    from torchrl_goalmap.envs.action_spaces import hold_action
    from torchrl_goalmap.modules.agent import make_agent
    from torchrl_goalmap.modules.pipeline import hold_if_not_understood

    env = make_env("FetchReach-v4", seed=0, action_frame="user_parts:polar_step")
    actor = make_agent(env, [16]).actor
    refuse = TensorDictModule(
        lambda goal: torch.zeros(goal.shape[:-1] + (1,), dtype=torch.bool),
        in_keys=[keys.GOAL],
        out_keys=[keys.UNDERSTOOD],
    )
    from tensordict.nn import TensorDictSequential

    moved = {}
    for name, still in (("zero", None), ("hold", hold_action(env))):
        policy = TensorDictSequential(actor, refuse, hold_if_not_understood(still))
        episode = env.rollout(20, policy)
        path = episode["next", keys.ACHIEVED_GOAL]
        moved[name] = (path[-1] - episode[keys.ACHIEVED_GOAL][0]).norm().item()
    assert moved["zero"] > 0.05, moved  # the zero action walks the gripper away
    assert moved["hold"] < 0.005, moved  # the hold keeps it where it was
    env.close()


def test_a_user_action_transform_that_is_not_one_is_exit_2(tmp_path, capsys):
    from torchrl_goalmap.cli import main

    demos = _demos(tmp_path, [[1.3, 0.75, 0.55]])
    for value, message in (
        ("user_parts:not_a_transform", "Transform"),
        ("no_such_frame", "env.action_transform"),
        ("user_parts:needs_arguments", "no arguments"),
        ("user_parts:leaf_spec_step", "transform_action_spec"),
    ):
        args = [*SMALL, "collector.frames_per_batch=50", f"env.action_transform={value}"]
        args.append(f"instructions.demonstrations={demos}")
        assert main(["train-policy", str(BASE), *args, "--out", str(tmp_path / "r")]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and message in err[0], err


@pytest.mark.parametrize("reward, at_goal", [("env", 1.0), ("threshold", 0.0)])
def test_a_relabelled_goal_reached_is_terminal_where_episodes_end_at_the_goal(reward, at_goal):
    """PointMaze with continuing_task=False: a transition is terminal exactly when it earns
    the buffer's own at-goal reward (the env's 1, or the threshold form's 0)."""
    from torchrl_goalmap.training.factories import make_buffer

    recipe = load_recipe(
        ROOT / "recipes" / "point_maze_umaze.yaml",
        [f"buffer.reward={reward}", "buffer.reward_threshold=0.45"],
    )
    task = describe_task(recipe.env)
    buffer = make_buffer(recipe.buffer, task, torch.device("cpu"))
    assert buffer.terminal_reward == at_goal
    env = make_env(task, seed=0)
    buffer.extend(env.rollout(900, break_when_any_done=False).reshape(-1))
    sample = buffer.sample(2000)
    r, terminated = (
        sample["next", keys.REWARD].reshape(-1),
        sample["next", "terminated"].reshape(-1),
    )
    assert r.unique().tolist() == sorted({at_goal, 1.0 - at_goal if reward == "env" else -1.0})
    assert torch.equal(terminated, r == at_goal)
    env.close()


@pytest.mark.slow
def test_a_user_encoder_through_adapt_and_follow_reads_instructions_as_typed(tmp_path):
    """instructions.encoder=user_parts:letters: adapt trains the head on its embeddings, and
    follow hands it an instruction no demonstration used, as typed."""
    import user_parts

    from torchrl_goalmap.cli import main

    recipe = str(ROOT / "recipes" / "fetch_reach.yaml")
    enc = ["instructions.encoder=user_parts:letters", "distance.steps=50"]
    out = tmp_path / "adapt"
    assert (
        main(["adapt", recipe, "--demos", "fetch_reach_places.jsonl", *enc, "--out", str(out)]) == 0
    )
    summary = json.loads((out / "summary.json").read_text())
    assert summary["demonstrations"] > 0
    user_parts.SEEN.clear()
    new = "somewhere far to the left, up high"
    assert main(["follow", recipe, *enc, "--instruction", new]) == 0
    assert new in user_parts.SEEN
    # without a demonstrated goal, success is the chosen goal reached within the task's radius
    from torchrl_goalmap.workflows.follow import follow

    for radius, success in ((10.0, True), (1e-9, False)):
        cfg = load_recipe(recipe, [*enc, f"env.success_radius={radius}"])
        result = follow(cfg, new, distance_from=str(out))
        assert result["target_goal"] is None and result["success"] is success


def test_a_user_encoder_that_is_not_one_is_one_line(tmp_path, capsys):
    from torchrl_goalmap.cli import main

    recipe = str(ROOT / "recipes" / "fetch_reach.yaml")
    for value, message in (
        ("user_parts:not_an_encoder", "float tensor"),
        ("user_parts:nowhere", "instructions.encoder"),
        ("words", "instructions.encoder"),
    ):
        args = [
            "adapt",
            recipe,
            "--demos",
            "fetch_reach_places.jsonl",
            f"instructions.encoder={value}",
        ]
        assert main([*args, "--out", str(tmp_path / "a")]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and message in err[0], err


def test_the_oracle_runs_in_the_recipes_env_and_evaluation_checks_the_action_frame(
    tmp_path, monkeypatch
):
    """Pipeline and oracle follow the instructions in the same env (the recipe's env section:
    kwargs, length, success key, box), and a policy of another action space is refused."""
    from torchrl_goalmap.cli import main
    from torchrl_goalmap.errors import ConfigError
    from torchrl_goalmap.workflows import common

    demos = _demos(tmp_path, [[0.5, 0.5]])
    args = [*USER_2D, *SMALL, "env.max_episode_steps=10", f"instructions.demonstrations={demos}"]
    out = tmp_path / "run"
    assert (
        main(["train-policy", str(BASE), *args, "collector.frames_per_batch=20", "--out", str(out)])
        == 0
    )
    assert main(["train-distance", str(BASE), *args, "--out", str(out)]) == 0
    made = []
    make_env = common.make_env
    monkeypatch.setattr(
        common, "make_env", lambda env, **kw: made.append(env) or make_env(env, **kw)
    )
    recipe = load_recipe(BASE, [*args, "evaluation.episodes=2"])
    assert main(["evaluate", str(BASE), *args, "evaluation.episodes=2", "--out", str(out)]) == 0
    # both in the recipe's env: its section described once, handed down
    assert len(made) == 2 and made[0] is made[1], made
    assert made[0].kwargs == recipe.env.kwargs and made[0].episode_steps == 10
    with pytest.raises(ConfigError, match="action frame"):
        from torchrl_goalmap.workflows.run import stage_evaluate

        stage_evaluate(load_recipe(BASE, [*args, "env.action_frame=half_gain"]), out)
    kept = (out / "recipe.yaml").read_bytes()
    monkeypatch.undo()
    refused = ["evaluate", str(BASE), *args, "env.action_frame=half_gain", "--out", str(out)]
    assert main(refused) == 2
    assert (out / "recipe.yaml").read_bytes() == kept  # the run's recipe as it was
