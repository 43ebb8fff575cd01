"""Each experiment script's smoke-sized run (tiny budgets): it runs, writes its JSON with the
ratios and a plot, and a rerun skips what is already there."""

import json
import sys
from pathlib import Path

import pytest
import torch

BENCH = Path(__file__).parents[1]
TINY = [
    "--override",
    "distance.steps=5",
    "baseline.bc_steps=5",
    "optim.updates_per_batch=1",
    "buffer.batch_size=8",
    "policy.num_cells=[8]",
    "evaluation.goal_pairs_episodes=0",
]


@pytest.fixture(autouse=True)
def bench_path(monkeypatch):
    monkeypatch.syspath_prepend(str(BENCH))


def _run(module: str, args: list[str], out: Path) -> dict:
    mod = __import__(module)
    assert mod.main([*args, "--out", str(out)]) == 0
    data = json.loads(out.read_text())
    assert out.with_suffix(".png").exists() and "commit" in data and "machine" in data
    return data


# one seed, 100 env steps, one evaluation episode: the scripts' smoke size
TINY_BUDGET = ["--seeds", "0", "--budget", "100", "--rl-factor", "1"]
TINY_BUDGET += ["--eval-every", "100", "--eval-episodes", "1"]


def test_data_efficiency_smoke(tmp_path):
    out = tmp_path / "de.json"
    args = [
        *TINY_BUDGET,
        "--pairs-episodes",
        "2",
        "--bc-pairs",
        "8,16",
        "--runs-dir",
        str(tmp_path / "runs"),
        *TINY,
    ]
    data = _run("data_efficiency", args, out)
    assert {"FetchReach-v4/ours/0", "FetchReach-v4/rl/0", "FetchReach-v4/bc/0/8"} <= set(
        data["runs"]
    )
    ratios = data["ratios"]["FetchReach-v4"]
    assert {"rl_episodes_to_target", "bc_pairs_to_target", "ours_final_median_success"} <= set(
        ratios
    )
    before = out.stat().st_mtime_ns, len(data["runs"])
    assert len(_run("data_efficiency", args, out)["runs"]) == before[1]  # resumed: nothing rerun


