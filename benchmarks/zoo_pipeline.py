"""The instruction pipeline on each task's recipe with the zoo's policy, under two stage-1
settings side by side: does a planner or distance-head default change what the pipeline
achieves?

    python benchmarks/zoo_pipeline.py [--tasks FetchReach-v4 ...] [--episodes 100]
    python benchmarks/zoo_pipeline.py --previous distance.batch_size=512 distance.steps=3000 \
        --out-name zoo_pipeline_head

For each task its recipe (``recipes/``, ``policy.source: zoo``) fits the distance head from
the bundled demonstrations and the zoo's goal pairs, as ``goalmap run`` does; then the pipeline
follows the recipe's instructions for ``--episodes`` episodes with the recipe as it is (today's
defaults) and with the overrides of ``--previous`` (the defaults before), on the same env seeds
and from the same torch seed. Where ``--previous`` changes the ``distance`` section its head is
fitted anew from the same seed; else both follow one head. The oracle (the same policy given
g*) runs once. Resumable per task; writes benchmarks/results/OUT_NAME.json and .png.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from _common import RESULTS, write_json

from torchrl_goalmap.config import load_recipe
from torchrl_goalmap.seeding import seed_everything
from torchrl_goalmap.workflows.common import fit_distance_head, plan_and_follow, policy_files
from torchrl_goalmap.workflows.train import load_instructions

RECIPES = {
    "FetchReach-v4": "recipes/fetch_reach.yaml",
    "FetchPush-v4": "recipes/fetch_push.yaml",
    "FetchPickAndPlace-v4": "recipes/fetch_pick_and_place.yaml",
    "FetchSlide-v4": "recipes/fetch_slide.yaml",
}
PREVIOUS = ["planner.population=256", "planner.elites=32", "planner.first_population=0"]


def follow(recipe, instructions, head, policy_file, episodes: int, oracle: bool) -> dict:
    seed_everything(recipe.seed)  # as `goalmap evaluate` does
    planner, run = plan_and_follow(recipe, instructions, head, policy_file, episodes, oracle=oracle)
    out = {
        "planner": dataclasses.asdict(recipe.planner),
        "distance": dataclasses.asdict(recipe.distance),
        "success_rate": run["success_rate"],
        "goal_error_m": run["goal_error_m"],
        "refusal_threshold": planner.refusal_threshold,
        "refused": sum(not r["understood"] for r in run["per_instruction"]),
    }
    if oracle:
        out["oracle_success_rate"] = run["oracle_success_rate"]
    return out


def plot(result: dict, path) -> None:
    """Success per task under both planner settings and the oracle's."""
    by_task = result["by_task"]
    fig, ax = plt.subplots(figsize=(7, 3.5))
    names = list(by_task)
    xs = range(len(names))
    for shift, (label, get) in enumerate(
        [
            ("defaults", lambda r: r["defaults"]["success_rate"]),
            ("previous defaults", lambda r: r["previous"]["success_rate"]),
            ("oracle (g* given)", lambda r: r["defaults"]["oracle_success_rate"]),
        ]
    ):
        ax.bar(
            [x + 0.27 * (shift - 1) for x in xs],
            [get(by_task[n]) for n in names],
            0.27,
            label=label,
        )
    ax.set_xticks(list(xs), [n.replace("Fetch", "").replace("-v4", "") for n in names])
    ax.set_ylabel("instruction success")
    ax.set_ylim(0, 1.05)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--tasks", nargs="+", default=list(RECIPES), choices=list(RECIPES))
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument(
        "--previous",
        nargs="*",
        default=PREVIOUS,
        help="the other settings (planner or distance keys)",
    )
    p.add_argument("--out-name", default="zoo_pipeline")
    a = p.parse_args(argv)
    out = RESULTS / f"{a.out_name}.json"
    by_task = json.loads(out.read_text()).get("by_task", {}) if out.exists() else {}
    root = Path(__file__).resolve().parent.parent
    for task in a.tasks:
        if task in by_task:
            continue
        recipe = load_recipe(root / RECIPES[task])
        instructions = load_instructions(recipe)
        policy_file, pairs_file = policy_files("zoo", task)
        seed_everything(recipe.seed)
        head = fit_distance_head(recipe, instructions, pairs_file).head
        now = follow(recipe, instructions, head, policy_file, a.episodes, oracle=True)
        before_recipe = load_recipe(root / RECIPES[task], a.previous)
        before_head = head
        if before_recipe.distance != recipe.distance:
            seed_everything(recipe.seed)
            before_head = fit_distance_head(before_recipe, instructions, pairs_file).head
        before = follow(
            before_recipe, instructions, before_head, policy_file, a.episodes, oracle=False
        )
        by_task[task] = {"defaults": now, "previous": before, "episodes": a.episodes}
        print(task, now["success_rate"], before["success_rate"], flush=True)
        write_json(
            out.name,
            {
                "command": "python benchmarks/zoo_pipeline.py "
                + " ".join(sys.argv[1:] if argv is None else argv),
                "previous": a.previous,
                "by_task": by_task,
            },
        )
    plot(json.loads(out.read_text()), RESULTS / f"{a.out_name}.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
