"""Use cases, side by side: the run stages (train, evaluate), adapt, follow, the baselines and
the zoo; what several share lives in :mod:`~torchrl_goalmap.workflows.common` (stage 1 from a
recipe) and :mod:`~torchrl_goalmap.workflows.train` (training from a recipe). None calls
another use case. This floor is the only one that reads a whole ``Recipe``: below it every
part takes its own section and the objects already built."""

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
from torchrl_goalmap.workflows.train import (
    evaluate_instruction_policy,
    load_instructions,
    record_expert,
    train_bc,
    train_policy,
)
from torchrl_goalmap.workflows.zoo import add_to_zoo, evaluate_zoo

__all__ = [
    "adapt",
    "add_to_zoo",
    "evaluate_instruction_policy",
    "evaluate_instructions",
    "evaluate_lines",
    "evaluate_zoo",
    "fit_distance_head",
    "follow",
    "leave_one_out",
    "load_instructions",
    "plan_instructions",
    "recipe_planner",
    "record_expert",
    "run_baseline",
    "stage_evaluate",
    "stage_train_distance",
    "stage_train_policy",
    "train_bc",
    "train_policy",
]
