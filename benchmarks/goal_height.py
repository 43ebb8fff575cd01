"""Where a trained policy succeeds: its final policy's success split by whether the goal lies
level with the object's start or above it (PickAndPlace's goals in the air).

    python benchmarks/goal_height.py NAME=RUN_DIR [NAME=RUN_DIR ...] [--episodes 100]
        [--seed 777] [--axis 2] [--out goal_height.json]

A goal is ``raised`` where its coordinate ``--axis`` (Fetch: z, up) exceeds the achieved goal's
at the reset by more than the task's success radius (``task.radius``): a goal the policy can
reach only by lifting the object. For a pick-and-place task a success rate near the share of
level goals, 0 on raised ones, is a policy that pushes and does not grasp. Runs ``--episodes``
deterministic episodes of each run's ``policy.pt`` on fresh goals (``--seed``); writes
benchmarks/results/OUT and its plot. Every run meets the same goals, so ``all`` also tells
whether a retrained policy beats the zoo's on its task: ``goalmap train-policy
recipes/TASK.yaml --out DIR`` (``policy.source: zoo``) copies the zoo's policy into a run DIR.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import torch
from _common import named_run_dirs, write_json
from policy_learning import final_rollouts

from torchrl_goalmap import keys
from torchrl_goalmap.config import load_recipe
from torchrl_goalmap.envs import describe_task
from torchrl_goalmap.run_files import POLICY_FILE, RECIPE_FILE


def split_by_height(rollouts: list, axis: int, radius: float) -> dict:
    """Success of the final step over all episodes, the level goals and the raised ones."""
    goal = torch.stack([td[keys.GOAL][0] for td in rollouts])
    start = torch.stack([td[keys.ACHIEVED_GOAL][0] for td in rollouts])
    success = torch.stack([td[keys.NEXT, keys.SUCCESS][-1].float().reshape(()) for td in rollouts])
    raised = goal[:, axis] > start[:, axis] + radius

    def share(mask):
        n = int(mask.sum())
        return {"episodes": n, "success_rate": success[mask].mean().item() if n else None}

    return {
        "all": share(torch.ones_like(raised)),
        "level": share(~raised),
        "raised": share(raised),
    }


def evaluate(run_dir: Path, episodes: int, seed: int, axis: int) -> dict:
    recipe = load_recipe(run_dir / RECIPE_FILE)
    radius = describe_task(recipe.env).radius
    rollouts, info = final_rollouts(recipe, run_dir, episodes, seed)
    split = split_by_height(rollouts, axis, radius)
    return {
        "source": str(run_dir),
        "task": recipe.env.task,
        "env_steps": info.get("env_steps"),
        "radius": radius,
        **split,
    }


def plot(result: dict, path: Path) -> None:
    names = list(result["runs"])
    fig, ax = plt.subplots(figsize=(1.8 + 2.2 * len(names), 3.6))
    for j, part in enumerate(("all", "level", "raised")):
        # no bar for a part without episodes (Push: no goal is raised), not a bar at 0
        ys = [result["runs"][n][part]["success_rate"] for n in names]
        ys = [float("nan") if y is None else y for y in ys]
        ax.bar([i + 0.27 * (j - 1) for i in range(len(names))], ys, 0.27, label=part)
    ax.set_xticks(range(len(names)), names, rotation=10, fontsize=8)
    ax.set_ylim(0, 1.02)
    ax.set_ylabel(f"final success ({result['episodes']} episodes)")
    ax.set_title("success by goal height: level with the object, or raised", fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="+", metavar="NAME=RUN_DIR")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--seed", type=int, default=777)
    parser.add_argument("--axis", type=int, default=2, help="the goal coordinate that is up")
    parser.add_argument("--out", default="goal_height.json")
    args = parser.parse_args(argv)
    runs = {}
    for name, run_dir in named_run_dirs(args.runs, "goal_height", needs=POLICY_FILE).items():
        runs[name] = evaluate(run_dir, args.episodes, args.seed, args.axis)
        print(name, runs[name], flush=True)
    result = {
        "command": "python benchmarks/goal_height.py "
        + " ".join(sys.argv[1:] if argv is None else argv),
        "episodes": args.episodes,
        "seed": args.seed,
        "axis": args.axis,
        "runs": runs,
    }
    path = write_json(args.out, result)
    plot(result, path.with_suffix(".png"))
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
