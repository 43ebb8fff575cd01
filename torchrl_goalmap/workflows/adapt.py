"""Adapting to a new instruction set: retrain only the distance head, reuse the policy.

The policy and its stored goal-reaching pairs (g, g′) are reused as they are — no new env
interaction for the head — and the new demonstrations (c, g*) give the 4-tuples. With an
evaluation file, the pipeline then follows each of its instructions with that line's goal as the
env's real goal; a line whose goal is ``null`` should be refused (``understood=False``).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from torchrl_goalmap.config import Recipe
from torchrl_goalmap.data.instructions import load_instructions, read_eval_lines
from torchrl_goalmap.modules.agent import check_action_frame
from torchrl_goalmap.run_files import SUMMARY_FILE
from torchrl_goalmap.seeding import seed_everything
from torchrl_goalmap.workflows.common import (
    calibrated_threshold,
    evaluate_instructions,
    fit_distance_head,
    policy_files,
)


def adapt(
    recipe: Recipe,
    demos: str,
    eval_path: str | None,
    out_dir: Path,
    policy_source: str = "zoo",
    episodes_per_instruction: int = 1,
) -> dict:
    seed_everything(recipe.seed)
    task = recipe.env.task
    policy_file, pairs_file = policy_files(policy_source, task)
    check_action_frame(policy_file, recipe.env.action_frame)
    # --- stage 1 only: the head, from the new demonstrations and the stored (g, g′) pairs.
    # The clock includes reading and encoding the demonstrations (for English: loading the
    # sentence model and the prior).
    start = time.perf_counter()
    train_set = load_instructions(recipe, demos)
    head = fit_distance_head(recipe, train_set, pairs_file).head
    threshold = calibrated_threshold(recipe, head, train_set)
    adapt_s = time.perf_counter() - start
    summary = {
        "task": task,
        "demonstrations": len(train_set),
        "adapt_wall_time_s": adapt_s,
        "refusal_threshold": threshold,
        "policy": str(policy_file),
    }
    if eval_path is not None:
        summary.update(
            evaluate_instructions(
                recipe,
                train_set,
                head,
                threshold,
                policy_file,
                read_eval_lines(eval_path),
                episodes_per_instruction,
            )
        )
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / SUMMARY_FILE).write_text(json.dumps(summary, indent=2))
    return summary
