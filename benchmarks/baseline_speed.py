"""Training speed of the paper's baselines beside the HER agent's, measured alike, so that no
comparison of the data-efficiency scripts is won or lost by a slower code path.

    python benchmarks/baseline_speed.py [--tasks FetchReach-v4 FetchPush-v4] [--frames 3000] \
        [--warmup-frames 1000] [--rounds 3] [--bc-pairs 4096] [--bc-steps 2000]

RL: env steps/s over whole update cycles — the task recipe's collection and updates, evaluation
off — of ours' stage 2 (goals, HER buffer) and of the RL baseline (``baseline.kind: rl``: the
same loop in instruction mode, a plain buffer), each run a fresh process, the two interleaved
(every other round in reverse order) so the machine's drift hits them alike; the measure is
``training_speed.py``'s. The ratio is the median of the per-round ratios rl / ours. BC: gradient
steps/s of ``train_bc`` (the recipe's ``baseline`` section) on ``--bc-pairs`` recorded expert
pairs, and the DDPG updates/s the RL runs imply (env steps/s × updates per collected env step),
for scale: BC's budget is pairs and steps, never seconds.

Writes benchmarks/results/baseline_speed.json (or ``--out``) and its PNG.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from _common import RESULTS, write_result
from _experiments import TASK_RECIPES
from training_speed import run_tree

# one JSON line out, as training_speed's run: the training clock at each one-episode
# evaluation (which the clock does not count); "rl" trains the baseline on the recipe's set
_RUN = """
import json, sys
from torchrl_goalmap.config import load_recipe
from torchrl_goalmap.workflows.train import load_instructions
from torchrl_goalmap.workflows.train import train_policy
if __name__ == "__main__":
    kind, path, *overrides = sys.argv[1:]
    recipe = load_recipe(path, overrides)
    instructions = load_instructions(recipe) if kind == "rl" else None
    result = train_policy(recipe, progress=False, instructions=instructions)
    print(json.dumps([(e["env_steps"], e["wall_s"]) for e in result.evals]))
"""
ARMS = ("ours", "rl")
ROOT = Path(__file__).resolve().parent.parent


def bc_speed(task: str, pairs: int, steps: int, overrides: list[str]) -> dict:
    from torchrl_goalmap.config import load_recipe
    from torchrl_goalmap.workflows.train import load_instructions, record_expert, train_bc

    recipe = load_recipe(TASK_RECIPES[task], [f"baseline.bc_steps={steps}", *overrides])
    instructions = load_instructions(recipe)
    data = record_expert(recipe, instructions, pairs)
    start = time.perf_counter()
    train_bc(recipe, instructions, data.pairs)  # its env and encoder set-up included
    wall = time.perf_counter() - start
    return {
        "pairs": data.pairs.shape[0],
        "steps": steps,
        "batch_size": recipe.baseline.bc_batch_size,
        "wall_s": wall,
        "steps_per_s": steps / wall,
    }


def plot(result: dict, path: Path) -> None:
    tasks = list(result["tasks"])
    fig, axes = plt.subplots(1, len(tasks), figsize=(3.2 * len(tasks), 3.4), squeeze=False)
    for ax, task in zip(axes[0], tasks, strict=True):
        t = result["tasks"][task]
        for i, arm in enumerate(ARMS):
            rounds = [r[arm]["steps_per_s"] for r in t["rounds"]]
            ax.scatter([i] * len(rounds), rounds, color="0.5", s=14, zorder=2)
            ax.bar(i, t["steps_per_s"][arm], color=f"C{i}", alpha=0.7, zorder=1)
        ax.set_xticks(range(len(ARMS)), ["ours (HER)", "RL baseline"])
        ax.set_title(f"{task}: rl/ours {t['ratio_rl_to_ours']:.2f}", fontsize=9)
        ax.set_ylabel("training env steps/s")
    fig.suptitle(f"whole update cycles ({result['machine_cpu']})", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--tasks", nargs="+", default=["FetchReach-v4", "FetchPush-v4"])
    parser.add_argument("--frames", type=int, default=3000)
    parser.add_argument(
        "--warmup-frames", type=int, default=1000, help="not timed: start-up and a first fill"
    )
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--bc-pairs", type=int, default=4096)
    parser.add_argument("--bc-steps", type=int, default=2000)
    parser.add_argument("--out", type=Path, default=RESULTS / "baseline_speed.json")
    parser.add_argument("overrides", nargs="*", help="recipe overrides for every run, key=value")
    args = parser.parse_args(argv)
    unknown = [t for t in args.tasks if t not in TASK_RECIPES]
    if unknown:
        print(
            f"baseline_speed: --tasks {unknown[0]!r}; valid: {', '.join(TASK_RECIPES)}",
            file=sys.stderr,
        )
        return 2
    from torchrl_goalmap.config import load_recipe
    from torchrl_goalmap.record import cpu_model
    from torchrl_goalmap.workflows.defaults import resolved

    overrides = ["policy.source=train", *args.overrides]
    result = {
        "command": "python benchmarks/baseline_speed.py "
        + " ".join(sys.argv[1:] if argv is None else argv),
        "frames": args.frames,
        "warmup_frames": args.warmup_frames,
        "overrides": args.overrides,
        "machine_cpu": cpu_model(),
        "tasks": {},
    }
    for task in args.tasks:
        recipe = str(TASK_RECIPES[task])
        rounds = []
        for i in range(args.rounds):
            order = ARMS if i % 2 == 0 else ARMS[::-1]
            rounds.append(
                {
                    arm: run_tree(
                        ROOT,
                        recipe,
                        args.frames,
                        args.warmup_frames,
                        overrides,
                        script=_RUN,
                        script_args=(arm,),
                    )
                    for arm in order
                }
            )
            print(task, {a: round(r["steps_per_s"], 1) for a, r in rounds[-1].items()}, flush=True)
        cfg = resolved(load_recipe(recipe, overrides))  # the sizes the runs trained with
        updates_per_step = cfg.optim.updates_per_batch / cfg.collector.frames_per_batch
        speed = {a: statistics.median(r[a]["steps_per_s"] for r in rounds) for a in ARMS}
        bc = bc_speed(task, args.bc_pairs, args.bc_steps, args.overrides)
        print(task, "bc", round(bc["steps_per_s"], 1), flush=True)
        result["tasks"][task] = {
            "recipe": Path(recipe).name,
            "steps_per_s": speed,
            "ratio_rl_to_ours": statistics.median(
                r["rl"]["steps_per_s"] / r["ours"]["steps_per_s"] for r in rounds
            ),
            "ddpg_updates_per_s": {a: s * updates_per_step for a, s in speed.items()},
            "ddpg_batch_size": cfg.buffer.batch_size,
            "bc": bc,
            "rounds": rounds,
        }
    path = write_result(args.out, result)
    plot(result, args.out.with_suffix(".png"))
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
