"""A command describes its task once (describing makes an env) and hands the description down
to every part below it."""

import pytest

from torchrl_goalmap.envs import task as task_module

ROOT = __import__("pathlib").Path(__file__).parents[1]
REACH = str(ROOT / "recipes" / "fetch_reach.yaml")
DEMOS = str(
    ROOT / "torchrl_goalmap" / "assets" / "demonstrations" / "fetch_reach_codes_train.jsonl"
)


@pytest.fixture
def describes(monkeypatch):
    calls = []
    describe = task_module._describe

    def counted(cfg, factory):
        calls.append(cfg.task)
        return describe(cfg, factory)

    monkeypatch.setattr(task_module, "_describe", counted)
    return calls


@pytest.mark.parametrize(
    "command",
    [
        ["follow", REACH, "--instruction", "centre", "distance.steps=50"],
        ["adapt", REACH, "--demos", DEMOS, "distance.steps=50", "--out", "{out}"],
        ["run", REACH, "--out", "{out}", "distance.steps=50", "evaluation.episodes=2"],
        ["baseline", REACH, "--out", "{out}", "baseline.kind=bc", "baseline.bc_pairs=100",
         "baseline.bc_steps=10", "evaluation.episodes=2"],
    ],
    ids=["follow", "adapt", "run", "baseline-bc"],
)  # fmt: skip
def test_a_command_describes_its_task_once(command, describes, tmp_path):
    from torchrl_goalmap.cli import main

    assert main([a.replace("{out}", str(tmp_path / "out")) for a in command]) == 0
    assert describes == ["FetchReach-v4"]