def test_data_efficiency_on_a_users_own_goal_task(tmp_path, monkeypatch):
    """``--tasks`` takes a recipe file of one's own goal task: the results are keyed by its
    task, and episodes are counted in its own episode length (30 steps here, not Fetch's 50)."""
    monkeypatch.syspath_prepend(str(BENCH.parent / "tests"))  # user_goal_env.py
    demos = tmp_path / "demos.jsonl"
    goals = [[0.5, 0.5, 0.1], [-0.5, 0.2, 0.0], [0.1, -0.6, 0.3]]
    demos.write_text("".join(json.dumps({"instruction": f"place {i}", "goal": g}) + "\n"
                             for i, g in enumerate(goals)))  # fmt: skip
    recipe = tmp_path / "point3d.yaml"
    recipe.write_text(
        f"base: {BENCH.parent / 'recipes' / 'base.yaml'}\n"
        "env: {task: UserPoint3d-v0, gym_packages: [user_goal_env]}\n"
        f"instructions: {{demonstrations: {demos}}}\n"
        "collector: {frames_per_batch: 30}\n"
    )
    args = ["--tasks", str(recipe), "--methods", "ours", "rl", *TINY_BUDGET]
    args += ["--pairs-episodes", "2", "--runs-dir", str(tmp_path / "runs"), *TINY]
    data = _run("data_efficiency", args, tmp_path / "de.json")
    ours, rl = data["runs"]["UserPoint3d-v0/ours/0"], data["runs"]["UserPoint3d-v0/rl/0"]
    assert rl["budget"] == 90, "the RL budget is whole episodes of the task"
    for run in (ours, rl):
        assert all(p["episodes"] == p["env_steps"] // 30 for p in run["curve"]), run["curve"]
    assert data["ratios"]["UserPoint3d-v0"]["ours_demonstrations"] == 3
    with pytest.raises(SystemExit) as stop:
        __import__("data_efficiency").main(["--tasks", "NoSuchTask-v0"])
    assert stop.value.code == 2


def test_data_efficiency_ours_from_the_zoo(tmp_path):
    """Ours as the zoo's policy at its recorded env steps, with its recorded goal pairs: one
    point, no RL arm."""
    from torchrl_goalmap.assets import zoo_goal_pairs_path, zoo_index
    from torchrl_goalmap.data.goal_pairs import load_goal_pairs

    out = tmp_path / "de.json"
    args = ["--tasks", "FetchPush-v4", "--seeds", "0", "--eval-episodes", "1"]
    args += ["--pairs-episodes", "2", "--bc-pairs", "8", "--methods", "ours", "bc"]
    data = _run("data_efficiency", [*args, "--ours-from", "zoo", *TINY], out)
    run = data["runs"]["FetchPush-v4/ours_zoo/0"]
    assert run["policy"] == "zoo" and run["method"] == "ours_zoo"
    assert run["goal_pairs"] == len(load_goal_pairs(zoo_goal_pairs_path("FetchPush-v4")))
    assert [p["env_steps"] for p in run["curve"]] == [zoo_index()["FetchPush-v4"]["env_steps"]]
    ratios = data["ratios"]["FetchPush-v4"]
    assert ratios["ours_policy"] == "zoo" and ratios["rl_episodes_to_target"] == "not run"
    assert "FetchPush-v4/bc/0/8" in data["runs"]
    # ours trained here joins the zoo's point in the same file, and the ratios read its curve
    args += ["--budget", "100", "--eval-every", "100", "--runs-dir", str(tmp_path / "runs")]
    data = _run("data_efficiency", [*args, *TINY], out)
    assert {"FetchPush-v4/ours/0", "FetchPush-v4/ours_zoo/0"} <= set(data["runs"])
    ratios = data["ratios"]["FetchPush-v4"]
    assert ratios["ours_policy"] == "trained"
    assert ratios["ours_zoo_median_success"] == run["curve"][-1]["success_rate"]
    with pytest.raises(SystemExit) as exit_:
        __import__("data_efficiency").main(["--ours-from", "zoo", "--out", str(out)])
    assert exit_.value.code == 2


@pytest.mark.slow
def test_data_efficiency_point_stopped_by_sigterm_resumes_to_the_same_env_steps(tmp_path):
    """A training point stopped part-way writes its checkpoint and exits 143; the same command
    rerun continues it from there (not from 0) to the requested env steps, each evaluation
    once."""
    import signal
    import subprocess
    import time

    from torchrl_goalmap.training.checkpointer import RunCheckpoint

    out, runs = tmp_path / "de.json", tmp_path / "runs"
    cmd = [sys.executable, str(BENCH / "data_efficiency.py"), "--tasks", "FetchReach-v4"]
    cmd += ["--methods", "rl", "--seeds", "0", "--budget", "1500", "--rl-factor", "1"]
    cmd += ["--eval-every", "500", "--eval-episodes", "1", "--checkpoint-every", "200"]
    cmd += ["--runs-dir", str(runs), "--out", str(out), *TINY, "logger.backend=none"]
    checkpoints = RunCheckpoint(runs / "FetchReach-v4_rl_0", "train")
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 240
    while checkpoints.latest() is None:
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "no checkpoint in time"
        time.sleep(0.2)
    proc.send_signal(signal.SIGTERM)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 143, stderr
    stopped_at = checkpoints.progress()["env_steps"]
    assert 0 < stopped_at < 1500 and "rerun to continue" in stdout
    assert f"in {str(runs / 'FetchReach-v4_rl_0')!r}" in stdout  # the line names the point
    assert not out.exists() or "FetchReach-v4/rl/0" not in json.loads(out.read_text())["runs"]

    rerun = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert rerun.returncode == 0, rerun.stderr
    assert "no checkpoint" not in rerun.stderr  # it continued from the checkpoint
    run = json.loads(out.read_text())["runs"]["FetchReach-v4/rl/0"]
    assert run["env_steps"] == 1500 and run["budget"] == 1500
    assert [p["env_steps"] for p in run["curve"]] == [500, 1000, 1500]
    assert run["raw_steps_per_s"] > 0 and run["commit"]


def test_adapt_instructions_smoke(tmp_path):
    args = [
        "--seeds",
        "0",
        "--ks",
        "1,8",
        "--rl-frames",
        "100",
        "--rl-pretrain-frames",
        "100",
        "--eval-every",
        "100",
        "--pool",
        "8",
        "--test",
        "2",
        "--bc-pairs",
        "8",
        "--runs-dir",
        str(tmp_path / "runs"),
        *TINY,
    ]
    data = _run("adapt_instructions", args, tmp_path / "ai.json")
    assert {
        "rl_from_A_episodes_to_target",
        "rl_scratch_episodes_to_target",
        "bc_pairs_to_target",
    } <= set(data["ratios"]["FetchReach-v4"])
    # each RL start trains into its own run directory: a stopped point resumes there
    for start in ("A", "rl_from_A", "rl_scratch"):
        assert (
            tmp_path / "runs" / f"adapt_instructions_FetchReach-v4_0_{start}/policy.pt"
        ).exists()


def test_adapt_action_space_smoke(tmp_path):
    args = [
        "--frames",
        "xyz_only",
        *TINY_BUDGET,
        "--bc-pairs",
        "8",
        "--runs-dir",
        str(tmp_path / "runs"),
        *TINY,
    ]
    data = _run("adapt_action_space", args, tmp_path / "aas.json")
    ratios = data["ratios"]["FetchReach-v4/xyz_only"]
    assert ratios["ours_new_demonstrations"] == 0
    assert ratios["rl_seeds"] == 1 and ratios["rl_budget_episodes"] == 2
    assert ratios["reading"].startswith(
        ("at 2 episodes the RL", "the RL baseline reaches", "ours never succeeds by 2 episodes")
    )
    # --replot recomputes the ratios from the runs alone: a file copied from a pinned tree
    (tmp_path / "aas.png").unlink()
    data["ratios"] = {}
    (tmp_path / "aas.json").write_text(json.dumps(data))
    replotted = _run("adapt_action_space", ["--replot"], tmp_path / "aas.json")
    assert replotted["ratios"]["FetchReach-v4/xyz_only"] == ratios


def teardown_module():
    for name in ("data_efficiency", "adapt_instructions", "adapt_action_space", "_experiments"):
        sys.modules.pop(name, None)


def test_instruction_sets_smoke(tmp_path):
    from instruction_sets import VARIANTS

    out = tmp_path / "is.json"
    args = ["--tasks", "FetchReach-v4", "--families", "affine,symbolic", "--ks", "2"]
    args += ["--seeds", "1", "--test", "2", "--variants", ",".join(VARIANTS)]
    data = _run("instruction_sets", [*args, "--override", "distance.steps=5"], out)
    keys = {f"FetchReach-v4/{f}/{v}/2/0" for f in ("affine", "symbolic") for v in VARIANTS}
    assert all(r["regressor"]["within_success_radius"] >= 0 for r in data["runs"].values())
    assert all(0 <= r["regressor"]["success_rate"] <= 1 for r in data["runs"].values())
    assert keys == set(data["runs"])
    for run in data["runs"].values():
        assert 0 <= run["success_rate"] <= 1 and run["goal_error_m"]["median"] >= 0
        assert run["tests"] == 2
    summary = data["summary"]["FetchReach-v4/affine/default/2"]
    assert summary["seeds"] == 1 and summary["ratio_worst"] <= summary["ratio_median"]
    assert summary["regressor_ratio_worst"] <= summary["regressor_ratio_median"]
    mtime = out.stat().st_mtime_ns
    _run("instruction_sets", [*args, "--override", "distance.steps=5"], out)  # all there: skipped
    assert json.loads(out.read_text())["runs"] == data["runs"] and out.stat().st_mtime_ns >= mtime


def test_instruction_sets_regressor_is_followed_in_the_oracle_states(tmp_path):
    """Noise-free symbolic demonstrations: the regressor predicts each test's true goal, so the
    policy handed its goals must do exactly what the oracle does in the same env states."""
    out = tmp_path / "reg.json"
    args = ["--tasks", "FetchPush-v4", "--families", "symbolic", "--ks", "3", "--seeds", "1"]
    args += ["--test", "6", "--noise", "0", "--override", "distance.steps=5"]
    run = _run("instruction_sets", args, out)["runs"]["FetchPush-v4/symbolic/default/3/0"]
    assert run["regressor"]["within_success_radius"] == 1.0
    assert run["regressor"]["success_rate"] == run["oracle_success_rate"]


def test_instruction_sets_leave_one_out(tmp_path):
    """--leave-one-out adds adapt's estimate to a numeric set's run, and a rerun without it
    keeps the run."""
    out = tmp_path / "loo.json"
    args = ["--tasks", "FetchReach-v4", "--families", "affine", "--ks", "3", "--seeds", "1"]
    args += ["--test", "2", "--override", "distance.steps=5"]
    data = _run("instruction_sets", [*args, "--leave-one-out"], out)
    run = data["runs"]["FetchReach-v4/affine/default/3/0"]
    assert run["leave_one_out"]["median"] <= run["leave_one_out"]["max"]
    assert 0 <= run["leave_one_out"]["within_success_radius"] <= 1
    summary = data["summary"]["FetchReach-v4/affine/default/3"]
    assert summary["leave_one_out_error_median_m"] == run["leave_one_out"]["median"]
    assert _run("instruction_sets", args, out)["runs"] == data["runs"]


def test_instruction_sets_curvature_sweep(tmp_path):
    """A smooth map's curvature is stored as its own family on the same draws, summarised and
    plotted against the family's own; a curvature that is not a positive number exits 2."""
    out = tmp_path / "curv.json"
    args = ["--tasks", "FetchReach-v4", "--families", "smooth", "--ks", "8", "--seeds", "1"]
    args += ["--test", "2", "--override", "distance.steps=5"]
    _run("instruction_sets", args, out)
    data = _run("instruction_sets", [*args, "--curvature", "0.5"], out)
    assert set(data["runs"]) == {
        "FetchReach-v4/smooth/default/8/0",
        "FetchReach-v4/smooth/default/8/0/c0.5",
    }
    assert data["runs"]["FetchReach-v4/smooth/default/8/0/c0.5"]["family"] == "smooth-c0.5"
    assert "FetchReach-v4/smooth-c0.5/default/8" in data["summary"]
    assert out.with_name("curv_curvature.png").exists()
    import instruction_sets

    with pytest.raises(SystemExit) as bad:
        instruction_sets.main([*args, "--curvature", "0", "--out", str(out)])
    assert bad.value.code == 2


def test_instruction_set_draws_are_random_but_reproducible():
    from _instruction_sets import SPLITS, CodeMap, EnglishPlaces, SymbolicPlaces

    # the same seed draws the same goals at every curvature; the codes bend with it
    flat, bent = (CodeMap("FetchReach-v4", "smooth", 5, 4, c) for c in (0.1, 1.5))
    a, b = flat.draw(16), bent.draw(16)
    assert torch.equal(a.goals, b.goals) and not torch.allclose(a.codes, b.codes)
    # and towards curvature 0 a smooth map flattens into an affine one: least squares on 8
    # demonstrations places unseen goals to the millimetre there, not at the family's own
    from instruction_sets import regressor

    errors = []
    for c in (0.005, 1.5):
        codes = CodeMap("FetchReach-v4", "smooth", 0, 6, c)
        demos, tests = codes.draw(8), codes.draw(32)
        errors.append(regressor("FetchReach-v4", demos, tests)["goal_error_median_m"])
    assert errors[0] < 0.002 < 0.02 < errors[1], errors

    a, b = SymbolicPlaces("FetchReach-v4", 1, 8, 0.01), SymbolicPlaces("FetchReach-v4", 1, 8, 0.01)
    assert torch.equal(a.places, b.places)
    assert not torch.equal(a.places, SymbolicPlaces("FetchReach-v4", 2, 8, 0.01).places)
    # the English held-out phrasings share no multi-word phrase with the prior's data
    prior = (
        Path(__file__).parents[2] / "torchrl_goalmap/assets/demonstrations/english_prior.jsonl"
    ).read_text()
    for words, *_ in SPLITS.values():
        for levels in words.values():
            for phrases in levels.values():
                for phrase in phrases:
                    if " " in phrase:
                        assert phrase not in prior, phrase
    tests = EnglishPlaces("FetchReach-v4", 3, 8).tests(4)
    assert len(tests) == 32 and len({s for s, _ in tests}) == 32


def test_baseline_speed_smoke(tmp_path):
    """Ours and the RL baseline timed alike (fresh processes, interleaved), BC's steps/s."""
    out = tmp_path / "speed.json"
    args = ["--tasks", "FetchReach-v4", "--frames", "200", "--warmup-frames", "100"]
    args += ["--rounds", "1", "--bc-pairs", "16", "--bc-steps", "5"]
    args += ["optim.updates_per_batch=1", "buffer.batch_size=8", "policy.num_cells=[8]"]
    data = _run("baseline_speed", args, out)
    task = data["tasks"]["FetchReach-v4"]
    assert set(task["steps_per_s"]) == {"ours", "rl"} and all(task["steps_per_s"].values())
    assert task["ratio_rl_to_ours"] > 0 and task["bc"]["pairs"] == 16
    assert task["bc"]["steps_per_s"] > 0


def test_code_map_bound_smoke(tmp_path):
    """On an affine map every regressor that can fit one places the unseen goals."""
    out = tmp_path / "bound.json"
    args = ["--tasks", "FetchReach-v4", "--family", "affine", "--seeds", "1"]
    data = _run("code_map_bound", [*args, "--restarts", "1", "--steps", "20"], out)
    summary = data["summary"]["FetchReach-v4/affine/8"]
    assert summary["seeds"] == 1 and "hidden_layer_known" not in summary
    assert summary["ridge"]["median"] == 1.0
    assert summary["forward_kernel_ridge"]["median"] >= 0.9


def test_own_task_instructions_smoke(tmp_path):
    """Random places of a task beyond Fetch (the zoo's maze), followed by pipeline and oracle."""
    out = tmp_path / "own.json"
    args = ["--k", "2", "--draws", "1", "--tests-per-place", "1", "distance.steps=5"]
    data = _run("own_task_instructions", args, out)
    (draw,) = data["draws"]
    assert data["task"] == "PointMaze_UMaze-v3" and draw["tests"] == 2 and len(draw["places"]) == 2
    places = torch.tensor(draw["places"])
    assert (places[0] - places[1]).norm() >= data["separation"]  # the places stay apart
    assert 0 <= draw["success_rate"] <= 1 and 0 <= draw["oracle_success_rate"] <= 1


@pytest.mark.slow
def test_stage2_screen_smoke(tmp_path):
    """Two variants trained as checkpointed runs, their curves and settings in the results;
    a rerun keeps the done runs as they are."""
    small = "optim.updates_per_batch=1,buffer.batch_size=8,policy.num_cells=[8]"
    small += ",evaluation.train_episodes=1"
    args = ["--task", "FetchReach-v4", "--frames", "200", "--eval-every", "100"]
    args += ["--runs-dir", str(tmp_path / "runs"), "--variants", f"a={small}"]
    args += [f"b={small},loss.n_step=3"]
    data = _run("stage2_screen", args, tmp_path / "s2.json")
    runs = {r["variant"]: r for r in data["tasks"]["FetchReach-v4"]["runs"]}
    assert set(runs) == {"a", "b"} and all(r["done"] for r in runs.values())
    assert [e["env_steps"] for e in runs["a"]["evals"]] == [100, 200]
    # the recipe's own returns, and the variant's override of them
    assert runs["a"]["settings"]["n_step"] == 5 and runs["b"]["settings"]["n_step"] == 3
    assert set(data["tasks"]["FetchReach-v4"]["summary"]) == {"a-s0", "b-s0"}
    assert set(data["tasks"]["FetchReach-v4"]["variants"]) == {"a", "b"}
    # the tree that trained each run, as the run directory recorded it
    assert (
        runs["a"]["commit"] == data["commit"] and runs["a"]["cpu"] == data["machine"]["cpu_model"]
    )
    policy = tmp_path / "runs" / "FetchReach-v4" / "a-s0" / "policy.pt"
    mtime = policy.stat().st_mtime_ns
    _run("stage2_screen", args, tmp_path / "s2.json")
    assert policy.stat().st_mtime_ns == mtime
