"""How often the exploring policy moves its goal: the episodes of a run's replay buffer, in the
order it collected them, binned by env steps.

    python benchmarks/goal_motion.py NAME=RUN_DIR [NAME=RUN_DIR ...] [--every 10000]
        [--out goal_motion.json]

For each bin: ``moved``, the share of episodes whose achieved goal got farther than the task's
success radius from where it began (an episode that never did gives HER no goal but "stay where
the object is"), and ``solved``, the share that ended within the radius of their own goal, among
those that did not start there. Where the achieved goal is an object (Push, PickAndPlace,
Slide), ``moved`` is how often exploration touched it: the share of episodes
``buffer.motion_share`` draws from. Reads the run's latest checkpoint (its replay buffer) and
its ``recipe.yaml`` (the task and its radius); runs nothing. Writes benchmarks/results/OUT and
its plot.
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

from torchrl_goalmap import keys
from torchrl_goalmap.config import load_recipe
from torchrl_goalmap.envs import describe_task
from torchrl_goalmap.run_files import RECIPE_FILE
from torchrl_goalmap.training.checkpointer import RunCheckpoint

BUFFER = "buffer"
ACHIEVED = f"{keys.NEXT}/{keys.ACHIEVED_GOAL}"
DONE = f"{keys.NEXT}/{keys.DONE}"


def collected_order(state: dict) -> dict:
    """The saved buffer's columns, oldest transition first (a full ring starts at its cursor)."""
    data, n = state["data"], int(state["len"])
    shift = int(state["cursor"]) % n if n == state["capacity"] and n else 0
    return {k: torch.roll(v, -shift, dims=0) for k, v in data.items()}


def episode_table(data: dict, radius: float) -> dict:
    """Per stored episode, in collected order: its length, whether its achieved goal moved
    beyond ``radius`` from its first one, whether it started at and ended at its goal."""
    ends = data[DONE].reshape(-1).nonzero(as_tuple=True)[0]
    firsts = torch.cat([ends.new_zeros(1), ends[:-1] + 1])
    achieved, goal = data[ACHIEVED], data[keys.GOAL]
    moved, at_start, solved = [], [], []
    for first, last in zip(firsts.tolist(), ends.tolist(), strict=True):
        path = achieved[first : last + 1]
        moved.append(bool(((path - path[0]).norm(dim=-1) > radius).any()))
        at_start.append(bool((path[0] - goal[first]).norm() <= radius))
        solved.append(bool((path[-1] - goal[first]).norm() <= radius))
    return {
        "steps": (ends - firsts + 1).tolist(),
        "moved": moved,
        "at_start": at_start,
        "solved": solved,
    }


def binned(table: dict, every: int) -> list[dict]:
    """The episode shares per ``every`` env steps of collection."""
    rows, collected, bin_end = [], 0, every
    share: dict[str, list] = {"moved": [], "solved": []}

    def close():
        if share["moved"]:
            rows.append(
                {
                    "env_steps": bin_end,
                    "episodes": len(share["moved"]),
                    "moved": sum(share["moved"]) / len(share["moved"]),
                    "solved": sum(share["solved"]) / max(len(share["solved"]), 1),
                }
            )

    for steps, moved, at_start, solved in zip(
        table["steps"], table["moved"], table["at_start"], table["solved"], strict=True
    ):
        collected += steps
        while collected > bin_end:
            close()
            share, bin_end = {"moved": [], "solved": []}, bin_end + every
        share["moved"].append(moved)
        if not at_start:
            share["solved"].append(solved)
    close()
    return rows


def of_run(run_dir: Path, every: int) -> dict:
    recipe = load_recipe(run_dir / RECIPE_FILE)
    task = describe_task(recipe.env)
    radius = task.radius  # the task's own; a task that does not say it is told which key to set
    state = RunCheckpoint(run_dir, "train").saved()
    if state is None:
        sys.exit(f"goal_motion: {str(run_dir)!r} holds no checkpoint to read its buffer from")
    progress = state["progress"]
    table = episode_table(collected_order(state[BUFFER]), radius)
    return {
        "run_dir": str(run_dir),
        "task": recipe.env.task,
        "radius": radius,
        "env_steps": progress.get("env_steps"),
        "bins": binned(table, every),
    }


def plot(result: dict, path: Path) -> None:
    fig, ax = plt.subplots(figsize=(7, 4))
    for name, run in result["runs"].items():
        x = [b["env_steps"] for b in run["bins"]]
        (line,) = ax.plot(x, [b["moved"] for b in run["bins"]], label=f"{name}: goal moved")
        ax.plot(
            x,
            [b["solved"] for b in run["bins"]],
            ls="--",
            color=line.get_color(),
            label=f"{name}: solved (not at goal at start)",
        )
    ax.set_xlabel("env steps collected")
    ax.set_ylabel("share of episodes")
    ax.set_ylim(0, 1)
    ax.legend(fontsize=7)
    ax.set_title("How often exploration moves the goal (replay buffer, in collected order)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", help="NAME=RUN_DIR")
    ap.add_argument("--every", type=int, default=10_000, help="env steps per bin")
    ap.add_argument("--out", default="goal_motion.json")
    args = ap.parse_args(argv)
    runs = {}
    for name, run_dir in named_run_dirs(args.runs, "goal_motion").items():
        runs[name] = of_run(run_dir, args.every)
    result = {"command": "python benchmarks/goal_motion.py " + " ".join(argv or sys.argv[1:])}
    result["runs"] = runs
    out = write_json(args.out, result)
    plot(result, out.with_suffix(".png"))
    print(out)


if __name__ == "__main__":
    main()
