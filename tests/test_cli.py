"""Bad input on the command line: one line naming the problem, exit status 2, no traceback."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[1]
RECIPE = str(ROOT / "recipes" / "fetch_reach.yaml")


def _goalmap(*args, cwd):
    return subprocess.run(
        [sys.executable, "-m", "torchrl_goalmap", *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=120,
    )


def _bad(tmp_path, lines):
    path = tmp_path / "bad.jsonl"
    path.write_text("".join(json.dumps(line) + "\n" for line in lines))
    return f"instructions.demonstrations={path}"


@pytest.mark.parametrize(
    "make_args, message",
    [
        (lambda p: [RECIPE, "optim.lr_actr=1"], "unknown recipe key 'optim.lr_actr'"),
        (lambda p: [RECIPE, "env.task=FetchPush-v9"], "unknown task 'FetchPush-v9'"),
        (lambda p: [RECIPE, _bad(p, [{"instruction": "a", "goal": [1, 2]}])], "expected 3"),
        (
            lambda p: [RECIPE, _bad(p, [{"instruction": "a", "goal": ["x", 2, 3]}])],
            "list of 3 numbers",
        ),
        (lambda p: [RECIPE, _bad(p, [])], "no demonstrations"),
        # a video that could not be written is refused before any episode runs
        (lambda p: [RECIPE, "--video", str(p / "nowhere" / "x.mp4")], "does not exist"),
        (lambda p: [RECIPE, "--video", str(p / "x.txt")], "unknown video format '.txt'"),
    ],
)
def test_bad_input_is_one_line_and_status_2(tmp_path, make_args, message, capsys):
    from torchrl_goalmap.cli import main

    assert main(["run", *make_args(tmp_path), "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err
    errors = [line for line in err.splitlines() if line.startswith("goalmap: error:")]
    assert len(errors) == 1 and message in errors[0], err
    assert "Traceback" not in err
    assert not (tmp_path / "run" / "policy.pt").exists()


@pytest.mark.parametrize("command", ["evaluate", "train-distance"])
def test_a_command_that_reads_a_run_says_when_there_is_none(tmp_path, command, capsys):
    from torchrl_goalmap.cli import main

    assert main([command, RECIPE, "--out", str(tmp_path / "nodir")]) == 2
    assert main([command, RECIPE]) == 2
    err = capsys.readouterr().err.splitlines()
    assert "--out '" in err[0] and "is no directory" in err[0] and "no --out given" in err[1]
    assert not (tmp_path / "nodir").exists()


def test_follow_refuses_an_unwritable_video_before_it_runs(tmp_path, capsys):
    from torchrl_goalmap.cli import main

    video = str(tmp_path / "nowhere" / "x.mp4")
    assert main(["follow", RECIPE, "--instruction", "centre", "--video", video]) == 2
    err = capsys.readouterr().err
    assert err.count("goalmap: error:") == 1 and "folder" in err and "does not exist" in err


@pytest.mark.slow
def test_bad_input_from_a_real_process_is_one_line(tmp_path):
    out = _goalmap("run", RECIPE, "optim.lr_actr=1", "--out", str(tmp_path / "run"), cwd=tmp_path)
    assert out.returncode == 2 and "Traceback" not in out.stderr
    assert [line for line in out.stderr.splitlines() if line.strip()] == [
        line for line in out.stderr.splitlines() if line.startswith("goalmap: error:")
    ]


@pytest.mark.slow
def test_corrupt_checkpoint(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    (run / "policy.pt").write_bytes(b"not a checkpoint")
    (run / "distance_head.pt").write_bytes(b"\x00" * 10)
    out = _goalmap("evaluate", RECIPE, "--out", str(run), cwd=tmp_path)
    assert out.returncode == 2 and "corrupt" in out.stderr and "Traceback" not in out.stderr
    assert (run / "policy.pt").read_bytes() == b"not a checkpoint", "bad input must lose nothing"


@pytest.mark.slow
def test_keys_lists_documented_keys(tmp_path):
    out = _goalmap("keys", cwd=tmp_path)
    assert out.returncode == 0 and "env.task" in out.stdout and "seed" in out.stdout


def test_overrides_may_follow_the_options(monkeypatch):
    from torchrl_goalmap import cli

    seen = {}

    def fake_stage(recipe, run_dir, resume=False, task=None):
        seen.update(frames=recipe.collector.total_frames, resume=resume)
        return {}

    monkeypatch.setattr("torchrl_goalmap.workflows.run.stage_train_policy", fake_stage)
    monkeypatch.setattr("torchrl_goalmap.workflows.run.prepare_run_dir", lambda recipe, out: out)
    assert (
        cli.main(
            [
                "train-policy",
                RECIPE,
                "--out",
                "x",
                "--resume",
                "policy.source=train",
                "collector.total_frames=123",
            ]
        )
        == 0
    )
    assert seen == {"frames": 123, "resume": True}


def test_unknown_option_is_still_an_error(capsys):
    from torchrl_goalmap import cli

    with pytest.raises(SystemExit):
        cli.main(["train-policy", RECIPE, "--bogus"])
    assert "unrecognized arguments: --bogus" in capsys.readouterr().err


def test_a_fresh_run_into_an_earlier_runs_directory_is_refused(tmp_path, capsys):
    """A training command from scratch into an --out that holds an earlier run (its metrics
    would be appended to, its goal pairs kept beside the new policy) is one line, exit 2,
    nothing in it touched; --resume continues it."""
    from torchrl_goalmap.cli import main

    out = tmp_path / "run"
    (out / "metrics").mkdir(parents=True)
    (out / "goal_pairs.pt").write_bytes(b"earlier")
    (out / "recipe.yaml").write_text("earlier: recipe\n")
    before = {p.name: p.stat().st_mtime_ns for p in out.rglob("*")}
    args = [RECIPE, "policy.source=train", "collector.total_frames=100", "--out", str(out)]
    assert main(["train-policy", *args]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert "holds an earlier run (goal_pairs.pt, metrics)" in line and "--resume" in line
    assert {p.name: p.stat().st_mtime_ns for p in out.rglob("*")} == before
    assert (out / "recipe.yaml").read_text() == "earlier: recipe\n"


@pytest.mark.parametrize(
    "override",
    [
        "loss.kind=redq",
        "optim.lr_actor=0.01",
        "buffer.her_ratio=0",
        "collector.total_frames=500",
        "evaluation.every_frames=100",
    ],
)
def test_a_training_override_with_the_zoo_policy_is_one_line(tmp_path, capsys, override):
    """policy.source=zoo copies the zoo's policy as it was trained: an override only training
    reads would go unread, so it is refused before the run directory is touched."""
    from torchrl_goalmap.cli import main

    out = tmp_path / "run"
    assert main(["train-policy", RECIPE, "policy.source=zoo", override, "--out", str(out)]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert f"recipe override '{override}' is read only when stage 2 trains" in line
    assert "policy.source=train" in line
    assert not out.exists()
    # what the zoo's policy is evaluated with stays a key one sets
    args = ["train-policy", RECIPE, "policy.source=zoo", "evaluation.episodes=3", "--out", str(out)]
    assert main(args) == 0
