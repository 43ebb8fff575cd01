"""`goalmap adapt`: only the distance head is retrained; refusals are counted, not followed."""

import importlib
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
        "commit",
        "machine",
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
    # the same row names as evaluate's
    assert {
        "chosen_goal",
        "predicted_distance",
        "understood",
        "success_rate",
        "target_goal",
    } <= set(rows["far left high"])
    assert not (out / "policy.pt").exists(), "the policy is reused, not retrained"
    assert s["instructions_section"]["demonstrations"] == train, "the set the head learned"
    # follow plans with the adapted head as adapt did
    from torchrl_goalmap.config import load_recipe
    from torchrl_goalmap.workflows.follow import follow

    adapted = load_recipe(recipe, ["distance.steps=300", f"instructions.demonstrations={train}"])
    alone = follow(adapted, "far left high", distance_from=str(out))
    assert alone["chosen_goal"] == pytest.approx(rows["far left high"]["chosen_goal"], abs=1e-6)


@pytest.mark.slow
def test_adapt_refuses_an_encodable_instruction_by_the_planners_threshold(tmp_path):
    """A code far outside the demonstrated ones is encoded and planned, but its planned distance
    is above the calibrated threshold: refused. With ``planner.refusal=false`` the same line is
    followed, so the threshold, not the vocabulary, refused it."""
    demos = Path(__file__).parents[1] / "torchrl_goalmap" / "assets" / "demonstrations"
    test_lines = (demos / "fetch_reach_codes_test.jsonl").read_text().splitlines()[:2]
    far = [40.0, -40.0, 40.0]
    evaluation = tmp_path / "eval.jsonl"
    evaluation.write_text("\n".join([*test_lines, json.dumps({"instruction": far, "goal": None})]))
    recipe = str(Path(__file__).parents[1] / "recipes" / "fetch_reach.yaml")
    rows = {}
    for refusal in ("true", "false"):
        out = tmp_path / refusal
        args = ["adapt", recipe, "distance.steps=300", f"planner.refusal={refusal}"]
        args += ["--demos", str(demos / "fetch_reach_codes_train.jsonl")]
        args += ["--eval", str(evaluation), "--out", str(out), "--no-leave-one-out"]
        assert main(args) == 0
        s = json.loads((out / "summary.json").read_text())
        (row,) = [r for r in s["per_instruction"] if r["instruction"] == far]
        rows[refusal] = (row, s)
    row, s = rows["true"]
    assert "chosen_goal" in row, "encoded and planned, not refused for its vocabulary"
    assert row["understood"] is False and row["predicted_distance"] > s["refusal_threshold"]
    assert s["rejected"]["out_of_domain"] == 1 and s["rejected"]["valid"] == 0
    assert rows["false"][0]["understood"] is True


@pytest.mark.slow
def test_follow_one_instruction(tmp_path, capsys, monkeypatch):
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
    # --json: the same result as one object a script can read, alone on stdout even where a
    # library prints a notice
    follow_module = importlib.import_module("torchrl_goalmap.workflows.follow")

    real = follow_module.follow

    def noisy(*args, **kwargs):
        print("[INFO] a library's notice")
        return real(*args, **kwargs)

    monkeypatch.setattr(follow_module, "follow", noisy)
    args = ["follow", recipe, "distance.steps=300", "--instruction", "far left high", "--json"]
    assert main(args) == 0
    printed = capsys.readouterr()
    assert "a library's notice" in printed.err
    result = json.loads(printed.out)
    assert result["instruction"] == "far left high" and len(result["chosen_goal"]) == 3
    assert result["target_goal"] is not None and isinstance(result["success"], bool)
    goal = ", ".join(f"{x:.3f}" for x in result["chosen_goal"])
    assert f"goal ({goal})" in out  # the plan the sentence reported


def test_follow_unknown_instruction_names_the_known_ones(capsys):
    recipe = str(Path(__file__).parents[1] / "recipes" / "fetch_reach.yaml")
    assert main(["follow", recipe, "--instruction", "bake a cake"]) == 2
    assert "unknown instruction 'bake a cake'; known: 'centre'" in capsys.readouterr().err
    assert main(["follow", recipe, "--instruction", "far left hgh"]) == 2
    assert "(did you mean 'far left high'?)" in capsys.readouterr().err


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


