"""The end-to-end baselines stopped and resumed end with the bits of the runs never stopped:
the RL baseline (``goalmap baseline … baseline.kind=rl``) killed three times, and stopped by
SIGTERM then SIGINT; behaviour cloning killed three times and stopped by SIGTERM."""

import json
import os
import signal
import time
from pathlib import Path

import pytest
from resume_chain import assert_same, finish, flat, start
from test_exact_resume import (
    test_sigkilled_three_times_and_resumed_is_the_run_never_stopped as sigkill_chain,
)
from test_exact_resume import (
    test_sigterm_then_sigint_and_resumed_is_the_run_never_stopped as signal_chain,
)

from torchrl_goalmap.run_files import SUMMARY_FILE
from torchrl_goalmap.training.checkpointer import RunCheckpoint

pytestmark = pytest.mark.slow


def test_the_rl_baseline_killed_three_times_and_resumed_is_the_run_never_stopped(
    tmp_path, tmp_path_factory
):
    sigkill_chain("rl-baseline-1-worker", tmp_path, tmp_path_factory)


def test_the_rl_baseline_stopped_by_sigterm_then_sigint_and_resumed_is_the_run_never_stopped(
    tmp_path, tmp_path_factory
):
    signal_chain("rl-baseline-1-worker", tmp_path, tmp_path_factory)


def bc_step(out: Path) -> int:
    try:
        return RunCheckpoint(out, "bc").progress()["step"]
    except Exception:  # noqa: BLE001 - not there yet
        return -1


def bc_result(out: Path) -> dict:
    summary = json.loads((out / SUMMARY_FILE).read_text())
    state = RunCheckpoint(out, "bc").saved()
    kept = ("actor", "normalizer", "optim", "sampler", "rng")
    parts = {"summary": summary, "loss": state["progress"]["loss"], **{k: state[k] for k in kept}}
    return {"tensors": dict(flat(parts)), "metrics": {}}


def test_behaviour_cloning_killed_three_times_and_resumed_is_the_run_never_stopped(tmp_path):
    ref = tmp_path / "never-stopped"
    code, err = finish(start("bc-baseline", ref, resume=False))
    assert code == 0, err
    out = tmp_path / "killed"
    code, err = finish(start("bc-baseline", out, resume=False, kill="update:700"))
    assert code == -signal.SIGKILL and bc_step(out) == 400, err
    code, err = finish(start("bc-baseline", out, resume=True, kill="checkpoint:2"))
    assert code == -signal.SIGKILL and bc_step(out) == 800, err  # 1200 died being written
    proc = start("bc-baseline", out, resume=True)
    deadline = time.monotonic() + 300
    while bc_step(out) <= 1200:
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
        time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    proc = start("bc-baseline", out, resume=True)
    while bc_step(out) <= 1600 and proc.poll() is None:
        time.sleep(0.02)
    proc.send_signal(signal.SIGTERM)  # the fourth stop: at the end of a step, state saved
    code, err = finish(proc)
    assert code in (0, 143), err
    if code == 143:
        code, err = finish(start("bc-baseline", out, resume=True))
    assert code == 0, err
    assert_same(bc_result(out), bc_result(ref))
