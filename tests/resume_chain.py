"""Helpers of the exact-resume tests: start a goalmap command (through ``stop_driver.py``), stop
it, resume it, and read what must match the run never stopped.

A run stopped and resumed ends with the bits of the run never stopped.

FetchReach with small networks, checkpoints every 300 env steps. Each chain stops one command
several times and resumes it with ``--resume`` until it ends; it must end with the policy
weights, optimiser state, replay buffer, normaliser statistics, evaluations and every metrics
CSV of the same command run once without a stop. SIGKILL takes the whole process group (the
collector workers die with the learner, as in a preempted job), at three moments: in the middle
of an update cycle, halfway through writing a checkpoint, and at whatever moment the learner is
in once a later checkpoint exists. SIGTERM and SIGINT stop at the end of a cycle.
"""

import os
import subprocess
import sys
import time
from pathlib import Path

import torch

from torchrl_goalmap import checkpoint
from torchrl_goalmap.run_files import GOAL_PAIRS_FILE, POLICY_FILE
from torchrl_goalmap.training.checkpointer import RunCheckpoint

ROOT = Path(__file__).parents[1]
DRIVER = Path(__file__).with_name("stop_driver.py")
RUN = [
    "policy.source=train",
    "collector.total_frames=1800",
    "checkpoint.every_frames=300",
    "evaluation.every_frames=500",
    "evaluation.train_episodes=2",
    "evaluation.goal_pairs_episodes=4",
    "evaluation.episodes=4",
    "optim.updates_per_batch=4",
    "buffer.batch_size=32",
    "policy.num_cells=[32]",
    "logger.backend=csv",
    "seed=5",
]
TIMES = ("wall_s", "wall_time_s", "total_time_s", "train_s", "cpu", "commit", "machine")
CONFIGS = {
    "policy-1-worker": ["train-policy", "collector.workers=1"],
    "policy-2-workers": ["train-policy", "collector.workers=2"],
    # a stochastic actor (sampling draws, the temperature) and TD3's actor delay
    "policy-sac": ["train-policy", "collector.workers=1", "loss.kind=sac"],
    "policy-td3": ["train-policy", "collector.workers=1", "loss.kind=td3"],
    "rl-baseline-1-worker": ["baseline", "baseline.kind=rl", "collector.workers=1"],
    "bc-baseline": [
        "baseline",
        "baseline.kind=bc",
        "baseline.bc_pairs=500",
        "baseline.bc_steps=2400",
        "baseline.bc_checkpoint_every=400",
        "baseline.bc_batch_size=64",
    ],
}


def _cmd(config: str, out: Path) -> list[str]:
    command, *overrides = CONFIGS[config]
    recipe = str(ROOT / "recipes" / "fetch_reach.yaml")
    return [sys.executable, str(DRIVER), command, recipe, *RUN, *overrides, "--out", str(out)]


def start(config: str, out: Path, *, resume: bool, kill: str | None = None):
    env = {k: v for k, v in os.environ.items() if k != "GOALMAP_TEST_KILL"}
    env["OMP_NUM_THREADS"] = "1"
    if kill:
        env["GOALMAP_TEST_KILL"] = kill
    cmd = _cmd(config, out) + (["--resume"] if resume else [])
    return subprocess.Popen(
        cmd,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        start_new_session=True,  # its own process group: a kill takes its workers too
    )


def finish(proc, timeout: float = 300) -> tuple[int, str]:
    _, err = proc.communicate(timeout=timeout)
    return proc.returncode, err


def saved_steps(out: Path) -> int:
    try:
        return RunCheckpoint(out, "train").progress()["env_steps"]
    except Exception:  # noqa: BLE001 - not there yet, or being switched in
        return -1


def wait_past(out: Path, proc, steps: int, timeout: float = 300) -> None:
    """Until the run's checkpoint holds more than ``steps`` env steps."""
    deadline = time.monotonic() + timeout
    while saved_steps(out) <= steps:
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "no checkpoint in time"
        time.sleep(0.05)


def flat(value, prefix=""):
    if isinstance(value, torch.Tensor):
        yield prefix, value
    elif isinstance(value, dict):
        for k, v in value.items():
            if not any(t == k for t in TIMES):
                yield from flat(v, f"{prefix}/{k}")
    elif isinstance(value, (list, tuple)):
        for i, v in enumerate(value):
            yield from flat(v, f"{prefix}/{i}")
    else:
        yield prefix, value


def result_of(out: Path) -> dict:
    """What must match: the policy file, the last checkpoint's updater (networks, targets,
    optimiser), normaliser, evaluations and buffer, every metrics file, and the goal pairs the
    evaluation env gives after training (its episodes tell whether its state was restored)."""
    state = RunCheckpoint(out, "train").saved()
    parts = {
        "policy": checkpoint.read(out / POLICY_FILE),
        "updater": state["updater"],
        "normalizer": state["normalizer"],
        "rng": state["rng"],  # torch's, numpy's and Python's, where they stand
        "evals": state["progress"]["evals"],
        "env_steps": state["progress"]["env_steps"],
        "buffer": state["buffer"],
    }
    if (out / GOAL_PAIRS_FILE).exists():  # policy training's; the RL baseline writes none
        parts["goal_pairs"] = checkpoint.read(out / GOAL_PAIRS_FILE)
    metrics = {
        str(p.relative_to(out)): p.read_text() for p in sorted((out / "metrics").rglob("*.csv"))
    }
    return {"tensors": dict(flat(parts)), "metrics": metrics}


def assert_same(a: dict, b: dict) -> None:
    assert a["metrics"] == b["metrics"]
    assert a["tensors"].keys() == b["tensors"].keys()
    differ = [
        k
        for k, v in a["tensors"].items()
        if not (
            torch.equal(v, b["tensors"][k]) if isinstance(v, torch.Tensor) else v == b["tensors"][k]
        )
    ]
    assert not differ, f"{len(differ)} of {len(a['tensors'])} differ, e.g. {differ[:5]}"


REFERENCES: dict = {}


def reference(config: str, tmp_path_factory) -> dict:
    if config not in REFERENCES:
        out = tmp_path_factory.mktemp(config) / "never-stopped"
        code, err = finish(start(config, out, resume=False))
        assert code == 0, err
        REFERENCES[config] = result_of(out)
    return REFERENCES[config]
