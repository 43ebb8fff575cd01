"""``goalmap baseline``: the paper's end-to-end baselines on a recipe's instruction set.

``baseline.kind: rl`` — DDPG on (observation, instruction embedding), without goals or HER,
trained by stage 2's own loop (:func:`~torchrl_goalmap.workflows.train.train_policy` with
``instructions``) for ``collector.total_frames`` env steps. ``bc`` — behaviour cloning of
``baseline.bc_pairs`` expert pairs (:mod:`torchrl_goalmap.training.bc`, from the recipe by :mod:`torchrl_goalmap.workflows.train`).

Both write ``summary.json`` with the fields of ``goalmap evaluate``, measured the same way (the
instructions in turn, ``evaluation.episodes`` deterministic episodes, success against g*), so
that every comparison reads one format. ``oracle_success_rate`` is the expert's for ``bc`` (the
clone's ceiling) and ``None`` for ``rl``, which has no goal to be handed; ``goal_error_m`` is
``None``: neither baseline names a goal.
"""

from __future__ import annotations

import time
from pathlib import Path

from tensordict.nn import TensorDictSequential

from torchrl_goalmap.config import Recipe
from torchrl_goalmap.envs import GoalTask
from torchrl_goalmap.record import write_result
from torchrl_goalmap.run_files import POLICY_FILE, SUMMARY_FILE
from torchrl_goalmap.seeding import seed_everything
from torchrl_goalmap.workflows.defaults import task_of
from torchrl_goalmap.workflows.train import (
    evaluate_instruction_policy,
    load_instructions,
    record_expert,
    train_bc,
    train_policy,
)


def run_baseline(
    recipe: Recipe,
    run_dir: Path | None,
    *,
    progress: bool = True,
    resume: bool = False,
    task: GoalTask | None = None,
) -> dict:
    """Trains and evaluates ``recipe.baseline.kind``; ``resume``: training goes on from
    ``run_dir``'s last checkpoint (the expert's episodes of behaviour cloning are recorded
    again: seeded, they are the same)."""
    seed_everything(recipe.seed)
    task = task_of(recipe, task)  # described once, handed down
    instructions = load_instructions(recipe, task=task)
    kind = recipe.baseline.kind
    start = time.perf_counter()
    figures: dict = {}
    if kind == "rl":
        result = train_policy(
            recipe,
            run_dir,
            instructions=instructions,
            task=task,
            progress=progress,
            resume=resume,
        )
        policy = TensorDictSequential(instructions.make_encoder(), result.agent.actor)
        env_steps, oracle, wall = result.env_steps, None, result.wall_time_s
        figures["curve"] = result.evals
    else:
        data = record_expert(recipe, instructions, recipe.baseline.bc_pairs, task=task)
        result = train_bc(
            recipe,
            instructions,
            data.pairs,
            progress=progress,
            run_dir=run_dir,
            resume=resume,
            task=task,
        )
        policy = result.policy
        env_steps, oracle, wall = 0, data.expert_success_rate, result.wall_time_s
        figures.update(
            pairs=data.pairs.shape[0], expert_episodes=data.episodes, final_loss=result.final_loss
        )
    metrics = evaluate_instruction_policy(
        recipe, instructions, policy, recipe.evaluation.episodes, task=task
    )
    summary = {
        "task": recipe.env.task,
        "baseline": kind,
        "env_steps": env_steps,
        "wall_time_s": wall,
        "success_rate": metrics["success_rate"],
        "oracle_success_rate": oracle,
        "goal_error_m": None,
        "episodes": metrics["episodes"],
        "instructions": len(instructions),
        "total_time_s": time.perf_counter() - start,
        # the trained baseline's policy file in the run directory (its encoder: the recipe's
        # instructions section)
        "policy": None if run_dir is None else POLICY_FILE,
        **figures,
    }
    if run_dir is not None:
        Path(run_dir).mkdir(parents=True, exist_ok=True)
        write_result(Path(run_dir) / SUMMARY_FILE, summary)
    return summary
