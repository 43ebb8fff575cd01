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

import torch
from tensordict import TensorDict

from torchrl_goalmap import keys
from torchrl_goalmap.agent import check_action_frame, load_policy
from torchrl_goalmap.config import Recipe
from torchrl_goalmap.envs import goal_box, make_env
from torchrl_goalmap.evaluate import load_goal_pairs, run_episodes
from torchrl_goalmap.instructions import InstructionSet, load_instructions, read_eval_lines
from torchrl_goalmap.pipeline import instruction_pipeline, oracle_pipeline
from torchrl_goalmap.planner import CEMGoalPlanner
from torchrl_goalmap.train_distance import build_tuples, train_distance_head
from torchrl_goalmap.train_policy import GOAL_PAIRS_FILE, POLICY_FILE, seed_everything


def policy_files(source: str, task: str) -> tuple[Path, Path]:
    """(policy file, goal-pairs file) of ``"zoo"`` or of a run directory."""
    if source == "zoo":
        from torchrl_goalmap.zoo import zoo_goal_pairs_path, zoo_path

        return zoo_path(task), zoo_goal_pairs_path(task)
    run = Path(source)
    return run / POLICY_FILE, run / GOAL_PAIRS_FILE


def calibrate_refusal(planner: CEMGoalPlanner, instructions: InstructionSet, margin: float,
                      floor: float) -> float:
    """Threshold = ``margin`` × the largest planned distance over the demonstrations, at least
    ``floor``: every demonstrated instruction is understood, with room for unseen phrasings."""
    embedding = instructions.make_encoder()(
        TensorDict({keys.INSTRUCTION: instructions.codes}, [len(instructions)]))
    _, dist = planner.plan(embedding[keys.INSTRUCTION_EMBEDDING])
    return max(floor, margin * dist.max().item())


def plan_instructions(train_set: InstructionSet, planner: CEMGoalPlanner, instructions: list) -> list[dict]:
    """Encodes and plans each instruction (encoded like ``train_set``): chosen goal, predicted
    distance and the planner's verdict; one it cannot encode at all is not understood."""
    rows = [{"instruction": i} for i in instructions]
    encodable = [r for r in rows if train_set.understands(r["instruction"])]
    for r in rows:
        r["understood"] = False  # cannot even be encoded: an unknown word, a wrong-size code
    if encodable:
        probe = train_set.subset([r["instruction"] for r in encodable],
                                 [[0.0] * train_set.goals.shape[-1]] * len(encodable))
        td = probe.make_encoder()(TensorDict({keys.INSTRUCTION: probe.codes}, [len(probe)]))
        planner.reset_plan()
        td = planner(td)
        planner.reset_plan()
        for r, goal, dist, ok in zip(encodable, td[keys.GOAL], td[keys.DISTANCE], td[keys.UNDERSTOOD], strict=True):
            r.update(chosen_goal=goal.tolist(), predicted_distance=dist.item(), understood=bool(ok.item()))
    return rows


def make_planner(head, recipe: Recipe, threshold: float | None) -> CEMGoalPlanner:
    p = recipe.planner
    low, high = goal_box(recipe.env.task)
    return CEMGoalPlanner(head, low, high, population=p.population, elites=p.elites,
                          first_population=p.first_population,
                          iterations=p.iterations, time_budget_s=p.time_budget_s,
                          tolerance=p.tolerance, refusal_threshold=threshold)


def refusal_threshold(recipe: Recipe, head, instructions: InstructionSet) -> float | None:
    p = recipe.planner
    if not p.refusal:
        return None
    if p.refusal_threshold > 0:
        return p.refusal_threshold
    return calibrate_refusal(make_planner(head, recipe, None), instructions, p.refusal_margin,
                             p.refusal_floor)


def adapt(recipe: Recipe, demos: str, eval_path: str | None, out_dir: Path,
          policy_source: str = "zoo", episodes_per_instruction: int = 1) -> dict:
    seed_everything(recipe.seed)
    task = recipe.env.task
    policy_file, pairs_file = policy_files(policy_source, task)
    check_action_frame(policy_file, recipe.env.action_frame)
    # --- stage 1 only: the head, from the new demonstrations and the stored (g, g′) pairs.
    # The clock includes reading and encoding the demonstrations (for English: loading the
    # sentence model and the prior).
    start = time.perf_counter()
    train_set = load_instructions(recipe, demos)
    tuples = build_tuples(train_set, load_goal_pairs(pairs_file), train_set.make_encoder())
    low, high = goal_box(task)
    head = train_distance_head(tuples, low, high, recipe.distance, progress=False).head
    threshold = refusal_threshold(recipe, head, train_set)
    adapt_s = time.perf_counter() - start
    summary = {"task": task, "demonstrations": len(train_set), "adapt_wall_time_s": adapt_s,
               "refusal_threshold": threshold, "policy": str(policy_file)}
    if eval_path is not None:
        summary.update(evaluate_instructions(recipe, train_set, head, threshold, policy_file,
                                             read_eval_lines(eval_path), episodes_per_instruction))
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary


def evaluate_instructions(recipe, train_set: InstructionSet, head, threshold, policy_file,
                          lines, episodes_per_instruction: int) -> dict:
    task = recipe.env.task
    planner = make_planner(head, recipe, threshold)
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
            env = make_env(task, seed=recipe.seed + 30_000, instructions=subset,
                           instruction_order="cycle", action_frame=recipe.env.action_frame)
            agent, _ = load_policy(policy_file, env, task)
            pipe = instruction_pipeline(subset.make_encoder(), planner, agent.actor) \
                if pipeline_of == "instruction" else oracle_pipeline(agent.actor)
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
    errors = [torch.tensor(r["chosen_goal"]).sub(torch.tensor(r["goal"])).norm().item()
              for r in follow if "chosen_goal" in r]
    return {
        "success_rate": sum(r["success"] for r in follow) / n_follow,
        # the oracle follows the same lines (those the vocabulary can encode) given g*
        "oracle_success_rate": sum(oracle) / max(len(oracle), 1),
        "goal_error_m": sum(errors) / len(errors) if errors else None,
        "rejected": {"out_of_domain": sum(not r["understood"] for r in refuse),
                     "out_of_domain_total": len(refuse),
                     "valid": sum(not r["understood"] for r in follow), "valid_total": len(follow)},
        "per_instruction": rows,
    }
