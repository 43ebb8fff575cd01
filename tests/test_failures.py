"""A user's part that fails, through the CLI in a subprocess: what is printed, the exit status,
what is kept, and the resume after the fix; and the defaults a user's task gets from its own
description (episode length, goal box, success radius)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from torchrl_goalmap.run_files import CHECKPOINT_DIR, POLICY_FILE
from torchrl_goalmap.training.checkpointer import RunCheckpoint

pytestmark = pytest.mark.slow

ROOT = Path(__file__).parents[1]
TESTS = Path(__file__).parent
BASE = str(ROOT / "recipes" / "base.yaml")
SMALL = [
    "policy.num_cells=[16]",
    "optim.updates_per_batch=2",
    "buffer.batch_size=16",
    "evaluation.train_episodes=2",
    "evaluation.goal_pairs_episodes=2",
    "logger.backend=csv",
]
USER = ["env.gym_packages=[user_failing_env]"]


def goalmap(*args, env=None, timeout=300):
    full = {**os.environ, "PYTHONPATH": str(TESTS), "OMP_NUM_THREADS": "1", **(env or {})}
    return subprocess.run(
        [sys.executable, "-m", "torchrl_goalmap", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=full,
    )


def _task(*overrides) -> dict:
    run = goalmap("task", BASE, *overrides)
    assert run.returncode == 0, run.stderr
    return json.loads(run.stdout)


def _finite(run_dir: Path) -> bool:
    """Every tensor of the run's checkpoint is finite."""
    state = RunCheckpoint(run_dir, "train").saved()
    tensors = []

    def walk(x):
        if isinstance(x, torch.Tensor):
            tensors.append(x)
        elif isinstance(x, dict):
            for v in x.values():
                walk(v)
        elif isinstance(x, (list, tuple)):
            for v in x:
                walk(v)

    walk(state)
    return bool(tensors) and all(
        bool(torch.isfinite(t).all()) for t in tensors if t.is_floating_point()
    )


def test_a_goal_env_with_only_compute_reward_trains_with_no_collector_evaluation_or_planner_key(
    tmp_path,
):
    """A gymnasium-robotics GoalEnv that leaves compute_terminated to the base class, with
    40-step episodes and no instructions section: goalmap task says termination is read from
    step and derives the batch and evaluation sizes from 40 steps; train-policy trains."""
    task = _task("env.task=UserGoalEnv40-v0", *USER)
    assert task["termination"] == "step" and task["episode_steps"] == 40
    assert task["derived_defaults"] == {
        "collector.frames_per_batch": 80,
        "evaluation.every_frames": 800,
        "evaluation.goal_pairs_episodes": 250,
        "buffer.reward_threshold": 0.1,
        "planner.refusal_floor": 0.3,
    }
    out = tmp_path / "run"
    # no collector, evaluation or planner key: every size is the task's (5,000 env steps)
    small_networks = ["policy.num_cells=[16]", "optim.updates_per_batch=2", "buffer.batch_size=16"]
    run = goalmap(
        "train-policy", BASE, "env.task=UserGoalEnv40-v0", *USER, *small_networks,
        "--out", str(out),
    )  # fmt: skip
    assert run.returncode == 0, run.stderr[-2000:]
    # 5,000 is no whole number of 80-step batches: the run says so and ends the last batch
    assert "training runs to 5040" in run.stderr
    assert json.loads(run.stdout.splitlines()[-1])["train_policy"]["env_steps"] == 5040
    pairs = torch.load(out / "goal_pairs.pt", weights_only=True)
    assert pairs["asked_goal"].shape == (250, 2)  # 10,000 env steps' worth of 40-step episodes
    evals = (out / "metrics" / "policy" / "scalars" / "eval" / "success_rate.csv").read_text()
    assert [int(line.split(",")[0]) for line in evals.split()] == [
        800,
        1600,
        2400,
        3200,
        4000,
        4800,
        5040,
    ]


@pytest.mark.parametrize(
    "task, steps, dim, frames, pairs",
    [
        ("HandReach-v3", 50, 15, 100, 200),  # a 15-d goal, a 1 cm radius
        ("AntMaze_UMaze-v5", 700, 2, 1400, 20),
    ],
)
def test_what_goalmap_task_derives_for_other_tasks(task, steps, dim, frames, pairs):
    # both desired_goal spaces are unbounded: the recipe gives the box
    overrides = [f"env.task={task}", f"env.goal_low={[-4] * dim}", f"env.goal_high={[4] * dim}"]
    described = _task(*overrides)
    assert (described["episode_steps"], described["goal_dim"]) == (steps, dim)
    derived = described["derived_defaults"]
    assert derived["collector.frames_per_batch"] == frames
    assert derived["evaluation.every_frames"] == 20 * steps
    assert derived["evaluation.goal_pairs_episodes"] == pairs
    radius = described["success_radius"]
    assert derived["planner.refusal_floor"] == pytest.approx(3 * radius)
    if task == "HandReach-v3":
        assert radius == pytest.approx(0.01)


