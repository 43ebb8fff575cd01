"""`goalmap adapt`: only the distance head is retrained; refusals are counted, not followed."""

import json
from pathlib import Path

import pytest

from torchrl_goalmap.cli import main

PLACES = {"far left high": [1.4418, 0.8491, 0.6147], "near right low": [1.2418, 0.6491, 0.4547]}


def _write(path, lines):
    path.write_text("".join(json.dumps(line) + "\n" for line in lines))
    return str(path)


def test_adapt_retrains_the_head_and_counts_refusals(tmp_path):
    train = _write(
        tmp_path / "train.jsonl", [{"instruction": k, "goal": v} for k, v in PLACES.items()]
    )
    evaluation = _write(
        tmp_path / "eval.jsonl",
        [
            *({"instruction": k, "goal": v} for k, v in PLACES.items()),
            {"instruction": "bake a cake", "goal": None},
            {"instruction": "", "goal": None},
        ],
    )
    out = tmp_path / "adapt"
    recipe = str(Path(__file__).parents[1] / "recipes" / "fetch_reach.yaml")
    assert (
        main(
            [
                "adapt",
                recipe,
                "distance.steps=300",
                "--demos",
                train,
                "--eval",
                evaluation,
                "--out",
                str(out),
            ]
        )
        == 0
    )
    s = json.loads((out / "summary.json").read_text())
    for key in (
        "success_rate",
        "oracle_success_rate",
        "goal_error_m",
        "rejected",
        "adapt_wall_time_s",
        "per_instruction",
    ):
        assert key in s
    assert s["rejected"]["out_of_domain"] == 2 and s["rejected"]["out_of_domain_total"] == 2
    assert s["rejected"]["valid_total"] == 2
    rows = {r["instruction"]: r for r in s["per_instruction"]}
    assert rows["bake a cake"]["understood"] is False
    assert {"chosen_goal", "predicted_distance", "understood", "success"} <= set(
        rows["far left high"]
    )
    assert not (out / "policy.pt").exists(), "the policy is reused, not retrained"


@pytest.mark.slow
def test_follow_one_instruction(tmp_path, capsys):
    recipe = str(Path(__file__).parents[1] / "recipes" / "fetch_reach.yaml")
    video = tmp_path / "out.mp4"
    assert (
        main(
            [
                "follow",
                recipe,
                "distance.steps=300",
                "--instruction",
                "far left high",
                "--video",
                str(video),
            ]
        )
        == 0
    )
    out = capsys.readouterr().out
    assert "instruction 'far left high': goal (" in out and "understood" in out
    assert video.stat().st_size > 1000


def test_follow_unknown_instruction_names_the_known_ones(capsys):
    recipe = str(Path(__file__).parents[1] / "recipes" / "fetch_reach.yaml")
    assert main(["follow", recipe, "--instruction", "bake a cake"]) == 2
    assert "unknown instruction 'bake a cake'; known: 'centre'" in capsys.readouterr().err


def test_adapt_refuses_a_policy_trained_in_another_action_frame(tmp_path, capsys):
    recipe = str(Path(__file__).parents[1] / "recipes" / "fetch_reach.yaml")
    train = _write(
        tmp_path / "train.jsonl", [{"instruction": k, "goal": v} for k, v in PLACES.items()]
    )
    assert (
        main(
            [
                "adapt",
                recipe,
                "env.action_frame=mirror_y",
                "--demos",
                train,
                "--out",
                str(tmp_path / "adapt"),
            ]
        )
        == 2
    )
    assert "acts in action frame 'identity'" in capsys.readouterr().err
