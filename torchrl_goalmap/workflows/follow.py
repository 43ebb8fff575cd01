"""``goalmap follow``: one episode for one instruction, optionally rendered to a video."""

from __future__ import annotations

import json
import math
from pathlib import Path

import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_goalmap import keys
from torchrl_goalmap.config import Recipe
from torchrl_goalmap.data.instructions import load_instructions
from torchrl_goalmap.envs import goal_box, make_env
from torchrl_goalmap.errors import DemonstrationsError
from torchrl_goalmap.modules.agent import check_action_frame, load_policy
from torchrl_goalmap.modules.distance_head import load_distance_head
from torchrl_goalmap.modules.pipeline import instruction_pipeline
from torchrl_goalmap.record import write_video
from torchrl_goalmap.run_files import DISTANCE_FILE, POLICY_FILE
from torchrl_goalmap.seeding import seed_everything
from torchrl_goalmap.workflows.common import (
    calibrated_threshold,
    fit_distance_head,
    policy_files,
    recipe_planner,
)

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
    video: str | None = None,
) -> dict:
    """Plans a goal for ``instruction`` and runs one deterministic episode toward it.

    The head comes from ``run_dir`` when given, else it is trained here (seconds) from the
    recipe's demonstrations and the policy's stored goal pairs. When the instruction is one of
    the demonstrations, its g* is the env's real goal and success is the env's own; otherwise
    success is reaching the chosen goal.
    """
    seed_everything(recipe.seed)
    task = recipe.env.task
    demos = load_instructions(recipe)
    if not demos.understands(instruction):
        demos.code_of(instruction)  # an unknown word is an error naming the known ones
    if run_dir is not None:
        policy_file = Path(run_dir) / POLICY_FILE
        head = load_distance_head(Path(run_dir) / DISTANCE_FILE, demos.embedding_dim)
    else:
        policy_file, pairs_file = policy_files(policy_source, task)
        head = fit_distance_head(recipe, demos, pairs_file).head
    check_action_frame(policy_file, recipe.env.action_frame)
    planner = recipe_planner(recipe, head, calibrated_threshold(recipe, head, demos))
    known = [i for i, c in enumerate(demos.instructions) if c == instruction]
    target = demos.goals[known[0]] if known else None
    single = demos.subset(
        [instruction], [(target if target is not None else goal_box(task)[0]).tolist()]
    )
    env = make_env(
        task,
        seed=recipe.seed,
        instructions=single,
        render_mode="rgb_array" if video else None,
        action_frame=recipe.env.action_frame,
    )
    agent, _ = load_policy(policy_file, env, task)
    pipe = instruction_pipeline(single.make_encoder(), planner, agent.actor)
    frames = []
    gym_env = env.base_env._env
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        td = env.rollout(
            50,
            pipe,
            break_when_any_done=True,
            callback=(lambda *_: frames.append(gym_env.render())) if video else None,
        )
    chosen = td[keys.GOAL][0]
    reached = td["next", keys.ACHIEVED_GOAL][-1]
    result = {
        "instruction": instruction,
        "chosen_goal": chosen.tolist(),
        "predicted_distance": td[keys.DISTANCE][0].item(),
        "understood": bool(td[keys.UNDERSTOOD][0].item()),
        "reached_goal": reached.tolist(),
        "target_goal": None if target is None else target.tolist(),
        "success": bool(td["next", keys.SUCCESS][-1].item())
        if target is not None
        else bool((reached - chosen).norm() < 0.05),
    }
    env.close()
    if video:
        write_video(video, frames)
        result["video"] = video
    return result