def test_a_user_task_of_30_steps_derives_its_batch(tmp_path):
    described = _task("env.task=UserPoint3d-v0", "env.gym_packages=[user_goal_env]")
    assert described["derived_defaults"]["collector.frames_per_batch"] == 60
    run = goalmap(
        "train-policy", BASE, "env.task=UserPoint3d-v0", "env.gym_packages=[user_goal_env]",
        *SMALL, "collector.total_frames=120", "--out", str(tmp_path / "run"),
    )  # fmt: skip
    assert run.returncode == 0, run.stderr[-2000:]


def test_a_task_with_no_goal_box_is_refused_by_goalmap_task():
    run = goalmap("task", BASE, "env.task=PointMaze_Medium-v3")
    assert run.returncode == 2
    (line,) = run.stderr.strip().splitlines()
    assert "env.goal_low" in line and "unbounded" in line
    assert not run.stdout


def test_a_compute_reward_that_returns_one_value_for_a_batch_is_one_line(tmp_path):
    run = goalmap(
        "train-policy", BASE, "env.task=UserScalarReward-v0", *USER, *SMALL,
        "buffer.reward=env", "collector.total_frames=160", "--out", str(tmp_path / "run"),
    )  # fmt: skip
    assert run.returncode == 2, run.stderr[-2000:]
    (line,) = run.stderr.strip().splitlines()
    assert "buffer.reward" in line and "shape ()" in line and "batch of 3" in line
    assert not (tmp_path / "run" / CHECKPOINT_DIR).exists()  # nothing trained


@pytest.mark.parametrize(
    "collection",
    [
        ["collector.workers=1"],
        ["collector.workers=2"],
        # remote collectors on a local Ray cluster; the env's flag variable passed to them
        [
            "collector.backend=ray",
            "collector.workers=2",
            "collector.ray_env_vars=USER_ENV_FAIL_FILE",
        ],
    ],
    ids=["learner", "worker", "ray"],
)
def test_an_env_that_raises_stops_with_its_own_error_and_resumes_after_the_fix(
    tmp_path, collection
):
    """The env raises in step (in the learner's process, a collector worker's or a Ray
    actor's): its own error with its own frames only, one line with where training stood, the
    checkpoint kept and the resume command, exit 1; once the file that makes it fail is gone,
    --resume ends the run."""
    flag = tmp_path / "broken"
    flag.write_text("")
    out = tmp_path / "run"
    args = [
        "train-policy", BASE, "env.task=UserRaising-v0", *USER, *SMALL, *collection,
        "collector.total_frames=800", "checkpoint.every_frames=160", "--out", str(out),
    ]  # fmt: skip
    env = {"USER_ENV_FAIL_FILE": str(flag)}
    run = goalmap(*args, env=env)
    assert run.returncode == 1, run.stderr[-3000:]
    err = run.stderr.strip().splitlines()
    last = err[-1]
    assert last.startswith("goalmap: the env raised RuntimeError in step: sensor 3 returned")
    assert "last checkpoint" in last and "--resume" in last and "env steps" in last
    report = "\n".join(err[:-1])
    assert "Traceback (the env's own code)" in report
    assert "user_failing_env.py" in report and "read_sensor" in report
    assert "RuntimeError: sensor 3 returned no reading" in report
    for library in ("torchrl/", "tensordict/", "gymnasium/", "torchrl_goalmap/"):
        assert library not in report, report
    assert _finite(out)
    flag.unlink()  # the user's fix
    resumed = goalmap(*args, "--resume", env=env)
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    state = RunCheckpoint(out, "train").progress()
    assert json.loads(resumed.stdout.splitlines()[-1])["train_policy"]["env_steps"] == 800
    assert state["env_steps"] <= 800


def test_an_actor_that_turns_nan_stops_the_run_and_saves_nothing_non_finite(tmp_path):
    out = tmp_path / "run"
    run = goalmap(
        "train-policy", BASE, "env.task=UserGoalEnv40-v0", *USER, *SMALL,
        "policy.actor=user_parts:nan_after_100_calls", "collector.total_frames=800",
        "checkpoint.every_frames=80", "--out", str(out),
    )  # fmt: skip
    assert run.returncode == 1, run.stderr[-3000:]
    (line,) = [ln for ln in run.stderr.strip().splitlines() if ln.startswith("goalmap:")][-1:]
    assert "non-finite" in line and "env steps" in line and "nothing non-finite was saved" in line
    assert not (out / POLICY_FILE).exists()
    assert _finite(out)


def test_a_killed_runs_report_directory_is_removed_by_the_next_run(tmp_path, monkeypatch):
    """SIGKILL leaves no exit to remove a run's env-report directory: the next run removes
    the ones whose process has ended, and keeps those of live runs."""
    import tempfile

    from torchrl_goalmap.envs.guard import REPORTS_PREFIX, env_reports

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    ended = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True
    )
    dead = tmp_path / f"{REPORTS_PREFIX}{int(ended.stdout)}-x1"
    live = tmp_path / f"{REPORTS_PREFIX}{os.getppid()}-x2"
    for path in (dead, live):
        path.mkdir()
        (path / "r.txt").write_text("summary\n")
    with env_reports() as reports:
        assert reports.parent == tmp_path and reports.exists()
        assert not dead.exists() and live.exists()
    assert not reports.exists()
