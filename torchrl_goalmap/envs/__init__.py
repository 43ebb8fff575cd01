"""Environments: the Fetch tasks as TorchRL envs, instruction mode, action frames."""

from torchrl_goalmap.envs.action_spaces import FRAMES, make_action_frame
from torchrl_goalmap.envs.fetch import (
    EPISODE_STEPS,
    GRASPABLE_TASKS,
    TASKS,
    GraspedStart,
    InstructedGoal,
    check_task,
    env_goal_box,
    goal_box,
    goal_box_of,
    make_env,
    make_worker_env,
)

__all__ = [
    "EPISODE_STEPS",
    "FRAMES",
    "GRASPABLE_TASKS",
    "TASKS",
    "GraspedStart",
    "InstructedGoal",
    "check_task",
    "env_goal_box",
    "goal_box",
    "goal_box_of",
    "make_action_frame",
    "make_env",
    "make_worker_env",
]
