"""Environments: goal tasks as TorchRL envs (the Fetch tasks, the mazes, a user's own), the
task description every floor reads, instruction mode, action frames."""

from torchrl_goalmap.envs.action_spaces import FRAMES, make_action_frame
from torchrl_goalmap.envs.fetch import (
    EPISODE_STEPS,
    GRASPABLE_TASKS,
    TASKS,
    GraspedStart,
    check_task,
    goal_box_of,
)
from torchrl_goalmap.envs.goal_env import (
    EnvFactory,
    InstructedGoal,
    SuccessInfo,
    as_task,
    env_goal_box,
    goal_box,
    make_env,
    make_worker_env,
)
from torchrl_goalmap.envs.task import GoalTask, check_task_id, describe_task

__all__ = [
    "EnvFactory",
    "EPISODE_STEPS",
    "FRAMES",
    "GRASPABLE_TASKS",
    "TASKS",
    "GoalTask",
    "GraspedStart",
    "InstructedGoal",
    "SuccessInfo",
    "as_task",
    "check_task",
    "check_task_id",
    "describe_task",
    "env_goal_box",
    "goal_box",
    "goal_box_of",
    "make_action_frame",
    "make_env",
    "make_worker_env",
]
