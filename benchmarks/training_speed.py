"""Env steps/s of a real training run — a recipe's collection and update cycles, evaluation
off — for several source trees of this library, side by side in one run.

    python benchmarks/training_speed.py --tree before=/path/to/checkout --tree after=. \
        [--recipe recipes/fetch_push.yaml] [--frames 4000] [--rounds 3] [--out-name NAME] \
        [--run-dir] [key=value ...]

A relative ``--recipe`` is read from each tree, so every tree trains the recipe as it shipped it.
Each tree is a checkout of torchrl_goalmap (a ``git worktree`` of an older commit, say); each
run is a fresh process that imports the package from its tree, so one tree's code never sees
another's. Rounds interleave the trees (every other round in reverse order), so that the
machine's drift hits them alike; each tree's figure is the median over rounds, and each ratio
to the first tree is the median of the per-round ratios. This is the measure the library's
rule for keeping a speed-up is stated in: a fast path stays only where it moves this figure.

``--run-dir``: each run trains into a temporary run directory, as ``goalmap train-policy --out``
does (metrics CSVs, checkpoints every ``checkpoint.every_frames`` given as an override), and the
clock is the wall clock between evaluations, checkpoints included: the cost of checkpointing.

Writes benchmarks/results/training_speed.json (or ``--out-name``) and its PNG.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from _common import RESULTS, commit, write_json

# run in the tree's own interpreter session: the recipe's training, the policy trained (not the
# zoo's), one JSON line out: the training clock at each (one-episode) evaluation, which the
# clock does not count
_RUN = """
import json, sys
from torchrl_goalmap.config import load_recipe
try:
    from torchrl_goalmap.workflows.train import train_policy
except ImportError:  # a tree from before train_policy joined the workflows
    from torchrl_goalmap.training.policy import train_policy
if __name__ == "__main__":
    result = train_policy(load_recipe(sys.argv[1], sys.argv[2:]), progress=False)
    print(json.dumps([(e["env_steps"], e["wall_s"]) for e in result.evals]))
"""

# the same in a temporary run directory; the clock: wall time since the start at each
# evaluation, so that checkpoints (which the training clock leaves out) count
_RUN_IN_DIR = """
import json, sys, tempfile, time
from torchrl_goalmap.config import load_recipe
try:
    from torchrl_goalmap.workflows.train import train_policy
except ImportError:  # a tree from before train_policy joined the workflows
    from torchrl_goalmap.training.policy import train_policy
if __name__ == "__main__":
    start, clock = time.perf_counter(), []
    with tempfile.TemporaryDirectory() as run_dir:
        train_policy(
            load_recipe(sys.argv[1], sys.argv[2:]),
            run_dir,
            progress=False,
            on_eval=lambda e: clock.append((e["env_steps"], time.perf_counter() - start)),
        )
    print(json.dumps(clock))
