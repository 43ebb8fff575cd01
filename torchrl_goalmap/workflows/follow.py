"""``goalmap follow``: one episode for one instruction, optionally rendered to a video."""

from __future__ import annotations

import json
import math
from pathlib import Path

import torch

from torchrl_goalmap.config import Recipe
from torchrl_goalmap.errors import DemonstrationsError
from torchrl_goalmap.modules.agent import check_action_frame
from torchrl_goalmap.modules.distance_head import load_distance_head
from torchrl_goalmap.record import write_video
from torchrl_goalmap.run_files import DISTANCE_FILE, POLICY_FILE
from torchrl_goalmap.seeding import seed_everything
from torchrl_goalmap.workflows.common import (
    calibrated_threshold,
    check_head_instructions,
    evaluate_instructions,
    fit_distance_head,
    policy_files,
    recipe_planner,
)
from torchrl_goalmap.workflows.defaults import task_of
from torchrl_goalmap.workflows.train import load_instructions

MAX_INSTRUCTION_CHARS = 10_000  # a sentence or a code, not a document


def parse_instruction(text: str):
    """The instruction a user typed: a JSON list of numbers (a continuous code) when it starts
    with ``[``, else the text itself. Empty, oversized, malformed or non-finite input is one
    :class:`DemonstrationsError` line that says what is valid."""
    if len(text) > MAX_INSTRUCTION_CHARS:
        raise DemonstrationsError(
            f"instruction of {len(text)} characters; at most {MAX_INSTRUCTION_CHARS} are read"
        )
    if not text.strip():
        raise DemonstrationsError(
            "instruction is empty; give a sentence, a known code or a JSON list of numbers"
        )
    if not text.strip().startswith("["):
        return text
    try:
        value = json.loads(text)
    except (json.JSONDecodeError, RecursionError):
        value = None
    if not (
        isinstance(value, list)
        and value
        and all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
            for v in value
        )
    ):
        raise DemonstrationsError(
            f"instruction {text[:40]!r} starts with '[' but is not a JSON list of finite numbers"
        )
    return value


def follow(
    recipe: Recipe,
    instruction,
    *,
    run_dir: str | None = None,
    policy_source: str = "zoo",
    distance_from: str | None = None,
    video: str | None = None,
) -> dict:
    """Plans a goal for ``instruction`` and runs one deterministic episode toward it.

    The policy comes from ``run_dir`` when given, else from ``policy_source``; the head from
    ``distance_from`` (a run or ``goalmap adapt`` directory), else from ``run_dir``, else it is
    trained here (seconds) from the recipe's demonstrations and the policy's stored goal pairs. When the instruction is one of
    the demonstrations, its g* is the env's real goal and success is the env's own; otherwise
    success is reaching the chosen goal within the task's success radius (``env.success_radius``).
    """
    seed_everything(recipe.seed)
    task = task_of(recipe)  # described once, handed down
    if distance_from is not None or run_dir is not None:
        check_head_instructions(distance_from if distance_from is not None else run_dir, recipe)
    demos = load_instructions(recipe, task=task)
    if not demos.understands(instruction):
        demos.code_of(instruction)  # an unknown word is an error naming the known ones
    if run_dir is not None:
        policy_file, pairs_file = Path(run_dir) / POLICY_FILE, None
    else:
        policy_file, pairs_file = policy_files(policy_source, task.id)
    if distance_from is not None or run_dir is not None:
        head_dir = Path(distance_from if distance_from is not None else run_dir)
        head = load_distance_head(head_dir / DISTANCE_FILE, demos.embedding_dim)
    else:
        head = fit_distance_head(recipe, demos, pairs_file, task=task).head
    check_action_frame(policy_file, recipe.env.action_frame)
    planner = recipe_planner(recipe, head, calibrated_threshold(recipe, head, demos, task), task)
    known = [i for i, c in enumerate(demos.instructions) if c == instruction]
    target = demos.goals[known[0]] if known else None
    # without a g*, success is reaching the chosen goal within the task's own radius
    radius = task.radius if target is None else None
    # an instruction without a demonstration has no g*: the env's goal is a placeholder, and
    # success is reaching the chosen goal
    single = demos.subset([instruction], [(target if target is not None else task.box[0]).tolist()])
    run = evaluate_instructions(
        recipe, single, planner, policy_file, 1, seed=recipe.seed, oracle=False,
        render_episodes=1 if video else 0, task=task,
    )  # fmt: skip
    (row,) = run["per_instruction"]
    chosen, reached = torch.tensor(row["chosen_goal"]), torch.tensor(row["reached_goal"])
    result = {
        "instruction": instruction,
        "chosen_goal": row["chosen_goal"],
        "predicted_distance": row["predicted_distance"],
        "understood": row["understood"],
        # the predicted distance above which the planner refuses (None: it refuses nothing)
        "refusal_threshold": planner.refusal_threshold,
        "goal_dim": len(row["chosen_goal"]),
        "reached_goal": row["reached_goal"],
        "target_goal": None if target is None else target.tolist(),
        "success": bool(row["success_rate"] == 1.0)
        if target is not None
        else bool((reached - chosen).norm() < radius),
    }
    if video:
        write_video(video, run["frames"])
        result["video"] = video
    return result
