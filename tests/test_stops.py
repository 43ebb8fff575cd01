"""Runs that stop: SIGKILL after a checkpoint, SIGTERM and SIGINT, a kill while a checkpoint is
being written. Each resumes to exactly the requested env steps, from a whole checkpoint."""

import contextlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from torchrl.checkpoint import Checkpoint

from torchrl_goalmap import checkpoint
from torchrl_goalmap.run_files import POLICY_FILE
from torchrl_goalmap.training.checkpointer import RunCheckpoint

ROOT = Path(__file__).parents[1]
ARGS = [
    "policy.source=train",
    "checkpoint.every_frames=200",
    "evaluation.every_frames=200",
    "evaluation.train_episodes=1",
    "evaluation.goal_pairs_episodes=0",
    "optim.updates_per_batch=2",
    "buffer.batch_size=16",
    "policy.num_cells=[16]",
    "logger.backend=none",
]


def _start(out: Path, frames: int, *extra, own_group: bool = False) -> subprocess.Popen:
    cmd = [
        sys.executable,
        "-m",
        "torchrl_goalmap",
        "train-policy",
        str(ROOT / "recipes" / "fetch_reach.yaml"),
        *ARGS,
        f"collector.total_frames={frames}",
        "--out",
        str(out),
        *extra,
    ]
    return subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=own_group
    )


def _wait_for_checkpoint(out: Path, proc: subprocess.Popen, timeout: float = 120) -> None:
    deadline = time.monotonic() + timeout
    while RunCheckpoint(out, "train").latest() is None:
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "no checkpoint in time"
        time.sleep(0.2)


def _state(out: Path) -> dict:
    return RunCheckpoint(out, "train").progress()


def _buffered(out: Path) -> int:
    return RunCheckpoint(out, "train").saved()["buffer"]["len"]


@pytest.mark.slow
def test_sigkill_after_a_checkpoint_resumes_to_the_exact_steps(tmp_path):
    out = tmp_path / "run"
    proc = _start(out, 1000)
    _wait_for_checkpoint(out, proc)
    proc.kill()
    proc.wait()
    saved = _state(out)["env_steps"]
    buffered = _buffered(out)
    assert buffered == saved > 0, "every transition before the checkpoint is in its buffer"
    resumed = _start(out, 1000, "--resume")
    _, err = resumed.communicate(timeout=300)
    assert resumed.returncode == 0, err
    assert checkpoint.load(out / POLICY_FILE, checkpoint.POLICY_FORMAT)["info"]["env_steps"] == 1000
    steps = [e["env_steps"] for e in _state(out)["evals"]]
    assert steps == sorted(set(steps)) and steps[-1] >= 800, steps  # continues, no repeats


@pytest.mark.slow
@pytest.mark.parametrize("sig, status", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_sigterm_and_sigint_checkpoint_and_say_how_to_resume(tmp_path, sig, status):
    out = tmp_path / "run"
    proc = _start(out, 20000)
    _wait_for_checkpoint(out, proc)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == status, err
    assert "resume with: goalmap train-policy" in err and "--resume" in err
    state = _state(out)
    assert _buffered(out) == state["env_steps"]


@pytest.mark.slow
@pytest.mark.parametrize(
    "kind, sig, status", [("sync", signal.SIGINT, 130), ("async", signal.SIGTERM, 143)]
)
def test_a_signal_to_the_whole_group_stops_the_learner_not_its_workers(tmp_path, kind, sig, status):
    """Ctrl-C (and ``kill -- -PGID``) signal the collector's worker processes too: they ignore
    it, and the learner stops at the end of a cycle, checkpoints and shuts them down, as when
    it alone is signalled (a worker that died of it left the learner failing on its pipe)."""
    out = tmp_path / "run"
    workers = ["collector.workers=2", "collector.envs_per_worker=2", f"collector.kind={kind}"]
    proc = _start(out, 100_000, *workers, own_group=True)
    _wait_for_checkpoint(out, proc)
    os.killpg(proc.pid, sig)
    try:
        _, err = proc.communicate(timeout=120)
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)  # nothing of the group outlives the test
    assert proc.returncode == status, err
    assert "resume with: goalmap train-policy" in err
    assert _buffered(out) == _state(out)["env_steps"] > 0


