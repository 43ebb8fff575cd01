"""The Fetch tasks the library knows, and the facts about them every floor needs."""

from __future__ import annotations

import difflib

from torchrl_goalmap.errors import UnknownTaskError

TASKS = ("FetchReach-v4", "FetchPush-v4", "FetchPickAndPlace-v4", "FetchSlide-v4")
# Tasks with an object and a gripper that opens: those that can start grasped (GraspedStart).
GRASPABLE_TASKS = ("FetchPickAndPlace-v4",)
EPISODE_STEPS = 50  # every Fetch v4 task truncates at 50 steps
# The bundled demonstrations of the tasks that have some: what instructions.demonstrations
# reads when a recipe leaves it empty.
BUNDLED_DEMONSTRATIONS = {
    "FetchReach-v4": "fetch_reach_places.jsonl",
    "FetchPush-v4": "fetch_push_places.jsonl",
    "FetchPickAndPlace-v4": "fetch_pick_and_place_places.jsonl",
    "FetchSlide-v4": "fetch_slide_places.jsonl",
    "PointMaze_UMaze-v3": "point_maze_umaze_places.jsonl",
}


def check_task(task: str) -> str:
    """``task`` if it is one of :data:`TASKS`, else an :class:`UnknownTaskError` naming them."""
    if task not in TASKS:
        close = difflib.get_close_matches(task, TASKS, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise UnknownTaskError(f"unknown task {task!r}{hint}; valid tasks: {', '.join(TASKS)}")
    return task