def test_adapt_says_an_instructions_override_goes_unread(tmp_path, capsys):
    recipe = str(Path(__file__).parents[1] / "recipes" / "fetch_reach.yaml")
    train = _write(
        tmp_path / "train.jsonl", [{"instruction": k, "goal": v} for k, v in PLACES.items()]
    )
    out = tmp_path / "adapt"
    argv = ["adapt", recipe, "instructions.demonstrations=/nonexistent", "--demos", train]
    assert main([*argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "'instructions.demonstrations=/nonexistent' is not read" in err, err
    assert "--demos" in err and not out.exists()


def _coded(path, goals, codes):
    return _write(path, [{"instruction": c, "goal": g} for c, g in zip(codes, goals, strict=True)])


@pytest.mark.slow
def test_leave_one_out_is_small_on_an_affine_set_and_large_on_a_contradictory_one(tmp_path, capsys):
    import torch

    from torchrl_goalmap.envs import goal_box

    low, high = goal_box("FetchReach-v4")
    g = torch.Generator().manual_seed(7)
    # demonstrations spread over the box: an octahedron's corners pulled in, and the centre
    unit = torch.eye(3)
    spread = torch.cat([unit, -unit, torch.zeros(1, 3)]) * 0.3 + 0.5
    goals = low + (high - low) * spread
    a = torch.randn(4, 3, generator=g)
    affine = (goals - low) / (high - low) @ a.T + 0.1
    shuffled = affine[torch.randperm(len(goals), generator=g)]  # the same codes, goals shuffled
    recipe = str(Path(__file__).parents[1] / "recipes" / "fetch_reach.yaml")
    results = {}
    for name, codes in (("affine", affine), ("contradictory", shuffled)):
        demos = _coded(tmp_path / f"{name}.jsonl", goals.tolist(), codes.tolist())
        out = tmp_path / name
        assert (
            main(["adapt", recipe, "distance.steps=200", "--demos", demos, "--out", str(out)]) == 0
        )
        results[name] = json.loads((out / "summary.json").read_text())["leave_one_out"]
    printed = capsys.readouterr().out
    assert "leave-one-out" in printed
    affine_error = results["affine"]["goal_error_m"]["median"]
    contradictory_error = results["contradictory"]["goal_error_m"]["median"]
    assert len(results["affine"]["goal_error_m"]["per_demonstration"]) == 7
    assert affine_error < 0.08, results["affine"]
    assert contradictory_error > 2 * affine_error, (affine_error, contradictory_error)
    assert "expect unseen instructions to miss" in printed


def test_leave_one_out_says_why_not_for_symbolic_sets():
    from torchrl_goalmap.config import load_recipe
    from torchrl_goalmap.workflows.adapt import leave_one_out
    from torchrl_goalmap.workflows.train import load_instructions

    recipe = load_recipe(Path(__file__).parents[1] / "recipes" / "fetch_reach.yaml")
    out = leave_one_out(recipe, load_instructions(recipe), None)
    assert out == {"goal_error_m": None, "why_not": "symbolic codes"}


def test_a_head_from_another_set_names_the_overrides_that_read_its_instructions(tmp_path, capsys):
    """--distance-from a directory whose head learned other instructions than the recipe reads:
    one line naming the overrides, exit 2, before any fit or episode; the recipe that reads the
    head's instructions (the same file by another path too) passes the check."""
    from torchrl_goalmap.assets import DEMOS_DIR
    from torchrl_goalmap.config import load_recipe
    from torchrl_goalmap.workflows.common import check_head_instructions

    recipe = str(Path(__file__).parents[1] / "recipes" / "fetch_reach.yaml")
    head_dir = tmp_path / "adapted"
    head_dir.mkdir()
    section = {"demonstrations": "fetch_reach_codes_train.jsonl", "encoder": "auto"}
    (head_dir / "summary.json").write_text(json.dumps({"instructions_section": section}))
    args = ["follow", recipe, "--distance-from", str(head_dir), "--instruction", "centre"]
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert "add instructions.demonstrations=fetch_reach_codes_train.jsonl" in err
    full_path = str(DEMOS_DIR / "fetch_reach_codes_train.jsonl")
    check_head_instructions(
        head_dir, load_recipe(recipe, [f"instructions.demonstrations={full_path}"])
    )
    # a run directory's recipe that reads the task's bundled places ('') reads the same set
    # as the bundled file named; another file is one line
    from torchrl_goalmap.errors import ConfigError

    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / "recipe.yaml").write_text("instructions:\n  demonstrations: ''\n  encoder: auto\n")
    places = load_recipe(recipe, ["instructions.demonstrations=fetch_reach_places.jsonl"])
    check_head_instructions(run_dir, places)
    codes = load_recipe(recipe, ["instructions.demonstrations=fetch_reach_codes_train.jsonl"])
    with pytest.raises(ConfigError, match="add instructions.demonstrations=fetch_reach_places"):
        check_head_instructions(run_dir, codes)
