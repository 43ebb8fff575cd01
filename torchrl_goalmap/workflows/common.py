"""What the use cases share: where a policy's files are, fitting and planning stage 1 from a
recipe, and following a list of instructions with the pipeline and the oracle.

``evaluate``, ``adapt`` and ``follow`` each compose these; none calls another use case.
"""

from __future__ import annotations

from pathlib import Path

import torch
from tensordict import TensorDict

from torchrl_goalmap import keys
from torchrl_goalmap.assets import zoo_goal_pairs_path, zoo_path
from torchrl_goalmap.collectors.episodes import run_episodes
from torchrl_goalmap.config import Recipe
from torchrl_goalmap.data.goal_pairs import load_goal_pairs
from torchrl_goalmap.data.instructions import InstructionSet
from torchrl_goalmap.device import resolve_device
from torchrl_goalmap.envs import goal_box, make_env
from torchrl_goalmap.modules.agent import load_policy
from torchrl_goalmap.modules.distance_head import DistanceHead
from torchrl_goalmap.modules.pipeline import instruction_pipeline, oracle_pipeline
from torchrl_goalmap.modules.planner import CEMGoalPlanner, make_planner, refusal_threshold
from torchrl_goalmap.run_files import GOAL_PAIRS_FILE, POLICY_FILE
from torchrl_goalmap.training.distance import DistanceResult, build_tuples, train_distance_head


def policy_files(source: str, task: str) -> tuple[Path, Path]:
    """(policy file, goal-pairs file) of ``"zoo"`` or of a run directory."""
    if source == "zoo":
        return zoo_path(task), zoo_goal_pairs_path(task)
    run = Path(source)
    return run / POLICY_FILE, run / GOAL_PAIRS_FILE


def fit_distance_head(
    recipe: Recipe,
    instructions: InstructionSet,
    pairs_file: Path,
    logger=None,
    progress: bool = False,
) -> DistanceResult:
    """Stage 1 from the demonstrations and the policy's stored (g, g′) pairs."""
    tuples = build_tuples(instructions, load_goal_pairs(pairs_file), instructions.make_encoder())
    low, high = goal_box(recipe.env.task)
    return train_distance_head(
        tuples,
        low,
        high,
        recipe.distance,
        logger=logger,
        progress=progress,
        device=resolve_device(recipe.device),
    )


def demonstration_embeddings(instructions: InstructionSet) -> torch.Tensor:
    """The instruction embeddings of a set's own demonstrations."""
    td = TensorDict({keys.INSTRUCTION: instructions.codes}, [len(instructions)])
    return instructions.make_encoder()(td)[keys.INSTRUCTION_EMBEDDING]


def calibrated_threshold(
    recipe: Recipe, head: DistanceHead, instructions: InstructionSet
) -> float | None:
    """The refusal threshold the recipe's ``planner`` section asks for, calibrated on
    ``instructions`` where it says so."""
    low, high = goal_box(recipe.env.task)
    return refusal_threshold(
        head, recipe.planner, low, high, demonstration_embeddings(instructions)
    )


def recipe_planner(recipe: Recipe, head: DistanceHead, threshold: float | None) -> CEMGoalPlanner:
    """The recipe's planner over ``head``, both on the recipe's device."""
    low, high = goal_box(recipe.env.task)
    head = head.to(resolve_device(recipe.device))
    return make_planner(head, recipe.planner, low, high, threshold)


def plan_instructions(
    train_set: InstructionSet, planner: CEMGoalPlanner, instructions: list
) -> list[dict]:
    """Encodes and plans each instruction (encoded like ``train_set``): chosen goal, predicted
    distance and the planner's verdict; one it cannot encode at all is not understood."""
    rows = [{"instruction": i} for i in instructions]
    encodable = [r for r in rows if train_set.understands(r["instruction"])]
    for r in rows:
        r["understood"] = False  # cannot even be encoded: an unknown word, a wrong-size code
    if encodable:
        probe = train_set.subset(
            [r["instruction"] for r in encodable],
            [[0.0] * train_set.goals.shape[-1]] * len(encodable),
        )
        td = probe.make_encoder()(TensorDict({keys.INSTRUCTION: probe.codes}, [len(probe)]))
        planner.reset_plan()
        td = planner(td)
        planner.reset_plan()
        for r, goal, dist, ok in zip(
            encodable, td[keys.GOAL], td[keys.DISTANCE], td[keys.UNDERSTOOD], strict=True
        ):
            r.update(
                chosen_goal=goal.tolist(),
                predicted_distance=dist.item(),
                understood=bool(ok.item()),
            )
    return rows


def evaluate_instructions(
    recipe,
    train_set: InstructionSet,
    head,
    threshold,
    policy_file,
    lines,
    episodes_per_instruction: int,
) -> dict:
    task = recipe.env.task
    planner = recipe_planner(recipe, head, threshold)
    rows = plan_instructions(train_set, planner, [instruction for instruction, _ in lines])
    follow, refuse = [], []
    for row, (_, goal) in zip(rows, lines, strict=True):
        row["goal"] = goal
        (follow if goal is not None else refuse).append(row)

    to_run = [r for r in follow if train_set.understands(r["instruction"])]
    success_by_row = {}
    oracle = []
    if to_run:
        subset = train_set.subset([r["instruction"] for r in to_run], [r["goal"] for r in to_run])
        for name, pipeline_of in (("pipeline", "instruction"), ("oracle", "oracle")):
            env = make_env(
                task,
                seed=recipe.seed + 30_000,
                instructions=subset,
                instruction_order="cycle",
                action_frame=recipe.env.action_frame,
            )
            agent, _ = load_policy(policy_file, env, task)
            pipe = (
                instruction_pipeline(subset.make_encoder(), planner, agent.actor)
                if pipeline_of == "instruction"
                else oracle_pipeline(agent.actor)
            )
            env.base_env._env.restart_cycle()  # line i ↔ episode i (mod the number of lines)
            rollouts = run_episodes(env, pipe, len(to_run) * episodes_per_instruction)
            env.close()
            for i, td in enumerate(rollouts):
                ok = bool(td["next", keys.SUCCESS][-1].item())
                if name == "pipeline":
                    success_by_row.setdefault(i % len(to_run), []).append(ok)
                else:
                    oracle.append(ok)
    for i, r in enumerate(to_run):
        r["success"] = sum(success_by_row[i]) / len(success_by_row[i]) if r["understood"] else 0.0
    for r in follow:
        r.setdefault("success", 0.0)
    n_follow = max(len(follow), 1)
    errors = [
        torch.tensor(r["chosen_goal"]).sub(torch.tensor(r["goal"])).norm().item()
        for r in follow
        if "chosen_goal" in r
    ]
    return {
        "success_rate": sum(r["success"] for r in follow) / n_follow,
        # the oracle follows the same lines (those the vocabulary can encode) given g*
        "oracle_success_rate": sum(oracle) / max(len(oracle), 1),
        "goal_error_m": sum(errors) / len(errors) if errors else None,
        "rejected": {
            "out_of_domain": sum(not r["understood"] for r in refuse),
            "out_of_domain_total": len(refuse),
            "valid": sum(not r["understood"] for r in follow),
            "valid_total": len(follow),
        },
        "per_instruction": rows,
    }
