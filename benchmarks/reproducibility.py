"""Two `goalmap run` calls with the same recipe and seed, and a third SIGKILLed three times
during policy training and resumed each time with ``--resume``, compared: summary metrics (times
aside), policy weights and distance head, for each number of collector workers.

    python benchmarks/reproducibility.py [--frames 2000] [--workers 1 2]

Each call trains FetchReach's policy from scratch (``policy.source=train``, a checkpoint every
quarter of the run), fits the distance head, plans and evaluates. The killed run loses its whole
process group (collector workers included) each time a new checkpoint appears, at whatever
moment the learner is in. Writes benchmarks/results/reproducibility.json.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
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


def command(out: Path, frames: int, workers: int, seed: int) -> list[str]:
    return [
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
        f"checkpoint.every_frames={frames // 4}",
        "--out",
        str(out),
    ]


def outcome(out: Path, cmd: list[str]) -> dict:
    return {
        "summary": json.loads((out / "summary.json").read_text()),
        "policy": torch.load(out / "policy.pt", weights_only=True)["actor"],
        "head": torch.load(out / "distance_head.pt", weights_only=True)["state_dict"],
        "command": " ".join(cmd[2:-2]),
    }


def run(out: Path, frames: int, workers: int, seed: int) -> dict:
    cmd = command(out, frames, workers, seed)
    subprocess.run(cmd, check=True, capture_output=True, text=True)
    return outcome(out, cmd)


def saved_steps(out: Path) -> int:
    try:
        state = torch.load(out / "checkpoint" / "train_state.pt", weights_only=True)
        return int(state["env_steps"])
    except Exception:  # noqa: BLE001 - not written yet, or being switched in
        return -1


def killed_and_resumed(out: Path, frames: int, workers: int, seed: int, kills: int = 3) -> dict:
    """The same command, SIGKILLed (its process group) once each new checkpoint is saved, then
    resumed with ``--resume``, ``kills`` times; the last resume runs to the end."""
    cmd = command(out, frames, workers, seed)
    saved, killed_at = 0, []
    for i in range(kills + 1):
        proc = subprocess.Popen(
            cmd + (["--resume"] if i else []),
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
            start_new_session=True,
        )
        if i == kills:
            _, err = proc.communicate()
            if proc.returncode:
                raise RuntimeError(f"the last resume failed: {err[-2000:]}")
            break
        while saved_steps(out) <= saved and proc.poll() is None:
            time.sleep(0.05)
        if proc.poll() is not None:
            raise RuntimeError(
                f"the run ended before its kill {i + 1}: {proc.stderr.read()[-2000:]}"
            )
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        saved = saved_steps(out)
        killed_at.append(saved)
    return {**outcome(out, cmd), "resumed_from_env_steps": killed_at}


def same(first: dict, other: dict) -> dict:
    return {
        "identical_summary_metrics": without_times(first["summary"])
        == without_times(other["summary"]),
        "identical_policy_weights": all(
            torch.equal(first["policy"][k], other["policy"][k]) for k in first["policy"]
        ),
        "identical_distance_head": all(
            torch.equal(first["head"][k], other["head"][k]) for k in first["head"]
        ),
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
            killed = killed_and_resumed(Path(tmp) / f"w{workers}_killed", a.frames, workers, a.seed)
            metrics = {
                k: (first["summary"][k], second["summary"][k], killed["summary"][k])
                for k in ("success_rate", "oracle_success_rate", "goal_error_m", "env_steps")
            }
            rows.append(
                {
                    "workers": workers,
                    "command": first["command"],
                    **same(first, second),
                    "killed_and_resumed": {
                        "resumed_from_env_steps": killed["resumed_from_env_steps"],
                        **same(first, killed),
                    },
                    "metrics_first_second_killed": metrics,
                }
            )
            print(rows[-1], flush=True)
    out = write_json(
        "reproducibility.json",
        {"command": "python benchmarks/reproducibility.py " + " ".join(sys.argv[1:]), "runs": rows},
    )
    print(out)
    alike = [
        r["identical_summary_metrics"] and r["killed_and_resumed"]["identical_summary_metrics"]
        for r in rows
    ]
    return 0 if all(alike) else 1


if __name__ == "__main__":
    sys.exit(main())
