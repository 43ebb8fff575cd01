"""Two `goalmap run` calls with the same recipe and seed, compared: summary metrics (times aside),
policy weights and distance head, for each number of collector workers.

    python benchmarks/reproducibility.py [--frames 2000] [--workers 1 2]

Each call trains FetchReach's policy from scratch (``policy.source=train``), fits the distance
head, plans and evaluates. Writes benchmarks/results/reproducibility.json.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import torch
from _common import write_json

ROOT = Path(__file__).parents[1]
TIMES = ("wall_time_s", "wall_s", "train_s", "seconds")


def without_times(value):
    if isinstance(value, dict):
        return {k: without_times(v) for k, v in value.items() if not any(t in k for t in TIMES)}
    if isinstance(value, list):
        return [without_times(v) for v in value]
    return value


def run(out: Path, frames: int, workers: int, seed: int) -> dict:
    cmd = [
        sys.executable,
        "-m",
        "torchrl_goalmap",
        "run",
        str(ROOT / "recipes" / "fetch_reach.yaml"),
        "policy.source=train",
        f"seed={seed}",
        f"collector.total_frames={frames}",
        f"collector.workers={workers}",
        f"collector.frames_per_batch={100 * workers}",
        "--out",
        str(out),
    ]
    subprocess.run(cmd, check=True, capture_output=True, text=True)
    return {
        "summary": json.loads((out / "summary.json").read_text()),
        "policy": torch.load(out / "policy.pt", weights_only=True)["actor"],
        "head": torch.load(out / "distance_head.pt", weights_only=True)["state_dict"],
        "command": " ".join(cmd[2:-2]),
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--frames", type=int, default=2000)
    p.add_argument("--workers", nargs="+", type=int, default=[1, 2])
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for workers in a.workers:
            first, second = (
                run(Path(tmp) / f"w{workers}_{i}", a.frames, workers, a.seed) for i in (0, 1)
            )
            same_summary = without_times(first["summary"]) == without_times(second["summary"])
            same_policy = all(
                torch.equal(first["policy"][k], second["policy"][k]) for k in first["policy"]
            )
            same_head = all(torch.equal(first["head"][k], second["head"][k]) for k in first["head"])
            metrics = {
                k: (first["summary"][k], second["summary"][k])
                for k in ("success_rate", "oracle_success_rate", "goal_error_m", "env_steps")
            }
            rows.append(
                {
                    "workers": workers,
                    "command": first["command"],
                    "identical_summary_metrics": same_summary,
                    "identical_policy_weights": same_policy,
                    "identical_distance_head": same_head,
                    "metrics_first_second": metrics,
                }
            )
            print(rows[-1], flush=True)
    out = write_json(
        "reproducibility.json",
        {"command": "python benchmarks/reproducibility.py " + " ".join(sys.argv[1:]), "runs": rows},
    )
    print(out)
    return 0 if all(r["identical_summary_metrics"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
