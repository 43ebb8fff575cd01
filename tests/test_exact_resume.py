"""A run stopped and resumed ends with the bits of the run never stopped.

FetchReach with small networks, checkpoints every 300 env steps. Each chain stops one command
several times and resumes it with ``--resume`` until it ends; it must end with the policy
weights, optimiser state, replay buffer, normaliser statistics, evaluations and every metrics
CSV of the same command run once without a stop. SIGKILL takes the whole process group (the
collector workers die with the learner, as in a preempted job), at three moments: in the middle
of an update cycle, halfway through writing a checkpoint, and at whatever moment the learner is
in once a later checkpoint exists. SIGTERM and SIGINT stop at the end of a cycle.
"""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from torchrl_goalmap import checkpoint
from torchrl_goalmap.run_files import (
    BC_STATE_FILE,
    BUFFER_FILE,
    CHECKPOINT_DIR,
    GOAL_PAIRS_FILE,
    POLICY_FILE,
    SUMMARY_FILE,
    TRAIN_STATE_FILE,
)

pytestmark = pytest.mark.slow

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


def _start(config: str, out: Path, *, resume: bool, kill: str | None = None):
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


def _finish(proc, timeout: float = 300) -> tuple[int, str]:
    _, err = proc.communicate(timeout=timeout)
    return proc.returncode, err


def _saved_steps(out: Path) -> int:
    path = out / CHECKPOINT_DIR / TRAIN_STATE_FILE
    try:
        return checkpoint.read(path)["env_steps"]
    except Exception:  # noqa: BLE001 - not there yet, or being switched in
        return -1


def _wait_past(out: Path, proc, steps: int, timeout: float = 300) -> None:
    """Until the run's checkpoint holds more than ``steps`` env steps."""
    deadline = time.monotonic() + timeout
    while _saved_steps(out) <= steps:
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "no checkpoint in time"
        time.sleep(0.05)


def _flat(value, prefix=""):
    if isinstance(value, torch.Tensor):
        yield prefix, value
    elif isinstance(value, dict):
        for k, v in value.items():
            if not any(t == k for t in TIMES):
                yield from _flat(v, f"{prefix}/{k}")
    elif isinstance(value, (list, tuple)):
        for i, v in enumerate(value):
            yield from _flat(v, f"{prefix}/{i}")
    else:
        yield prefix, value


def _result(out: Path) -> dict:
    """What must match: the policy file, the last checkpoint's updater (networks, targets,
    optimiser), normaliser, evaluations and buffer, every metrics file, and the goal pairs the
    evaluation env gives after training (its episodes tell whether its state was restored)."""
    state = checkpoint.read(out / CHECKPOINT_DIR / TRAIN_STATE_FILE)
    parts = {
        "policy": checkpoint.read(out / POLICY_FILE),
        "updater": state["updater"],
        "normalizer": state["normalizer"],
        "evals": state["evals"],
        "env_steps": state["env_steps"],
        "buffer": checkpoint.read(out / CHECKPOINT_DIR / BUFFER_FILE),
    }
    if (out / GOAL_PAIRS_FILE).exists():  # policy training's; the RL baseline writes none
        parts["goal_pairs"] = checkpoint.read(out / GOAL_PAIRS_FILE)
    metrics = {
        str(p.relative_to(out)): p.read_text() for p in sorted((out / "metrics").rglob("*.csv"))
    }
    return {"tensors": dict(_flat(parts)), "metrics": metrics}


def _assert_same(a: dict, b: dict) -> None:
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


_REFERENCE: dict = {}


def _reference(config: str, tmp_path_factory) -> dict:
    if config not in _REFERENCE:
        out = tmp_path_factory.mktemp(config) / "never-stopped"
        code, err = _finish(_start(config, out, resume=False))
        assert code == 0, err
        _REFERENCE[config] = _result(out)
    return _REFERENCE[config]


