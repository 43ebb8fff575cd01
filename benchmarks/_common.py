"""What every benchmark result carries: the commit and the machine it was measured on."""

from __future__ import annotations

import json
import os
import platform
import subprocess
from pathlib import Path

import torch

from torchrl_goalmap.record import cpu_model

RESULTS = Path(__file__).parent / "results"


def commit(cwd: Path = Path(__file__).parent) -> str:
    """The short commit of ``cwd``'s repository, ``-dirty`` when a tracked file differs from it.
    Files under ``benchmarks/results/`` do not count: a benchmark rewrites them as it runs, and
    they are not the code measured."""
    try:
        sha = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            cwd=cwd,
            check=True,
        ).stdout.strip()
        dirty = subprocess.run(
            [
                "git",
                "status",
                "--porcelain",
                "--untracked-files=no",
                "--",
                ":(top)",
                ":(top,exclude)benchmarks/results",
            ],
            capture_output=True,
            text=True,
            cwd=cwd,
        ).stdout.strip()
        return sha + ("-dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def machine() -> dict:
    return {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_model": cpu_model(),
        "cpus": os.cpu_count(),
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
    }


def write_json(name: str, payload: dict) -> Path:
    RESULTS.mkdir(parents=True, exist_ok=True)
    path = RESULTS / name
    path.write_text(json.dumps({"commit": commit(), "machine": machine(), **payload}, indent=2))
    return path
