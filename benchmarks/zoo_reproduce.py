"""Reruns zoo entries from their one command and compares the success with the recorded one.

    python benchmarks/zoo_reproduce.py --tasks FetchReach-v4 [--runs-dir runs/zoo_reproduce]

Each entry's training is the command the zoo index records for it (``train_command``: its
task recipe, ``policy.source=train``, and the overrides that made it where the recipe has
moved on since), with ``--out`` set to ``--runs-dir``; resumable with ``--resume``: a long run
stopped here picks up where its last checkpoint left it. The trained policy is then evaluated
as the entry was recorded (its evaluation seed and episode count) and written beside the
recorded figure, with env steps, training seconds, machine and library version. Writes
benchmarks/results/zoo_reproduce.json (entries of other tasks already there are kept).
"""

from __future__ import annotations

import argparse
import json
import shlex
import subprocess
import sys
from importlib.metadata import version
from pathlib import Path

from _common import RESULTS, commit, machine, write_result

from torchrl_goalmap.assets import zoo_index
from torchrl_goalmap.run_files import CHECKPOINT_DIR, POLICY_FILE, STAGES_FILE
from torchrl_goalmap.workflows.zoo import evaluate_policy_file

ROOT = Path(__file__).parents[1]


def train_command(entry: dict, out: Path) -> list[str]:
    """The entry's recorded ``goalmap train-policy …`` command, writing to ``out``."""
    words = shlex.split(entry["train_command"])
    if "--out" in words:
        at = words.index("--out")
        del words[at : at + 2]
    return [*words, "--out", str(out)]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--tasks", nargs="+", default=["FetchReach-v4"])
    p.add_argument("--runs-dir", type=Path, default=ROOT / "runs" / "zoo_reproduce")
    a = p.parse_args(argv)
    path = RESULTS / "zoo_reproduce.json"
    results = json.loads(path.read_text()) if path.exists() else {"entries": {}}
    index = zoo_index()
    for task in a.tasks:
        out = a.runs_dir / task
        cmd = train_command(index[task], out)
        resume = ["--resume"] if (out / CHECKPOINT_DIR).exists() else []
        subprocess.run(
            [sys.executable, "-m", "torchrl_goalmap", *cmd[1:], *resume], check=True, cwd=ROOT
        )
        entry = index[task]
        metrics = evaluate_policy_file(
            out / POLICY_FILE, task, entry["recorded_episodes"], entry["eval_seed"]
        )
        stages = json.loads((out / STAGES_FILE).read_text()) if (out / STAGES_FILE).exists() else {}
        results["entries"][task] = {
            "command": " ".join(cmd),
            "recorded_success_rate": entry["recorded_success_rate"],
            "reproduced_success_rate": metrics["success_rate"],
            "episodes": metrics["episodes"],
            "eval_seed": entry["eval_seed"],
            "env_steps": stages.get("train_policy", {}).get("env_steps"),
            "train_wall_s": stages.get("train_policy", {}).get("wall_time_s"),
            "library_version": version("torchrl-goalmap"),
            "commit": commit(),
            "machine": machine(),
        }
        print(task, results["entries"][task]["reproduced_success_rate"], flush=True)
    results["command"] = "python benchmarks/zoo_reproduce.py " + " ".join(sys.argv[1:])
    write_result(path, results)
    print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