def test_a_kill_while_writing_a_checkpoint_leaves_the_previous_one_whole(tmp_path, monkeypatch):
    from torchrl_goalmap.config import load_recipe
    from torchrl_goalmap.data.buffer_io import BufferPart
    from torchrl_goalmap.workflows.train import train_policy

    recipe = load_recipe(None, [*ARGS, "collector.total_frames=200", "evaluation.every_frames=0"])
    train_policy(recipe, tmp_path, progress=False)
    checkpoints = RunCheckpoint(tmp_path, "train")
    before, path = _state(tmp_path)["env_steps"], checkpoints.latest()

    def dies_midway(self):
        raise KeyboardInterrupt  # the process dies here, the buffer's part half written

    monkeypatch.setattr(BufferPart, "state_dict", dies_midway)
    recipe = load_recipe(None, [*ARGS, "collector.total_frames=400", "evaluation.every_frames=0"])
    with pytest.raises(KeyboardInterrupt):
        train_policy(recipe, tmp_path, progress=False, resume=True)
    assert checkpoints.latest() == path
    assert _state(tmp_path)["env_steps"] == before  # the previous checkpoint, whole
    monkeypatch.undo()
    result = train_policy(recipe, tmp_path, progress=False, resume=True)
    assert result.env_steps == 400


def test_what_a_killed_save_left_is_ignored_and_cleared_by_the_next(tmp_path):
    from torchrl_goalmap.config import load_recipe
    from torchrl_goalmap.workflows.train import train_policy

    recipe = load_recipe(None, [*ARGS, "collector.total_frames=200", "evaluation.every_frames=0"])
    train_policy(recipe, tmp_path, progress=False)
    checkpoints = RunCheckpoint(tmp_path, "train")
    whole = checkpoints.latest()
    stage = checkpoints.directory / f".{whole.name[:-3]}999.stage-0"
    stage.mkdir()  # a later save, killed while staged
    (stage / "manifest.json").write_text("{")
    assert checkpoints.latest() == whole
    recipe = load_recipe(None, [*ARGS, "collector.total_frames=400", "evaluation.every_frames=0"])
    train_policy(recipe, tmp_path, progress=False, resume=True)
    assert [p.name for p in checkpoints.directory.iterdir()] == [checkpoints.latest().name]
    assert _state(tmp_path)["env_steps"] == 400


