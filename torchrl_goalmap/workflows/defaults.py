"""The recipe keys whose defaults come from the task: counts in the task's episodes and
distances in its success radius, so that a task of 30-, 40- or 700-step episodes, or a 1 cm
radius, gets sizes made for it. A key the recipe sets keeps its value; a key left at its
default (shown as its ``derived`` value) is read off the task's description. For the Fetch tasks
(50-step episodes, 5 cm) these are the values the library always used.

| key | derived as | Fetch |
|---|---|---|
| ``collector.frames_per_batch`` | an episode of every env of a batch, two with one env | 100 (one or two envs) |
| ``evaluation.every_frames`` | 20 episodes | 1,000 |
| ``evaluation.goal_pairs_episodes`` | 10,000 env steps' worth, at least 20 | 200 |
| ``buffer.reward_threshold`` | the success radius | 0.05 |
| ``planner.refusal_floor`` | 3 success radii (a tenth of the box's diagonal where the radius is not known) | 0.15 |
"""

from __future__ import annotations

import dataclasses

from torchrl_goalmap.config import Recipe
from torchrl_goalmap.envs.task import GoalTask

# the sentinel each derived key defaults to (the value "derive it" is written as)
DERIVED = {
    ("collector", "frames_per_batch"): 0,
    ("evaluation", "every_frames"): -1,
    ("evaluation", "goal_pairs_episodes"): -1,
    ("buffer", "reward_threshold"): 0.0,
    ("planner", "refusal_floor"): 0.0,
}
EVAL_EPISODES_APART = 20
GOAL_PAIR_STEPS = 10_000
MIN_GOAL_PAIRS = 20
FLOOR_RADII = 3


def batch_envs(recipe: Recipe) -> int:
    """The envs one collected batch spans (an async batch is one worker's)."""
    c = recipe.collector
    return (c.workers if c.kind == "sync" else 1) * c.envs_per_worker


def _floor(task: GoalTask) -> float:
    if task.success_radius is not None:
        return round(FLOOR_RADII * task.success_radius, 9)
    if task.goal_low is not None:
        return round(0.1 * float((task.goal_high - task.goal_low).norm()), 9)
    return 0.0  # neither: planning refuses the task anyway (no box)


def derive(section: str, key: str, recipe: Recipe, task: GoalTask):
    """The task's value of ``section.key``."""
    steps = task.episode_steps
    if (section, key) == ("collector", "frames_per_batch"):
        # one episode of every env of a batch, and at least two episodes in all
        envs = 1 if task.terminates_at_goal else batch_envs(recipe)
        return steps * envs * (2 if envs == 1 else 1)
    if (section, key) == ("evaluation", "every_frames"):
        return EVAL_EPISODES_APART * steps
    if (section, key) == ("evaluation", "goal_pairs_episodes"):
        return max(MIN_GOAL_PAIRS, GOAL_PAIR_STEPS // steps)
    if (section, key) == ("buffer", "reward_threshold"):
        # where the radius is not known the threshold reward cannot be used: buffer.reward=env
        # needs none, and make_buffer says which key to set otherwise
        return task.success_radius or 0.0
    if (section, key) == ("planner", "refusal_floor"):
        return _floor(task)
    raise KeyError(f"{section}.{key} is not derived from the task")


def task_defaults(recipe: Recipe, task: GoalTask) -> dict[str, object]:
    """``{"section.key": value}`` for each derived key the recipe leaves at its default."""
    out = {}
    for section, key in DERIVED:
        if getattr(getattr(recipe, section), key) == DERIVED[section, key]:
            out[f"{section}.{key}"] = derive(section, key, recipe, task)
    return out


def with_task_defaults(recipe: Recipe, task: GoalTask) -> Recipe:
    """A copy of ``recipe`` with every derived key it leaves at its default set from ``task``."""
    changes: dict[str, dict] = {}
    for dotted, value in task_defaults(recipe, task).items():
        section, key = dotted.split(".")
        changes.setdefault(section, {})[key] = value
    return dataclasses.replace(
        recipe,
        **{s: dataclasses.replace(getattr(recipe, s), **kv) for s, kv in changes.items()},
    )


def task_of(recipe: Recipe, task=None) -> GoalTask:
    """``task`` described (an id, a ``GoalTask``, a callable making the env), else the recipe's
    own ``env`` section: a command describes its task once and hands the ``GoalTask`` down to
    every helper (describing makes an env)."""
    from torchrl_goalmap.envs import as_task

    return as_task(task if task is not None else recipe.env)


def resolved(recipe: Recipe) -> Recipe:
    """``recipe`` with its task's defaults set (:func:`with_task_defaults` of its ``env``)."""
    return with_task_defaults(recipe, task_of(recipe))
