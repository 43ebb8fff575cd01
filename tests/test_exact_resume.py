"""A run stopped and resumed ends with the bits of the run never stopped: policy training with
1 and 2 collector workers (the chains themselves: ``resume_chain.py``)."""

import os
import signal

import pytest
from resume_chain import (
    assert_same,
    finish,
    reference,
    result_of,
    saved_steps,
    start,
    wait_past,
)

from torchrl_goalmap.run_files import CHECKPOINT_DIR

pytestmark = pytest.mark.slow


@pytest.mark.parametrize(
    "config", ["policy-1-worker", "policy-2-workers", "policy-sac", "policy-td3"]
)
def test_sigkilled_three_times_and_resumed_is_the_run_never_stopped(
    config, tmp_path, tmp_path_factory
):
    out = tmp_path / "killed"
    # 1: in the middle of the 8th update cycle (checkpoints at 300 and 600 written)
    code, err = finish(start(config, out, resume=False, kill="update:30"))
    assert code == -signal.SIGKILL, err
    assert saved_steps(out) == 600
    # 2: halfway through the resumed run's second checkpoint (1200): 900 stays the whole one
    code, err = finish(start(config, out, resume=True, kill="checkpoint:2"))
    assert code == -signal.SIGKILL, err
    assert "to the bit" in err and "not to the bit" not in err, err
    assert any(".stage-" in p.name for p in (out / CHECKPOINT_DIR).iterdir())  # half written
    # 3: from outside, at whatever moment the learner is in once 1500 is saved
    proc = start(config, out, resume=True)
    wait_past(out, proc, 1200)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    code, err = finish(start(config, out, resume=True))
    assert code == 0, err
    assert_same(result_of(out), reference(config, tmp_path_factory))


@pytest.mark.parametrize("config", ["policy-1-worker", "policy-2-workers"])
def test_sigterm_then_sigint_and_resumed_is_the_run_never_stopped(
    config, tmp_path, tmp_path_factory
):
    out = tmp_path / "stopped"
    saved = 0
    for sig, status in ((signal.SIGTERM, 143), (signal.SIGINT, 130)):
        proc = start(config, out, resume=saved > 0)
        wait_past(out, proc, saved)
        proc.send_signal(sig)  # the learner only, as a scheduler or a Ctrl-C to it would
        code, err = finish(proc)
        assert code == status, err
        saved = saved_steps(out)
    code, err = finish(start(config, out, resume=True))
    assert code == 0, err
    assert_same(result_of(out), reference(config, tmp_path_factory))