class _Planted:
    """A pickle whose loading would run a command (it must never be loaded)."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


@pytest.mark.parametrize("name", ["updater", "buffer", "rng"])
def test_a_planted_pickle_in_a_checkpoint_is_refused_and_never_runs(tmp_path, name, capsys):
    from torchrl_goalmap.cli import main
    from torchrl_goalmap.config import load_recipe
    from torchrl_goalmap.workflows.train import train_policy

    out = tmp_path / "run"
    recipe = load_recipe(None, [*ARGS, "collector.total_frames=200", "evaluation.every_frames=0"])
    train_policy(recipe, out, progress=False)
    marker = tmp_path / "ran"
    found = RunCheckpoint(out, "train").latest()
    part = found / Checkpoint.manifest(found)["components"][name]["path"] / "state.pt"
    assert part.exists()
    torch.save({"format": "x", "payload": _Planted(marker)}, part)
    code = main(
        [
            "train-policy",
            str(ROOT / "recipes" / "fetch_reach.yaml"),
            *ARGS,
            "collector.total_frames=400",
            "--out",
            str(out),
            "--resume",
        ]
    )
    assert code == 2 and not marker.exists()
    assert "corrupt or not a torch file" in capsys.readouterr().err


def test_a_second_process_refuses_a_run_directory_in_use(tmp_path, capsys):
    from torchrl_goalmap.cli import main
    from torchrl_goalmap.run_files import LOCK_FILE

    out = tmp_path / "run"
    out.mkdir()
    holder = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        (out / LOCK_FILE).write_text(str(holder.pid))
        recipe = str(ROOT / "recipes" / "fetch_reach.yaml")
        assert (
            main(["train-policy", recipe, *ARGS, "collector.total_frames=100", "--out", str(out)])
            == 2
        )
        assert f"in use by process {holder.pid}" in capsys.readouterr().err
        assert not (out / "recipe.yaml").exists(), "the refused run writes nothing"
    finally:
        holder.kill()
        holder.wait()
    # its process gone, the lock is taken over
    assert (
        main(
            [
                "train-policy",
                str(ROOT / "recipes" / "fetch_reach.yaml"),
                *ARGS,
                "collector.total_frames=100",
                "--out",
                str(out),
            ]
        )
        == 0
    )


def test_resume_without_a_checkpoint_says_so_and_an_uncreatable_out_is_one_line(tmp_path, capsys):
    from torchrl_goalmap.cli import main
    from torchrl_goalmap.config import load_recipe
    from torchrl_goalmap.workflows.train import train_policy

    recipe = load_recipe(None, [*ARGS, "collector.total_frames=100", "evaluation.every_frames=0"])
    assert train_policy(recipe, tmp_path / "fresh", progress=False, resume=True).env_steps == 100
    assert "no checkpoint in" in capsys.readouterr().err
    (tmp_path / "file").write_text("not a directory")
    assert (
        main(
            [
                "train-policy",
                str(ROOT / "recipes" / "fetch_reach.yaml"),
                "--out",
                str(tmp_path / "file" / "run"),
            ]
        )
        == 2
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "cannot be created" in err[0]


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory):
    """A whole tiny run directory: policy, goal pairs, distance head, summary."""
    from torchrl_goalmap.cli import main

    out = tmp_path_factory.mktemp("finished") / "run"
    tiny = [
        *ARGS,
        "collector.total_frames=100",
        "evaluation.every_frames=0",
        "evaluation.goal_pairs_episodes=3",
        "evaluation.episodes=2",
        "distance.steps=5",
    ]
    assert main(["run", str(ROOT / "recipes" / "fetch_reach.yaml"), *tiny, "--out", str(out)]) == 0
    return out


@pytest.mark.parametrize("name", [POLICY_FILE, "distance_head.pt", "goal_pairs.pt"])
@pytest.mark.parametrize("command", ["evaluate", "follow", "adapt"])
def test_a_planted_pickle_is_refused_by_evaluate_follow_and_adapt(
    finished_run, tmp_path, name, command, capsys
):
    import shutil

    from torchrl_goalmap.cli import main

    run = tmp_path / "run"
    shutil.copytree(finished_run, run)
    (run / ".lock").unlink(missing_ok=True)
    marker = tmp_path / "ran"
    torch.save({"format": "x", "payload": _Planted(marker)}, run / name)
    recipe = str(ROOT / "recipes" / "fetch_reach.yaml")
    argv = {
        "evaluate": ["evaluate", str(run / "recipe.yaml"), "--out", str(run)],
        "follow": ["follow", recipe, "--instruction", "centre", "--run", str(run)],
        "adapt": [
            "adapt",
            recipe,
            "--demos",
            "fetch_reach_places.jsonl",
            "--policy",
            str(run),
            "--out",
            str(tmp_path / "adapted"),
            "distance.steps=5",
        ],
    }[command]
    code = main(argv)
    err = capsys.readouterr().err
    assert not marker.exists(), "the planted pickle ran"
    if name == "goal_pairs.pt" and command != "adapt":
        return  # evaluate and follow --run read the trained head, not the pairs
    if name == "distance_head.pt" and command == "adapt":
        return  # adapt trains a new head from the pairs
    assert code == 2, err
    assert "corrupt or not a torch file" in err


@pytest.mark.parametrize("command", ["follow", "adapt"])
def test_a_planted_pickle_in_the_zoo_is_refused(tmp_path, monkeypatch, capsys, command):
    from torchrl_goalmap import assets
    from torchrl_goalmap.cli import main
    from torchrl_goalmap.workflows import common

    marker = tmp_path / "ran"
    planted = tmp_path / "zoo_policy.pt"
    torch.save({"format": "x", "payload": _Planted(marker)}, planted)
    monkeypatch.setattr(common, "zoo_path", lambda task: planted)
    monkeypatch.setattr(assets, "zoo_path", lambda task: planted)
    recipe = str(ROOT / "recipes" / "fetch_reach.yaml")
    argv = {
        "follow": ["follow", recipe, "--instruction", "centre", "distance.steps=5"],
        "adapt": [
            "adapt",
            recipe,
            "--demos",
            "fetch_reach_places.jsonl",
            "--out",
            str(tmp_path / "adapted"),
            "distance.steps=5",
        ],
    }[command]
    code = main(argv)
    assert code == 2 and not marker.exists()
    assert "corrupt or not a torch file" in capsys.readouterr().err


def test_resume_with_another_seed_is_one_line_and_keeps_the_run_as_it_was(tmp_path, capsys):
    from torchrl_goalmap.cli import main

    args = ["train-policy", str(ROOT / "recipes" / "fetch_reach.yaml"), *ARGS]
    args += ["collector.total_frames=200", "evaluation.every_frames=0", "--out", str(tmp_path)]
    assert main(args) == 0
    recipe = (tmp_path / "recipe.yaml").read_text()
    capsys.readouterr()
    assert main([*args, "--resume", "seed=7"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "seed" in err and "started with seed 0" in err, err
    assert (tmp_path / "recipe.yaml").read_text() == recipe  # nothing rewritten


def test_a_refused_command_leaves_its_run_directory_as_it_found_it(tmp_path):
    from torchrl_goalmap.config import load_recipe
    from torchrl_goalmap.errors import ConfigError
    from torchrl_goalmap.workflows.run import opened_run_dir

    recipe = load_recipe(None, [])
    fresh = tmp_path / "fresh"
    with pytest.raises(ConfigError), opened_run_dir(recipe, fresh):
        raise ConfigError("refused")
    assert not fresh.exists()  # created by the command, nothing written: gone
    old = tmp_path / "old"
    old.mkdir()
    (old / "recipe.yaml").write_text("seed: 7\n")
    with pytest.raises(ConfigError), opened_run_dir(load_recipe(None, ["seed=3"]), old):
        raise ConfigError("refused")
    assert (old / "recipe.yaml").read_text() == "seed: 7\n"  # the run's own recipe back
    with pytest.raises(ConfigError), opened_run_dir(load_recipe(None, ["seed=3"]), old) as d:
        (d / "policy.pt").write_bytes(b"trained")  # something was written: all of it stays
        raise ConfigError("refused late")
    assert (old / "policy.pt").exists() and "seed: 3" in (old / "recipe.yaml").read_text()


def test_the_zoo_never_replaces_a_trained_policy_and_a_changed_key_is_said(tmp_path, capsys):
    from torchrl_goalmap.cli import main

    out, recipe = tmp_path / "run", str(ROOT / "recipes" / "fetch_reach.yaml")
    assert (
        main(["train-policy", recipe, *ARGS, "collector.total_frames=200", "--out", str(out)]) == 0
    )
    trained = (out / POLICY_FILE).read_bytes()
    capsys.readouterr()
    # the resume a user types without the run's overrides: the recipe's policy.source is zoo
    assert main(["train-policy", recipe, "--out", str(out), "--resume"]) == 2
    err = capsys.readouterr().err
    assert "zoo would replace the policy trained in" in err and err.count("\n") == 1
    assert (out / POLICY_FILE).read_bytes() == trained
    again = [*ARGS, "collector.total_frames=400", "buffer.batch_size=32", "--resume"]
    assert main(["train-policy", recipe, *again, "--out", str(out)]) == 0
    notice = [ln for ln in capsys.readouterr().err.splitlines() if "differ from" in ln]
    assert len(notice) == 1 and "buffer.batch_size (16 -> 32)" in notice[0], notice
    assert "collector.total_frames" not in notice[0]  # going further is what a resume is for