@pytest.mark.parametrize("config", [c for c in CONFIGS if c != "bc-baseline"])
def test_sigkilled_three_times_and_resumed_is_the_run_never_stopped(
    config, tmp_path, tmp_path_factory
):
    out = tmp_path / "killed"
    # 1: in the middle of the 8th update cycle (checkpoints at 300 and 600 written)
    code, err = _finish(_start(config, out, resume=False, kill="update:30"))
    assert code == -signal.SIGKILL, err
    assert _saved_steps(out) == 600
    # 2: halfway through the resumed run's second checkpoint (1200): 900 stays the whole one
    code, err = _finish(_start(config, out, resume=True, kill="checkpoint:2"))
    assert code == -signal.SIGKILL, err
    assert "to the bit" in err and "not to the bit" not in err, err
    assert any(p.name.startswith(f"{CHECKPOINT_DIR}.new") for p in out.iterdir())
    # 3: from outside, at whatever moment the learner is in once 1500 is saved
    proc = _start(config, out, resume=True)
    _wait_past(out, proc, 1200)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    code, err = _finish(_start(config, out, resume=True))
    assert code == 0, err
    _assert_same(_result(out), _reference(config, tmp_path_factory))


@pytest.mark.parametrize("config", ["policy-1-worker", "policy-2-workers"])
def test_sigterm_then_sigint_and_resumed_is_the_run_never_stopped(
    config, tmp_path, tmp_path_factory
):
    out = tmp_path / "stopped"
    saved = 0
    for sig, status in ((signal.SIGTERM, 143), (signal.SIGINT, 130)):
        proc = _start(config, out, resume=saved > 0)
        _wait_past(out, proc, saved)
        proc.send_signal(sig)  # the learner only, as a scheduler or a Ctrl-C to it would
        code, err = _finish(proc)
        assert code == status, err
        saved = _saved_steps(out)
    code, err = _finish(_start(config, out, resume=True))
    assert code == 0, err
    _assert_same(_result(out), _reference(config, tmp_path_factory))


def _bc_step(out: Path) -> int:
    try:
        return checkpoint.read(out / CHECKPOINT_DIR / BC_STATE_FILE)["step"]
    except Exception:  # noqa: BLE001 - not there yet
        return -1


def _bc_result(out: Path) -> dict:
    summary = json.loads((out / SUMMARY_FILE).read_text())
    state = checkpoint.read(out / CHECKPOINT_DIR / BC_STATE_FILE)
    parts = {"summary": summary, **{k: state[k] for k in ("actor", "normalizer", "optim", "loss")}}
    return {"tensors": dict(_flat(parts)), "metrics": {}}


def test_behaviour_cloning_killed_three_times_and_resumed_is_the_run_never_stopped(tmp_path):
    ref = tmp_path / "never-stopped"
    code, err = _finish(_start("bc-baseline", ref, resume=False))
    assert code == 0, err
    out = tmp_path / "killed"
    code, err = _finish(_start("bc-baseline", out, resume=False, kill="update:700"))
    assert code == -signal.SIGKILL and _bc_step(out) == 400, err
    code, err = _finish(_start("bc-baseline", out, resume=True, kill="checkpoint:2"))
    assert code == -signal.SIGKILL and _bc_step(out) == 800, err  # 1200 died being written
    proc = _start("bc-baseline", out, resume=True)
    deadline = time.monotonic() + 300
    while _bc_step(out) <= 1200:
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
        time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    proc = _start("bc-baseline", out, resume=True)
    while _bc_step(out) <= 1600 and proc.poll() is None:
        time.sleep(0.02)
    proc.send_signal(signal.SIGTERM)  # the fourth stop: at the end of a step, state saved
    code, err = _finish(proc)
    assert code in (0, 143), err
    if code == 143:
        code, err = _finish(_start("bc-baseline", out, resume=True))
    assert code == 0, err
    _assert_same(_bc_result(out), _bc_result(ref))
