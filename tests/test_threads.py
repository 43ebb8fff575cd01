"""The learner's torch threads: an equal share of the usable cores among the live runs."""

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from torchrl_goalmap import threads as threads_mod
from torchrl_goalmap.threads import RunRegistry, ThreadShare


def _share(tmp_path, monkeypatch, cores=4, **kw):
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    monkeypatch.setattr(threads_mod, "usable_cores", lambda: cores)
    return ThreadShare(registry=RunRegistry(tmp_path), **kw)


def test_a_run_alone_takes_every_core_and_shares_them_when_another_starts(
    tmp_path, monkeypatch, capsys
):
    before = torch.get_num_threads()
    try:
        with _share(tmp_path, monkeypatch) as share:
            assert share.threads == 4 and torch.get_num_threads() == 4
            assert not capsys.readouterr().err  # silent until training starts
            assert share.refresh() == 4
            assert "learner on 4 torch thread(s) (4 usable cores, alone)" in capsys.readouterr().err
            with RunRegistry(tmp_path):  # a second run registers (its own locked file)
                assert share.refresh() == 2
                assert "1 other goalmap run" in capsys.readouterr().err
                with RunRegistry(tmp_path / "elsewhere"):  # another user's runs do not count
                    assert share.refresh() == 2
            assert share.refresh() == 4  # it ended: the cores come back
        assert not list(tmp_path.glob("[0-9]*"))  # the run's own entry is gone
    finally:
        torch.set_num_threads(before)


def test_an_entry_whose_process_ended_is_removed_and_not_counted(tmp_path, monkeypatch):
    (tmp_path / "999999").write_text("")  # no lock on it: its process is gone
    before = torch.get_num_threads()
    try:
        with _share(tmp_path, monkeypatch, cores=2) as share:
            assert share.threads == 2
        assert not (tmp_path / "999999").exists()
    finally:
        torch.set_num_threads(before)


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads /proc")
def test_a_paused_run_is_not_counted_until_it_goes_on(tmp_path, monkeypatch):
    code = (
        "import sys, time; from pathlib import Path; "
        "from torchrl_goalmap.threads import RunRegistry; "
        "r = RunRegistry(Path(sys.argv[1])).__enter__(); print('in', flush=True); time.sleep(60)"
    )
    other = subprocess.Popen([sys.executable, "-c", code, str(tmp_path)], stdout=subprocess.PIPE)
    before = torch.get_num_threads()
    try:
        assert other.stdout.readline().strip() == b"in"
        with _share(tmp_path, monkeypatch, cores=2) as share:
            assert share.refresh() == 1
            other.send_signal(signal.SIGSTOP)
            assert _eventually(lambda: share.refresh() == 2), "a paused run holds no core"
            other.send_signal(signal.SIGCONT)
            assert _eventually(lambda: share.refresh() == 1)
    finally:
        other.kill()
        other.wait()
        torch.set_num_threads(before)


def _eventually(check, seconds=5.0):
    end = time.monotonic() + seconds
    while not check():
        if time.monotonic() > end:
            return False
        time.sleep(0.05)
    return True


def test_async_workers_keep_their_cores(tmp_path, monkeypatch):
    before = torch.get_num_threads()
    try:
        with _share(tmp_path, monkeypatch, cores=4, busy_cores=2) as share:
            assert share.threads == 2
        with _share(tmp_path, monkeypatch, cores=2, busy_cores=2) as share:
            assert share.threads == 1  # never fewer than one
    finally:
        torch.set_num_threads(before)


def test_the_recipe_key_and_the_environment_override_the_share(tmp_path, monkeypatch, capsys):
    before = torch.get_num_threads()
    try:
        with _share(tmp_path, monkeypatch, fixed=3) as share:
            share.refresh()
            with RunRegistry(tmp_path):
                assert share.refresh() == 3
        assert "(collector.learner_threads)" in capsys.readouterr().err
        monkeypatch.setenv("OMP_NUM_THREADS", "1")
        torch.set_num_threads(1)
        with ThreadShare(registry=RunRegistry(tmp_path)) as share:
            share.refresh()
            assert share.threads == 1 and share.source == "OMP_NUM_THREADS"
            assert not list(tmp_path.glob("[0-9]*"))  # it does not register at all
        assert "(OMP_NUM_THREADS=1)" in capsys.readouterr().err
    finally:
        torch.set_num_threads(before)
