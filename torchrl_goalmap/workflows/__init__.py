"""Use cases, side by side: the run stages (train, evaluate), adapt, follow, the baselines and
the zoo; what two of them share lives in :mod:`torchrl_goalmap.workflows.common`. None calls
another use case."""

from torchrl_goalmap.workflows.adapt import adapt, leave_one_out
from torchrl_goalmap.workflows.baseline import run_baseline
from torchrl_goalmap.workflows.common import (
    evaluate_instructions,
    evaluate_lines,
    fit_distance_head,
    plan_instructions,
    recipe_planner,
)
from torchrl_goalmap.workflows.follow import follow
from torchrl_goalmap.workflows.run import stage_evaluate, stage_train_distance, stage_train_policy
from torchrl_goalmap.workflows.zoo import add_to_zoo, evaluate_zoo

__all__ = [
    "adapt",
    "add_to_zoo",
    "evaluate_instructions",
    "evaluate_lines",
    "evaluate_zoo",
    "fit_distance_head",
    "follow",
    "leave_one_out",
    "plan_instructions",
    "recipe_planner",
    "run_baseline",
    "stage_evaluate",
    "stage_train_distance",
    "stage_train_policy",
]