"""


def run_tree(
    tree: Path,
    recipe: str,
    frames: int,
    warmup: int,
    overrides: list[str],
    script: str = _RUN,
    script_args: tuple[str, ...] = (),
) -> dict:
    """One training run of ``recipe`` with the package imported from ``tree``: env steps/s
    from the end of the first ``warmup`` frames (worker start-up, the first resets, a buffer
    smaller than a batch) to the end of the run. ``script`` (given ``script_args``, then the
    recipe and its overrides) prints the clock as ``_RUN`` does."""
    args = [
        "policy.source=train",
        f"collector.total_frames={frames}",
        f"evaluation.every_frames={warmup}",
        "evaluation.train_episodes=1",
        "evaluation.goal_pairs_episodes=0",
        "checkpoint.every_frames=0",
        *overrides,
    ]
    env = {**os.environ, "PYTHONPATH": str(tree), "WANDB_MODE": "offline"}
    out = subprocess.run(
        [sys.executable, "-c", script, *script_args, recipe, *args],
        cwd=tree,
        env=env,
        capture_output=True,
        text=True,
    )
    if out.returncode != 0:
        raise RuntimeError(f"training in {tree} failed:\n{out.stderr[-2000:]}")
    clock = json.loads(out.stdout.strip().splitlines()[-1])
    (steps0, wall0), (steps1, wall1) = clock[0], clock[-1]
    return {"clock": clock, "steps_per_s": (steps1 - steps0) / (wall1 - wall0)}


def plot(result: dict, path: Path) -> None:
    names = list(result["steps_per_s"])
    fig, ax = plt.subplots(figsize=(1.6 + 1.4 * len(names), 3.6))
    for i, name in enumerate(names):
        rounds = [r[name]["steps_per_s"] for r in result["rounds"]]
        ax.scatter([i] * len(rounds), rounds, color="0.6", s=14, zorder=2)
        ax.bar(i, result["steps_per_s"][name], color="C0", alpha=0.7, zorder=1)
    ax.set_xticks(range(len(names)), names, rotation=15)
    ax.set_ylabel("training env steps/s")
    ax.set_title(f"{Path(result['recipe']).name}: whole update cycles ({result['machine_cpu']})")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--tree",
        action="append",
        required=True,
        metavar="NAME=PATH",
        help="a checkout to measure; the first is the reference of the ratios",
    )
    parser.add_argument("--recipe", default="recipes/fetch_push.yaml")
    parser.add_argument("--frames", type=int, default=4000)
    parser.add_argument(
        "--warmup-frames", type=int, default=1000, help="not timed: start-up and a first fill"
    )
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--out-name", default="training_speed")
    parser.add_argument(
        "--run-dir",
        action="store_true",
        help="train into a run directory and time checkpoints too (see the module's doc)",
    )
    parser.add_argument(
        "--variant",
        action="append",
        default=[],
        metavar="NAME=KEY=VALUE[,KEY=VALUE]",
        help="an arm on the first tree with these overrides besides the common ones (a "
        "recipe variant, say a stage-2 lever, timed beside the recipe)",
    )
    parser.add_argument("overrides", nargs="*", help="recipe overrides, key=value")
    args = parser.parse_args(argv)
    trees, extra = {}, {}
    for item in args.tree:
        name, sep, path = item.partition("=")
        if not sep or not name or not Path(path, "torchrl_goalmap").is_dir():
            print(
                f"training_speed: --tree {item!r}; expected NAME=PATH of a checkout",
                file=sys.stderr,
            )
            return 2
        trees[name] = Path(path).resolve()
        extra[name] = []
    for item in args.variant:
        name, sep, overrides = item.partition("=")
        if not sep or not name or name in trees:
            print(f"training_speed: --variant {item!r}; expected a new NAME=KEY=VALUE,...")
            return 2
        trees[name] = next(iter(trees.values()))
        extra[name] = [o for o in overrides.split(",") if o]
    # a relative recipe is each tree's own copy (an older tree may not read a newer recipe's
    # keys): every tree trains the recipe as it shipped it
    recipes = {
        n: str(Path(args.recipe) if Path(args.recipe).is_absolute() else p / args.recipe)
        for n, p in trees.items()
    }
    missing = [r for r in recipes.values() if not Path(r).is_file()]
    if missing:
        print(f"training_speed: --recipe {args.recipe!r}: {missing[0]} not found", file=sys.stderr)
        return 2
    rounds = []
    for i in range(args.rounds):
        order = list(trees) if i % 2 == 0 else list(trees)[::-1]
        rounds.append(
            {
                n: run_tree(
                    trees[n],
                    recipes[n],
                    args.frames,
                    args.warmup_frames,
                    [*args.overrides, *extra[n]],
                    script=_RUN_IN_DIR if args.run_dir else _RUN,
                )
                for n in order
            }
        )
        print(json.dumps({n: round(r["steps_per_s"], 1) for n, r in rounds[-1].items()}))
    first = next(iter(trees))
    from torchrl_goalmap.record import cpu_model

    result = {
        "command": "python benchmarks/training_speed.py "
        + " ".join(sys.argv[1:] if argv is None else argv),
        "recipe": args.recipe,
        "frames": args.frames,
        "warmup_frames": args.warmup_frames,
        "overrides": args.overrides,
        "clock": "wall, checkpoints included" if args.run_dir else "training (no run directory)",
        "trees": {
            n: {"path": str(p), "commit": commit(p), "overrides": extra[n]}
            for n, p in trees.items()
        },
        "machine_cpu": cpu_model(),
        "steps_per_s": {n: statistics.median(r[n]["steps_per_s"] for r in rounds) for n in trees},
        "ratios_to_" + first: {
            n: statistics.median(r[n]["steps_per_s"] / r[first]["steps_per_s"] for r in rounds)
            for n in trees
        },
        "rounds": rounds,
    }
    path = write_json(f"{args.out_name}.json", result)
    plot(result, RESULTS / f"{args.out_name}.png")
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
