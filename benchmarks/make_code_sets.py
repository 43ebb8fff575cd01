"""Writes built-in continuous-code instruction sets, in the paper's spirit.

    python benchmarks/make_code_sets.py [--tasks FetchPush-v4 ...] [--force]

An instruction is a code c = M · u, u the goal's coordinates in [-1, 1] of the task's goal box
(only the axes the goals vary along: x, y on the table; x, y, z in the air) and M a fixed
invertible matrix the model never sees. ``<task>_codes_train.jsonl``: 8 demonstrations spread
over the box; ``<task>_codes_test.jsonl``: 100 unseen codes (goals uniform in the inner 80 % of
the box) and 10 out-of-domain codes (goals far outside the box) with ``"goal": null``.
Existing files are kept unless ``--force`` (FetchReach's set predates this script).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from torchrl_goalmap.envs import TASKS, goal_box

DATA = Path(__file__).resolve().parent.parent / "torchrl_goalmap" / "assets" / "demonstrations"
STEM = {
    "FetchReach-v4": "fetch_reach",
    "FetchPush-v4": "fetch_push",
    "FetchPickAndPlace-v4": "fetch_pick_and_place",
    "FetchSlide-v4": "fetch_slide",
}
MIX = torch.tensor([[2.0, -1.0, 0.5], [0.3, 1.5, -0.7], [-0.4, 0.2, 1.8]])


def code_set(task: str, seed: int = 0):
    low, high = goal_box(task)
    axes = ((high - low) > 1e-3).nonzero().squeeze(-1)
    mix = MIX[: len(axes), : len(axes)]
    assert torch.linalg.matrix_rank(mix) == len(axes)
    g = torch.Generator().manual_seed(seed)

    def goals_of(u):
        goal = ((low + high) / 2).expand(len(u), -1).clone()
        goal[:, axes] = (low + high)[axes] / 2 + u * (high - low)[axes] / 2
        return goal

    def row(u, goal):
        code = (u @ mix.T).tolist()
        return {
            "instruction": [round(x, 2) for x in code],
            "goal": None if goal is None else [round(x, 4) for x in goal.tolist()],
        }

    grid = torch.tensor(
        [[sx, sy, sz] for sx in (-0.6, 0.6) for sy in (-0.6, 0.6) for sz in (-0.6, 0.6)]
    )
    if len(axes) == 2:  # corners and edge midpoints of the table's square
        grid = torch.tensor(
            [
                [-0.6, -0.6],
                [-0.6, 0.6],
                [0.6, -0.6],
                [0.6, 0.6],
                [0.0, -0.6],
                [0.0, 0.6],
                [-0.6, 0.0],
                [0.6, 0.0],
            ]
        )
    train = [row(u, goal) for u, goal in zip(grid, goals_of(grid), strict=True)]
    u_test = (torch.rand(100, len(axes), generator=g) * 2 - 1) * 0.8
    test = [row(u, goal) for u, goal in zip(u_test, goals_of(u_test), strict=True)]
    u_far = 4 + 4 * torch.rand(10, len(axes), generator=g)
    test += [row(u, None) for u in u_far]
    return train, test


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--tasks", nargs="+", default=[t for t in TASKS if t != "FetchReach-v4"])
    parser.add_argument("--force", action="store_true")
    args = parser.parse_args(argv)
    for task in args.tasks:
        train, test = code_set(task)
        for name, rows in (
            (f"{STEM[task]}_codes_train.jsonl", train),
            (f"{STEM[task]}_codes_test.jsonl", test),
        ):
            path = DATA / name
            if path.exists() and not args.force:
                print(f"{name}: exists, kept")
                continue
            path.write_text("".join(json.dumps(r) + "\n" for r in rows))
            print(f"{name}: {len(rows)} lines")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
