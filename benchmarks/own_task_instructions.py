"""Stage 1 on a task of one's own: instruction sets of k places drawn at random among the goals
the task's policy is known to reach, as ``instruction_sets.py`` draws symbolic places for Fetch.

    python benchmarks/own_task_instructions.py [--recipe recipes/point_maze_umaze.yaml] \
        [--policy zoo|RUN_DIR] [--k 8] [--draws 6] [--tests-per-place 3]

Nothing here knows the task: places come from the policy's stored (asked, reached) goal pairs
(a maze's reached goals lie in its corridors, never in a wall), at least ``--separation`` apart
(default: the recipe's training radius), each a symbol demonstrated once at its place.
The distance head is fitted on those k demonstrations with the recipe's stage-1 settings (as
``goalmap adapt`` does); each place is then followed ``--tests-per-place`` times by the pipeline
and, handed g*, by the oracle (the same policy), from the same env seed, in the recipe's env.
The draws use seeds from 15,000 up: no choice in the library or its recipes was made on them.

Reported per draw: pipeline and oracle success, their ratio, the planned goal's error; over
draws: the median and the worst ratio. Writes benchmarks/results/own_task_instructions.json
(``--out``) and its plot.
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import torch
from _common import RESULTS

from torchrl_goalmap import keys
from torchrl_goalmap.assets import zoo_goal_pairs_path, zoo_path
from torchrl_goalmap.collectors.episodes import run_episodes
from torchrl_goalmap.config import load_recipe
from torchrl_goalmap.data.goal_pairs import load_goal_pairs
from torchrl_goalmap.data.instructions import SYMBOLIC, InstructionSet
from torchrl_goalmap.envs import make_env
from torchrl_goalmap.modules.agent import load_policy
from torchrl_goalmap.modules.pipeline import instruction_pipeline, oracle_pipeline
from torchrl_goalmap.record import cpu_model, write_result
from torchrl_goalmap.run_files import GOAL_PAIRS_FILE, POLICY_FILE
from torchrl_goalmap.seeding import seed_everything
from torchrl_goalmap.workflows.common import (
    calibrated_threshold,
    fit_distance_head,
    plan_instructions,
    recipe_planner,
)

SEED_BASE = 15_000


def policy_files(recipe, policy: str) -> tuple[Path, Path]:
    if policy == "zoo":
        return zoo_path(recipe.env.task), zoo_goal_pairs_path(recipe.env.task)
    return Path(policy) / POLICY_FILE, Path(policy) / GOAL_PAIRS_FILE


def draw_places(reached: torch.Tensor, k: int, separation: float, seed: int) -> torch.Tensor:
    """``k`` reached goals, in a random order, each at least ``separation`` from those before."""
    order = torch.randperm(reached.shape[0], generator=torch.Generator().manual_seed(seed))
    places: list[torch.Tensor] = []
    for i in order.tolist():
        if all((reached[i] - p).norm() >= separation for p in places):
            places.append(reached[i])
            if len(places) == k:
                return torch.stack(places).float()
    raise SystemExit(
        f"own_task_instructions: only {len(places)} of the reached goals are {separation} apart; "
        f"ask for fewer places (--k) or a smaller --separation"
    )


def follow(recipe, test: InstructionSet, pipeline, seed: int) -> list[bool]:
    """One episode per test instruction, in turn, from the same env seed: success at the end."""
    env = make_env(recipe.env, seed=seed, instructions=test, instruction_order="cycle")
    rollouts = run_episodes(env, pipeline, len(test))
    env.close()
    return [bool(td["next", keys.SUCCESS][-1].item()) for td in rollouts]


def one_draw(recipe, policy: str, k: int, per_place: int, separation: float, seed: int) -> dict:
    policy_file, pairs_file = policy_files(recipe, policy)
    reached = load_goal_pairs(pairs_file)["reached_goal"]
    places = draw_places(reached, k, separation, seed)
    names = [f"place-{i}" for i in range(k)]
    demos = InstructionSet(
        SYMBOLIC, list(names), torch.arange(k).unsqueeze(-1), places, tuple(names)
    )
    test = demos.subset(names * per_place, places.repeat(per_place, 1).tolist())
    seed_everything(seed)
    head = fit_distance_head(recipe, demos, pairs_file).head
    threshold = calibrated_threshold(recipe, head, demos)
    rows = plan_instructions(demos, recipe_planner(recipe, head, threshold), test.instructions)
    error = torch.tensor([r["chosen_goal"] for r in rows]).sub(test.goals).norm(dim=-1)
    env = make_env(recipe.env, instructions=test)
    agent, _ = load_policy(
        policy_file, env, recipe.env.task, actor=recipe.policy.actor, critic=recipe.policy.critic
    )
    env.close()
    planner = recipe_planner(recipe, head, threshold)
    ok = follow(
        recipe, test, instruction_pipeline(demos.make_encoder(), planner, agent.actor), seed
    )
    oracle = follow(recipe, test, oracle_pipeline(agent.actor), seed)
    success, oracle_success = sum(ok) / len(ok), sum(oracle) / len(oracle)
    return {
        "seed": seed,
        "places": places.tolist(),
        "success_rate": success,
        "oracle_success_rate": oracle_success,
        "ratio": success / oracle_success if oracle_success else None,
        "goal_error": {"median": error.median().item(), "max": error.max().item()},
        "refused_valid": sum(not r["understood"] for r in rows) / len(rows),
        "tests": len(test),
    }


def plot(result: dict, path: Path) -> None:
    draws = result["draws"]
    fig, ax = plt.subplots(figsize=(5.5, 3.4))
    x = range(len(draws))
    ax.bar([i - 0.2 for i in x], [d["success_rate"] for d in draws], 0.4, label="pipeline")
    ax.bar([i + 0.2 for i in x], [d["oracle_success_rate"] for d in draws], 0.4, label="oracle")
    ax.set_xticks(list(x), [str(d["seed"]) for d in draws], rotation=30)
    ax.set_xlabel("draw seed")
    ax.set_ylabel("success")
    ax.set_ylim(0, 1.05)
    ax.set_title(
        f"{result['task']}: k = {result['k']} random places (median ratio "
        f"{result['ratio']['median']:.2f}, worst {result['ratio']['worst']:.2f})",
        fontsize=9,
    )
    ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--recipe", default="recipes/point_maze_umaze.yaml")
    p.add_argument("--policy", default="zoo", help="'zoo' or a run directory (policy, goal pairs)")
    p.add_argument("--k", type=int, default=8)
    p.add_argument("--draws", type=int, default=6)
    p.add_argument("--tests-per-place", type=int, default=3)
    p.add_argument("--separation", type=float, default=None)
    p.add_argument("--out", type=Path, default=RESULTS / "own_task_instructions.json")
    p.add_argument("overrides", nargs="*", help="recipe overrides, key=value")
    a = p.parse_args(argv)
    recipe_path = Path(a.recipe)
    if not recipe_path.is_file():
        recipe_path = Path(__file__).resolve().parent.parent / a.recipe
    recipe = load_recipe(recipe_path, a.overrides)
    separation = a.separation if a.separation is not None else recipe.buffer.reward_threshold
    draws = []
    for i in range(a.draws):
        draws.append(one_draw(recipe, a.policy, a.k, a.tests_per_place, separation, SEED_BASE + i))
        d = draws[-1]
        print(
            f"draw {d['seed']}: pipeline {d['success_rate']:.2f}, oracle "
            f"{d['oracle_success_rate']:.2f}, goal error median {d['goal_error']['median']:.3f}",
            flush=True,
        )
    ratios = [d["ratio"] for d in draws if d["ratio"] is not None]
    result = {
        "command": "python benchmarks/own_task_instructions.py "
        + " ".join(sys.argv[1:] if argv is None else argv),
        "task": recipe.env.task,
        "recipe": a.recipe,
        "policy": a.policy,
        "k": a.k,
        "tests_per_place": a.tests_per_place,
        "separation": separation,
        "machine_cpu": cpu_model(),
        "ratio": {"median": statistics.median(ratios), "worst": min(ratios)} if ratios else None,
        "success_rate_median": statistics.median(d["success_rate"] for d in draws),
        "oracle_success_rate_median": statistics.median(d["oracle_success_rate"] for d in draws),
        "draws": draws,
    }
    path = write_result(a.out, result)
    if ratios:
        plot(result, a.out.with_suffix(".png"))
    print(
        f"wrote {path}: ratio median {result['ratio']['median']:.2f}, worst {result['ratio']['worst']:.2f}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
