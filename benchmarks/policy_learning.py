"""Deterministic success of DDPG + HER against env steps and training wall seconds.

    python benchmarks/policy_learning.py --tasks FetchReach-v4 --seeds 3 --env-steps 5000

Writes benchmarks/results/policy_learning.json and policy_learning.png.
"""
from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from _common import RESULTS, write_json

from torchrl_goalmap.config import load_recipe
from torchrl_goalmap.train_policy import train_policy

RECIPES = Path(__file__).parents[1] / "recipes"
RECIPE = {"FetchReach-v4": RECIPES / "fetch_reach.yaml"}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--tasks", nargs="+", default=["FetchReach-v4"])
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--env-steps", type=int, default=5000)
    parser.add_argument("--eval-every", type=int, default=500)
    parser.add_argument("--eval-episodes", type=int, default=100)
    parser.add_argument("--target", type=float, default=0.95, help="success level to report reaching")
    parser.add_argument("overrides", nargs="*", help="recipe overrides, section.key=value")
    args = parser.parse_args(argv)

    runs = []
    for task in args.tasks:
        for seed in range(args.seeds):
            recipe = load_recipe(RECIPE.get(task, RECIPES / "base.yaml"), [
                f"env.task={task}", f"seed={seed}", f"policy.total_frames={args.env_steps}",
                f"policy.eval_every_frames={args.eval_every}",
                f"policy.eval_episodes={args.eval_episodes}", "policy.goal_pairs_episodes=0",
                *args.overrides])
            result = train_policy(recipe, progress=False, on_eval=lambda e, t=task, s=seed: print(t, s, e, flush=True))
            runs.append({"task": task, "seed": seed, "evals": [
                {k: e[k] for k in ("env_steps", "wall_s", "success_rate")} for e in result.evals]})

    summary = {}
    for task in args.tasks:
        task_runs = [r for r in runs if r["task"] == task]
        steps = [e["env_steps"] for e in task_runs[0]["evals"]]
        median = [statistics.median(r["evals"][i]["success_rate"] for r in task_runs)
                  for i in range(len(steps))]
        reached = next((s for s, m in zip(steps, median, strict=True) if m >= args.target), None)
        summary[task] = {"median_success": dict(zip(map(str, steps), median, strict=True)),
                         f"env_steps_to_median_{args.target}": reached}

    path = write_json("policy_learning.json", {
        "command": "python benchmarks/policy_learning.py " + " ".join(sys.argv[1:] if argv is None else argv),
        "eval_episodes": args.eval_episodes, "runs": runs, "summary": summary})

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for r in runs:
        xs = [e["env_steps"] for e in r["evals"]]
        ws = [e["wall_s"] for e in r["evals"]]
        ys = [e["success_rate"] for e in r["evals"]]
        label = f"{r['task']} seed {r['seed']}"
        axes[0].plot(xs, ys, marker=".", label=label)
        axes[1].plot(ws, ys, marker=".", label=label)
    for ax, xlabel in zip(axes, ("env steps", "training wall seconds"), strict=True):
        ax.axhline(args.target, color="grey", lw=0.8, ls="--")
        ax.set_xlabel(xlabel)
        ax.set_ylabel(f"deterministic success ({args.eval_episodes} episodes)")
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle("DDPG + HER (torchrl_goalmap)")
    fig.tight_layout()
    fig.savefig(RESULTS / "policy_learning.png", dpi=120)
    print(f"wrote {path}")
    print(summary)
    return 0


if __name__ == "__main__":
    sys.exit(main())
