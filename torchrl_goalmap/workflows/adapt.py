"""Adapting to a new instruction set: retrain only the distance head, reuse the policy.

The policy and its stored goal-reaching pairs (g, g′) are reused as they are — no new env
interaction for the head — and the new demonstrations (c, g*) give the 4-tuples. With an
evaluation file, the pipeline then follows each of its instructions with that line's goal as the
env's real goal; a line whose goal is ``null`` should be refused (``understood=False``).
"""

from __future__ import annotations

import dataclasses
import statistics
import time
from pathlib import Path

import torch

from torchrl_goalmap.config import Recipe
from torchrl_goalmap.data.instructions import SYMBOLIC, InstructionSet, read_eval_lines
from torchrl_goalmap.envs import GoalTask
from torchrl_goalmap.modules.agent import check_action_frame
from torchrl_goalmap.modules.distance_head import save_distance_head
from torchrl_goalmap.record import write_result
from torchrl_goalmap.run_files import DISTANCE_FILE, SUMMARY_FILE
from torchrl_goalmap.seeding import seed_everything
from torchrl_goalmap.workflows.common import (
    calibrated_threshold,
    evaluate_lines,
    fit_distance_head,
    fit_distance_heads,
    plan_instructions,
    policy_files,
    recipe_planner,
)
from torchrl_goalmap.workflows.defaults import task_of
from torchrl_goalmap.workflows.train import load_instructions


def adapt(
    recipe: Recipe,
    demos: str,
    eval_path: str | None,
    out_dir: Path,
    policy_source: str = "zoo",
    episodes_per_instruction: int = 1,
    leave_out: bool = True,
) -> dict:
    """Retrains the head on ``demos``; with ``eval_path``, follows its lines. ``leave_out``: also
    the leave-one-out estimate (:func:`leave_one_out`), which retrains the head once per
    demonstration. Writes the head (``distance_head.pt``) and ``summary.json`` to ``out_dir``."""
    seed_everything(recipe.seed)
    described = task_of(recipe)  # once, handed down
    task = described.id
    # the recipe as adapted: its summary records the demonstrations the head learned from
    recipe = dataclasses.replace(
        recipe, instructions=dataclasses.replace(recipe.instructions, demonstrations=str(demos))
    )
    policy_file, pairs_file = policy_files(policy_source, task)
    check_action_frame(policy_file, recipe.env.action_frame)
    # leave-one-out counts errors within the task's radius: a task that does not say it is one
    # line now, not after the head is trained
    radius = described.radius if leave_out else None
    # --- stage 1 only: the head, from the new demonstrations and the stored (g, g′) pairs.
    # The clock includes reading and encoding the demonstrations (for English: loading the
    # sentence model and the prior).
    start = time.perf_counter()
    train_set = load_instructions(recipe, task=described)
    fitted = fit_distance_head(recipe, train_set, pairs_file, task=described)
    head = fitted.head
    threshold = calibrated_threshold(recipe, head, train_set, described)
    adapt_s = time.perf_counter() - start
    summary = {
        "task": task,
        # what read the instructions: the demonstrations, encoder, sentence model, prior
        "instructions_section": dataclasses.asdict(recipe.instructions),
        "demonstrations": len(train_set),
        "adapt_wall_time_s": adapt_s,
        "refusal_threshold": threshold,
        "reached_gain": fitted.reached_gain,
        "reached_gain_from": fitted.reached_gain_from,
        "policy": str(policy_file),
    }
    if leave_out:
        start = time.perf_counter()
        loo = leave_one_out(recipe, train_set, pairs_file, radius, head=head, task=described)
        summary["leave_one_out"] = {**loo, "wall_time_s": time.perf_counter() - start}
    if eval_path is not None:
        summary.update(
            evaluate_lines(
                recipe,
                train_set,
                recipe_planner(recipe, head, threshold, described),
                policy_file,
                read_eval_lines(eval_path, train_set.goals.shape[-1]),
                episodes_per_instruction,
                task=described,
            )
        )
    out_dir.mkdir(parents=True, exist_ok=True)
    # the adapted head, for `goalmap follow --distance-from` and `evaluate --distance-from`
    save_distance_head(head, out_dir / DISTANCE_FILE, task=task)
    write_result(out_dir / SUMMARY_FILE, summary)
    return summary


def leave_one_out(
    recipe: Recipe,
    train_set: InstructionSet,
    pairs_file,
    success_radius: float | None = None,
    head=None,
    task: GoalTask | None = None,
) -> dict:
    """What to expect of instructions the set does not hold: for each demonstration, a head
    trained on the others plans it, and the planned goal's distance from its demonstrated g* is
    that demonstration's error, counted within ``success_radius`` (default: the task's own,
    ``env.success_radius``). A set whose map from instruction to goal the head can learn from
    the others predicts small errors; one whose demonstrations contradict each other, large ones.

    With the set's own separable ``head`` (trained on the same pairs), each fold keeps its goal
    half r(g), learned from the policy's pairs that every fold shares, and retrains only the
    instruction half s(c), all folds at once; without it, each fold trains a whole head.

    Symbolic sets are not estimated: a symbol the head never saw carries no meaning to plan
    from (those sets are for the symbols they demonstrate).
    """
    n = len(train_set)
    if train_set.kind == SYMBOLIC or n < 3:
        why = "symbolic codes" if train_set.kind == SYMBOLIC else "fewer than 3 demonstrations"
        return {"goal_error_m": None, "why_not": why}
    task = task_of(recipe, task)
    if success_radius is None:
        success_radius = task.radius
    others = []
    for i in range(n):
        keep = [j for j in range(n) if j != i]
        others.append(
            train_set.subset(
                [train_set.instructions[j] for j in keep], train_set.goals[keep].tolist()
            )
        )
    errors = []
    for i, (subset, fold_head) in enumerate(
        zip(others, fit_distance_heads(recipe, others, pairs_file, head, task), strict=True)
    ):
        (row,) = plan_instructions(
            subset, recipe_planner(recipe, fold_head, None, task), [train_set.instructions[i]]
        )
        errors.append(
            float(torch.tensor(row["chosen_goal"]).sub(train_set.goals[i]).norm())
            if "chosen_goal" in row
            else float("inf")
        )
    ordered = sorted(errors)
    return {
        "goal_error_m": {
            "median": statistics.median(ordered),
            "max": ordered[-1],
            "per_demonstration": errors,
        },
        "success_radius": success_radius,
        "within_success_radius": sum(e <= success_radius for e in errors) / n,
    }
