"""The benchmarks compare like with like: throughput.py's plain-PyTorch DDPG update computes the
losses torchrl_goalmap's update does (its torch.compile route is checked against the eager one
where the benchmark compiles it, in ``update_times``)."""

import json
import sys
from pathlib import Path

import pytest
import torch

from torchrl_goalmap import keys
from torchrl_goalmap.modules.agent import make_agent
from torchrl_goalmap.objectives.ddpg import GoalDDPGLoss

sys.path.insert(0, str(Path(__file__).parents[1]))  # the benchmarks folder
throughput = pytest.importorskip("throughput")


def _plain_like(agent, **kw):
    """A ``PlainDDPG`` holding the agent's weights (targets: the same weights, as the loss's are
    before any update) and its normaliser statistics."""
    obs_dim, goal_dim = agent.normalizer.observation.size, agent.normalizer.goal.size
    plain = throughput.PlainDDPG(obs_dim, goal_dim, 4, cells=32, **kw)
    for src, dst in (
        (agent.actor.module.mlp, plain.actor),
        (agent.critic.module.mlp, plain.critic),
    ):
        dst.load_state_dict({k: v.clone() for k, v in src.state_dict().items()})
    plain.actor_t.load_state_dict(plain.actor.state_dict())
    plain.critic_t.load_state_dict(plain.critic.state_dict())
    n = agent.normalizer
    plain.obs_mean, plain.obs_std = n.observation.mean.clone(), n.observation.std.clone()
    plain.goal_mean, plain.goal_std = n.goal.mean.clone(), n.goal.std.clone()
    return plain


@pytest.mark.parametrize(
    "kw",
    [
        {},
        {
            "fused": True,
            "inplace_relu": True,
            "one_adam": True,
            "inplace_arith": True,
        },
    ],
    ids=["eager", "as_goalmap"],
)
def test_plain_update_computes_goalmaps_losses(reach_env, kw):
    torch.manual_seed(0)
    agent = make_agent(reach_env, (32, 32, 32))
    agent.normalizer.update(torch.randn(100, 10) * 3, torch.randn(100, 3))
    loss = GoalDDPGLoss(agent.actor, agent.critic)
    batch = reach_env.rollout(64, break_when_any_done=False)
    batch["next", keys.REWARD] = -(torch.rand(64, 1) < 0.5).float()
    batch["next", "terminated"] = torch.rand(64, 1) < 0.3  # the TD target's mask matters
    plain = _plain_like(agent, **kw)
    t = throughput.plain_inputs(batch)
    inputs = [x.clone() for x in t]
    loss_c, loss_a = plain.losses(*t)
    assert all(torch.equal(a, b) for a, b in zip(t, inputs, strict=True))  # inputs left alone
    out = loss(batch)
    torch.testing.assert_close(loss_c, out["loss_value"])
    torch.testing.assert_close(loss_a, out["loss_actor"])
    # and one update moves both networks
    before = [p.clone() for p in [*plain.actor.parameters(), *plain.critic.parameters()]]
    plain.update(*t)
    after = [*plain.actor.parameters(), *plain.critic.parameters()]
    assert all(not torch.equal(b, a) for b, a in zip(before, after, strict=True))
    if kw.get("one_adam"):  # the very update torchrl_goalmap's updater makes
        from torchrl_goalmap.training.policy import Updater

        Updater(loss, lr_actor=1e-3, lr_critic=1e-3, tau=0.05).update(batch)
        goalmap = [*agent.actor.module.mlp.parameters(), *agent.critic.module.mlp.parameters()]
        for a, g in zip(after, goalmap, strict=True):
            torch.testing.assert_close(a, g)
    # the target update: a lerp per tensor or one foreach lerp, the same targets
    reference = _plain_like(agent)
    plain.actor_t.load_state_dict(reference.actor_t.state_dict())
    plain.critic_t.load_state_dict(reference.critic_t.state_dict())
    for a, b in ((plain.actor, reference.actor), (plain.critic, reference.critic)):
        a.load_state_dict(b.state_dict())
    with torch.no_grad():
        for p in [
            *reference.actor.parameters(),
            *reference.critic.parameters(),
            *plain.actor.parameters(),
            *plain.critic.parameters(),
        ]:
            p.mul_(1.5)
    before = [p.clone() for p in plain.critic_t.parameters()]
    plain.polyak(), reference.polyak()
    assert not any(
        torch.equal(a, b) for a, b in zip(before, plain.critic_t.parameters(), strict=True)
    )
    for a, b in zip(
        [*plain.actor_t.parameters(), *plain.critic_t.parameters()],
        [*reference.actor_t.parameters(), *reference.critic_t.parameters()],
        strict=True,
    ):
        assert torch.equal(a, b)


def test_policy_learning_tells_grasped_start_runs_apart():
    policy_learning = pytest.importorskip("policy_learning")
    from torchrl_goalmap.config import load_recipe

    recipe = Path(__file__).parents[2] / "recipes" / "fetch_pick_and_place.yaml"
    plain = policy_learning.settings_of(
        load_recipe(recipe, ["optim.precision=float32", "policy.grasped_start=0"])
    )
    grasped = policy_learning.settings_of(
        load_recipe(recipe, ["optim.precision=float32", "policy.grasped_start=0.5"])
    )
    label = policy_learning.variant_of({"settings": grasped})
    assert label.endswith(", 0.5 of episodes start grasped")
    assert policy_learning.variant_of({"settings": plain}) == label.removesuffix(
        ", 0.5 of episodes start grasped"
    )
    # runs recorded before the key existed are runs that started as the task does
    older = {k: v for k, v in plain.items() if k != "grasped_start"}
    assert policy_learning.variant_of({"settings": older}) == policy_learning.variant_of(
        {"settings": plain}
    )


def test_policy_learning_tells_motion_share_runs_apart():
    policy_learning = pytest.importorskip("policy_learning")
    from torchrl_goalmap.config import load_recipe

    recipe = Path(__file__).parents[2] / "recipes" / "fetch_push.yaml"
    plain, moved = (
        policy_learning.settings_of(
            load_recipe(recipe, ["optim.precision=float32", f"buffer.motion_share={share}"])
        )
        for share in (0, 0.5)
    )
    label = policy_learning.variant_of({"settings": moved})
    assert label == policy_learning.variant_of({"settings": plain}) + ", motion share 0.5"
    # runs recorded before the key existed drew uniformly
    older = {k: v for k, v in plain.items() if k != "motion_share"}
    assert policy_learning.variant_of({"settings": older}) == policy_learning.variant_of(
        {"settings": plain}
    )


def test_policy_learning_tells_exploration_and_target_pace_apart():
    policy_learning = pytest.importorskip("policy_learning")
    from torchrl_goalmap.config import load_recipe

    recipe = Path(__file__).parents[2] / "recipes" / "fetch_push.yaml"

    def label(*overrides):
        settings = policy_learning.settings_of(
            load_recipe(recipe, ["optim.precision=float32", *overrides])
        )
        return policy_learning.variant_of({"settings": settings}), settings

    plain, settings = label()
    decayed, _ = label("exploration.decay_frames=150000", "exploration.final_scale=0.25")
    quieter, _ = label("exploration.noise_std=0.1", "exploration.random_eps=0.1")
    faster, _ = label("loss.tau=0.1")
    assert decayed == plain + ", noise to 0.25x over 150000 steps"
    assert quieter == plain + ", noise 0.1, eps 0.1"
    assert faster == plain.replace("3-step returns", "3-step returns, tau 0.1")
    # runs recorded before these were settings explored and moved their targets by default
    new_keys = ("noise_std", "random_eps", "decay_frames", "final_scale", "tau")
    older = {k: v for k, v in settings.items() if k not in new_keys}
    assert policy_learning.variant_of({"settings": older}) == plain


def test_policy_learning_rows_name_the_commits_that_trained_them_in_order():
    policy_learning = pytest.importorskip("policy_learning")
    records = [
        {"env_steps": n, "wall_s": 1.0, "success_rate": 0.0, "cpu": "C", "commit": c}
        for n, c in ((10, "b2"), (20, "b2"), (30, "a1-dirty"), (40, "b2"))
    ]
    row = policy_learning.evals_of(records)
    assert row["trained_by"] == ["b2", "a1-dirty"] and row["cpus"] == ["C"]
    assert set(row["evals"][0]) == {"env_steps", "wall_s", "success_rate"}
    # evaluations recorded before they named a commit: no claim at all
    older = [{k: v for k, v in r.items() if k != "commit"} for r in records]
    assert "trained_by" not in policy_learning.evals_of(older)


def test_policy_learning_plot_draws_a_median_per_variant(tmp_path, monkeypatch):
    policy_learning = pytest.importorskip("policy_learning")

    def run(variant, seed, ys):
        evals = [
            {"env_steps": 500 * (i + 1), "wall_s": 5.0 * (i + 1), "success_rate": y}
            for i, y in enumerate(ys)
        ]
        return {"task": "T", "variant": variant, "seed": seed, "evals": evals, "eval_episodes": 10}

    runs = [run("a", 0, [0.1, 0.5]), run("a", 1, [0.3, 0.9, 1.0]), run("b", 0, [0.0, 0.2])]
    drawn = []
    real = policy_learning.plt.Axes.plot

    def spy(ax, xs, ys, *args, **kwargs):
        drawn.append((list(xs), list(ys), kwargs.get("label")))
        return real(ax, xs, ys, *args, **kwargs)

    monkeypatch.setattr(policy_learning.plt.Axes, "plot", spy)
    out = tmp_path / "pl.png"
    policy_learning.plot({"runs": runs, "summary": {"T": {"target": 0.9}}}, out)
    assert out.stat().st_size > 0
    labelled = [(xs, ys, label) for xs, ys, label in drawn if label]
    # per variant, against env steps and against wall seconds: the median where all seeds are
    assert [label.split(" (")[0] for _, _, label in labelled] == ["a", "a", "b", "b"]
    assert labelled[0][:2] == ([500, 1000], [pytest.approx(0.2), pytest.approx(0.7)])
    assert "median of 2, 10 episodes per point" in labelled[0][2]


def test_update_ratios_are_taken_within_rounds():
    # the machine slows down 2x in the last round: the in-round ratios stay 1.1, the ratio of
    # medians would not
    per_round = {
        "goalmap": [11.0, 11.0, 22.0],
        "plain_torch": [10.0, 10.0, 20.0],
        "plain_torch_fused_adam": [11.0, 22.0, 22.0],
        "plain_torch_fused_adam_inplace_relu": [10.0, 20.0, 20.0],
        "plain_torch_as_goalmap": [12.0, 24.0, 22.0],
    }
    updates = {k: sorted(v)[1] for k, v in per_round.items()} | {"per_round_ms": per_round}
    row = throughput._update_row(updates, 1024, 2)
    assert row["goalmap_over_plain_torch"] == pytest.approx(1.1)
    assert row["goalmap_over_plain_torch_same_adam"] == pytest.approx(1.0)
    assert row["goalmap_over_plain_torch_same_ops"] == pytest.approx(1.1)
    assert row["goalmap_over_plain_torch_as_goalmap"] == pytest.approx(11 / 12)
    # and the fastest rounds' ratio: 11 ms over 12 ms
    assert row["goalmap_over_plain_torch_as_goalmap_fastest_rounds"] == pytest.approx(11 / 12)


def test_commit_is_dirty_for_code_changes_anywhere_but_not_for_results(tmp_path):
    import subprocess

    from _common import commit

    def git(*args):
        subprocess.run(
            ["git", "-c", "user.name=t", "-c", "user.email=t@t", *args],
            cwd=tmp_path,
            check=True,
            capture_output=True,
        )

    (tmp_path / "benchmarks" / "results").mkdir(parents=True)
    (tmp_path / "pkg").mkdir()
    (tmp_path / "pkg" / "code.py").write_text("x = 1\n")
    (tmp_path / "benchmarks" / "results" / "r.json").write_text("{}\n")
    git("init", "-q")
    git("add", ".")
    git("commit", "-qm", "init")
    bench = tmp_path / "benchmarks"
    assert not commit(bench).endswith("-dirty")
    (bench / "results" / "r.json").write_text('{"new": 1}\n')  # a benchmark rewrote its result
    assert not commit(bench).endswith("-dirty")
    (tmp_path / "pkg" / "code.py").write_text("x = 2\n")  # code outside benchmarks/ changed
    assert commit(bench).endswith("-dirty")


def test_time_ms_times_with_the_garbage_collector_off_and_turns_it_back_on():
    import gc

    seen = []
    assert throughput.time_ms(lambda: seen.append(gc.isenabled()), repeats=3, warmup=1) >= 0
    assert seen == [True, False, False, False]  # the warm-up call runs as usual
    assert gc.isenabled()
    with pytest.raises(ZeroDivisionError):
        throughput.time_ms(lambda: 1 / 0, repeats=2, warmup=0)
    assert gc.isenabled()


def test_update_pairs_times_every_variant_and_reports_ratios_to_plain(monkeypatch, tmp_path):
    import _common
    import update_pairs

    monkeypatch.setattr(_common, "RESULTS", tmp_path)
    monkeypatch.setattr(update_pairs, "RESULTS", tmp_path)
    assert update_pairs.main(["--batch-sizes", "8", "--pairs", "6"]) == 0
    result = json.loads((tmp_path / "update_pairs.json").read_text())
    row = result["by_batch_size"]["8"]
    assert set(row["ms"]) == set(update_pairs.VARIANTS) and row["pairs"] == 6
    for name in ("goalmap", "plain_code_on_goalmap_networks"):
        ratios = row[f"{name}_over_plain"]
        assert ratios["min_over_min"] == pytest.approx(
            row["ms"][name]["min"] / row["ms"]["plain_torch_as_goalmap"]["min"]
        )
    assert (tmp_path / "update_pairs.png").exists()


def test_result_files_say_what_made_them(tmp_path):
    """``record.write_result``: the commit (``-dirty`` when the checkout differs), the library
    version and the machine lead the file; a payload read back from an earlier write does not
    keep that write's provenance."""
    import json

    from torchrl_goalmap import record

    path = record.write_result(tmp_path / "r.json", {"commit": "stale", "figure": 1.5})
    data = json.loads(path.read_text())
    assert list(data)[:3] == ["commit", "library", "machine"]
    assert data["commit"] == record.commit() and data["commit"] != "stale"
    assert data["machine"]["cpu_model"] == record.cpu_model() and data["figure"] == 1.5
    assert record.commit(tmp_path) == "unknown"  # outside a checkout
    assert not list(tmp_path.glob("*.tmp"))


def test_results_keep_the_tasks_of_earlier_commands(tmp_path, monkeypatch):
    """A command for one task adds to the file; the ratios and plots then cover every task
    stored (``Results.distinct``), not only the last command's."""
    monkeypatch.syspath_prepend(str(Path(__file__).parents[1]))
    from _experiments import Results

    path = tmp_path / "r.json"
    first = Results(path, {})
    first.put("A/ours/0", {"task": "A", "frame": "base"})
    second = Results(path, {})
    second.put("B/ours/0", {"task": "B", "frame": "xyz_only"})
    second.put("B/ours/1", {"task": "B", "frame": "xyz_only"})
    assert second.distinct("task") == ["A", "B"]
    assert second.distinct("task", "frame") == [("A", "base"), ("B", "xyz_only")]


def test_each_run_says_its_commit_and_cpu_and_a_redraw_keeps_the_files(tmp_path, monkeypatch):
    """A run records the commit and processor that made it (a file gathers several); a redraw
    (``measured=False``) leaves the file's commit and machine those of the invocation that
    measured, and a figure's title names every run's commit and processor."""
    monkeypatch.syspath_prepend(str(Path(__file__).parents[1]))
    from _experiments import Results

    from torchrl_goalmap import record

    path = tmp_path / "r.json"
    Results(path, {}).put("A/ours/0", {"task": "A"})
    run = json.loads(path.read_text())["runs"]["A/ours/0"]
    assert run["cpu"] == record.cpu_model() and run["commit"] == record.commit()
    data = json.loads(path.read_text())
    data["commit"], data["machine"]["cpu_model"] = "abc1234", "Other CPU"
    data["runs"]["B/rl/0"] = {"task": "B", "cpu": "Other CPU", "commit": "abc1234"}
    data["runs"]["C/bc/0"] = {"task": "C"}  # made before runs said their processor
    path.write_text(json.dumps(data))
    redraw = Results(path, {}, measured=False)
    redraw.save()
    kept = json.loads(path.read_text())
    assert kept["commit"] == "abc1234" and kept["machine"]["cpu_model"] == "Other CPU"
    title = redraw.made_by()
    for part in ("abc1234", record.commit(), "Other CPU", record.cpu_model(), "unrecorded"):
        assert part in title


def test_every_result_with_a_figure_is_redrawn_from_its_json(tmp_path):
    figures = pytest.importorskip("figures")
    results = Path(__file__).parents[1] / "results"
    without = {"reproducibility", "zoo_reproduce"}
    for path in results.glob("*.json"):
        assert (figures.drawer(path.stem) is None) == (path.stem in without), path.name
    copy = tmp_path / "resume_cost.json"
    copy.write_text((results / "resume_cost.json").read_text())
    figures.drawer("resume_cost")(copy)
    assert (tmp_path / "resume_cost.png").stat().st_size > 0
    assert figures.drawer("training_speed_task_floor") is figures.DRAW["training_speed"]


def _results_file(path: Path, runs: dict, command: str) -> Path:
    path.write_text(json.dumps({"commit": "aaaaaaa", "command": command, "runs": runs}))
    return path


def test_merge_results_moves_runs_with_their_commands_and_refuses_a_conflict(tmp_path):
    merge_results = pytest.importorskip("merge_results")
    into = _results_file(
        tmp_path / "main.json", {"T/rl/0": {"method": "rl", "seed": 0}}, "python x.py --rl"
    )
    src = _results_file(
        tmp_path / "tree.json",
        {"T/ours/0": {"method": "ours", "seed": 0}, "T/bc/0": {"method": "bc", "seed": 0}},
        "python x.py --ours",
    )
    assert merge_results.main([str(src), "--into", str(into), "--only", "method=ours"]) == 0
    merged = json.loads(into.read_text())
    assert set(merged["runs"]) == {"T/rl/0", "T/ours/0"}  # bc left out by --only
    assert merged["earlier_commands"] == ["python x.py --ours"]
    assert merged["commit"] == "aaaaaaa"  # a merge measures nothing: the target's own commit

    clash = _results_file(
        tmp_path / "clash.json", {"T/ours/0": {"method": "ours", "seed": 1}}, "python x.py"
    )
    before = into.read_bytes()
    assert merge_results.main([str(clash), "--into", str(into)]) == 2
    assert into.read_bytes() == before  # nothing lost, nothing half-written
    assert merge_results.main([str(clash), "--into", str(into), "--replace"]) == 0
    assert json.loads(into.read_text())["runs"]["T/ours/0"]["seed"] == 1
    # merging the same file again changes nothing, byte for byte
    before = into.read_bytes()
    assert merge_results.main([str(clash), "--into", str(into)]) == 0
    assert into.read_bytes() == before
    # the options may come before the files
    assert merge_results.main(["--only", "method=ours", str(clash), "--into", str(into)]) == 0


def test_merge_results_refuses_a_curve_of_another_grid(tmp_path, capsys):
    merge_results = pytest.importorskip("merge_results")

    def ours(seed, *steps):
        curve = [{"env_steps": n, "episodes": n // 50, "success_rate": 0.5} for n in steps]
        return {"task": "T", "method": "ours", "frame": "f", "seed": seed, "curve": curve}

    into = _results_file(tmp_path / "main.json", {"T/ours/0": ours(0, 20_000, 40_000)}, "x")
    small = _results_file(tmp_path / "small.json", {"T/ours/1": ours(1, 1000, 2000)}, "y")
    before = into.read_bytes()
    assert merge_results.main([str(small), "--into", str(into)]) == 2
    assert "'T/ours/1' was evaluated at 2 points to 40 episodes" in capsys.readouterr().err
    assert into.read_bytes() == before
    # the same grid joins; another frame's curve is another figure's
    same = _results_file(tmp_path / "same.json", {"T/ours/1": ours(1, 20_000, 40_000)}, "y")
    other = {**ours(2, 1000), "frame": "g"}
    elsewhere = _results_file(tmp_path / "g.json", {"T/ours/g": other}, "z")
    assert merge_results.main([str(same), str(elsewhere), "--into", str(into)]) == 0
    # every seed of a curve replaced at a new budget, from one source or from one each
    longer = {f"T/ours/{s}": ours(s, 20_000, 40_000, 60_000) for s in (0, 1)}
    both = _results_file(tmp_path / "both.json", longer, "w")
    assert merge_results.main([str(both), "--into", str(into), "--replace"]) == 0
    onwards = {s: {f"T/ours/{s}": ours(s, 20_000, 40_000, 60_000, 80_000)} for s in (0, 1)}
    files = [str(_results_file(tmp_path / f"s{s}.json", runs, "v")) for s, runs in onwards.items()]
    assert merge_results.main([*files[:1], "--into", str(into), "--replace"]) == 2
    assert merge_results.main([*files, "--into", str(into), "--replace"]) == 0


@pytest.mark.parametrize(
    "args",
    [
        ["missing.json", "--into", "main.json"],
        ["bad.json", "--into", "main.json"],
        ["main.json", "--into", "missing.json"],
        ["main.json", "--into", "main.json", "--only", "method"],
    ],
)
def test_merge_results_bad_input_is_one_line(tmp_path, monkeypatch, capsys, args):
    merge_results = pytest.importorskip("merge_results")
    monkeypatch.chdir(tmp_path)
    _results_file(tmp_path / "main.json", {"T/rl/0": {"method": "rl"}}, "python x.py")
    (tmp_path / "bad.json").write_text("{not json")
    before = (tmp_path / "main.json").read_bytes()
    assert merge_results.main(args) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("merge_results: ")
    assert (tmp_path / "main.json").read_bytes() == before


def test_rl_reading_when_ours_never_succeeds():
    from _experiments import rl_reading

    ours, rl = [(4, 0.0, 0.0, 0.0)], [(4, 0.0, 0.0, 0.0)]
    assert "ours never succeeds by 4 episodes" in rl_reading(ours, rl, 0.0, 1, 1)
    risen_and_fallen = [(4, 0.5, 0.5, 0.5), (8, 0.0, 0.0, 0.0)]
    assert "ours ends at 0.00 at 8 episodes" in rl_reading(risen_and_fallen, rl, 0.0, 1, 1)
    assert "RL baseline not run" in rl_reading(ours, [], 0.0, 1, 0)
    assert rl_reading(ours, [(4, 0.5, 0.5, 0.5)], 0.4, 1, 1).startswith(
        "the RL baseline reaches 0.40 at 4 episodes (ours never)"
    )
    assert rl_reading([(9000, 0.9, 0, 1)], [(9000, 0.1, 0, 1)], 0.85, 3, 1, "ours' curve") == (
        "at 9,000 episodes the RL baseline reaches 0.10 (ours' curve 0.90; RL 1 seed, ours 3 seeds)"
    )
    assert rl_reading([(9000, 0.9, 0, 1)], [(9000, 0.1, 0, 1)], 0.85, 3, 3).endswith(
        "(ours 0.90; 3 seeds each)"
    )


def test_policy_learning_knows_the_recipe_on_either_cpu_kind():
    policy_learning = pytest.importorskip("policy_learning")
    push = policy_learning.TASK_RECIPES["FetchPush-v4"]  # optim.precision: auto
    here, elsewhere = policy_learning.recipe_variants(push)
    bf16 = ", bfloat16 updates"
    assert {bf16 in here, bf16 in elsewhere} == {True, False}
    assert here.replace(bf16, "") == elsewhere.replace(bf16, "")
    # a recipe that names its precision has one label, wherever it is read
    reach = policy_learning.TASK_RECIPES["FetchReach-v4"]
    assert len(policy_learning.recipe_variants(reach)) == 1


def test_bc_is_asked_to_match_the_zoo_policy_not_a_curve_stopped_at_rls_budget(tmp_path):
    data_efficiency = pytest.importorskip("data_efficiency")
    from _experiments import Results

    def curve(*points):
        return [{"episodes": e, "success_rate": y} for e, y in points]

    res = Results(tmp_path / "de.json", {}, measured=False)
    res.data["runs"] = {
        "T/ours/0": {"task": "T", "method": "ours", "seed": 0, "demonstrations": 5,
                     "curve": curve((100, 0.1), (200, 0.5))},
        "T/ours_zoo/0": {"task": "T", "method": "ours_zoo", "seed": 0, "demonstrations": 5,
                         "policy": "zoo", "curve": curve((900, 0.9))},
        "T/bc/0/8": {"task": "T", "method": "bc", "seed": 0, "pairs": 8, "success_rate": 0.6},
        "T/bc/0/64": {"task": "T", "method": "bc", "seed": 0, "pairs": 64, "success_rate": 0.9},
    }  # fmt: skip
    r = data_efficiency.ratios(res, "T")
    assert r["target_success"] == pytest.approx(0.95 * 0.5)  # Fig. 2: the curve's own end
    assert r["bc_target_is_ours"] == "zoo" and r["bc_target_success"] == pytest.approx(0.855)
    assert r["bc_pairs_to_target"] == 64  # 8 pairs pass the curve's end, not the zoo's level


@pytest.mark.parametrize("methods", [["ours", "bx"], ["ours,bx"]])
def test_adapt_instructions_names_an_unknown_method(methods, capsys):
    adapt_instructions = pytest.importorskip("adapt_instructions")
    with pytest.raises(SystemExit) as stop:
        adapt_instructions.main(["--methods", *methods])
    assert stop.value.code == 2
    assert "--methods bx: one or more of ours, rl, bc" in capsys.readouterr().err


@pytest.mark.parametrize("methods", [[""], [","]])
def test_adapt_instructions_refuses_no_method(methods, tmp_path, capsys):
    adapt_instructions = pytest.importorskip("adapt_instructions")
    out = tmp_path / "ai.json"
    with pytest.raises(SystemExit) as stop:
        adapt_instructions.main(["--methods", *methods, "--out", str(out)])
    assert stop.value.code == 2 and not out.exists()  # nothing measured, nothing written
    assert "--methods (none): one or more of ours, rl, bc" in capsys.readouterr().err


@pytest.mark.parametrize("script", ["data_efficiency", "adapt_instructions", "adapt_action_space"])
def test_replot_of_a_file_it_cannot_redraw_is_one_line(script, tmp_path, capsys):
    module = pytest.importorskip(script)
    missing, other = tmp_path / "missing.json", tmp_path / "other.json"
    other.write_text(json.dumps({"command": "python benchmarks/elsewhere.py", "runs": {}}))
    for path, says in ((missing, "no such results file"), (other, "made by elsewhere.py")):
        assert module.main(["--replot", "--out", str(path)]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and says in err
    assert not missing.exists()  # no stub left behind
    empty = tmp_path / "empty.json"
    empty.write_text(json.dumps({"command": f"python benchmarks/{script}.py", "runs": {}}))
    assert module.main(["--replot", "--out", str(empty)]) == 2
    assert "holds no runs yet" in capsys.readouterr().err


def test_adapt_instructions_reads_ours_k_bc_n_and_rl_at_its_budget(tmp_path):
    adapt_instructions = pytest.importorskip("adapt_instructions")
    from _experiments import Results

    res = Results(tmp_path / "ai.json", {}, measured=False)
    task = "FetchPush-v4"  # the zoo trained its policy for 700,000 env steps
    res.data["runs"] = {
        **{
            f"{task}/ours/0/{k}": {"task": task, "method": "ours", "seed": 0, "k": k,
                                   "success_rate": y}
            for k, y in ((2, 0.4), (4, 0.95), (8, 0.96))
        },
        f"{task}/bc/0/64": {"task": task, "method": "bc", "seed": 0, "pairs": 64,
                            "success_rate": 0.1},
        f"{task}/rl_scratch/0": {"task": task, "method": "rl_scratch", "seed": 0,
                                 "env_steps": 70000,
                                 "curve": [{"episodes": 1400, "success_rate": 0.05}]},
    }  # fmt: skip
    reading = adapt_instructions.ratios(res, task)["reading"]
    assert reading == (
        "ours 0.96 with k = 8 demonstrations (95 % of that from k = 4) / BC not reached within "
        "64 pairs (0.10 there) / RL at 70,000 env steps on B, 0.1× the 700,000 ours' policy "
        "trained for: from scratch 0.05"
    )
    # from A: the reading says what A's policy reached on A, the start it transfers
    res.data["runs"][f"{task}/rl_A/0"] = {
        "task": task, "method": "rl_A", "seed": 0, "env_steps": 70000,
        "curve": [{"episodes": 1400, "success_rate": 0.0}]}  # fmt: skip
    res.data["runs"][f"{task}/rl_from_A/0"] = {
        "task": task, "method": "rl_from_A", "seed": 0, "env_steps": 70000,
        "curve": [{"episodes": 1400, "success_rate": 0.08}]}  # fmt: skip
    assert adapt_instructions.ratios(res, task)["reading"].endswith(
        "trained for: from A 0.08 (its start 0.00 on A), from scratch 0.05"
    )


def test_merge_results_filters_and_provenance(tmp_path, capsys):
    merge_results = pytest.importorskip("merge_results")
    into = _results_file(tmp_path / "main.json", {}, "python benchmarks/x.py --a")
    runs = {f"T/{m}/0": {"method": m, "seed": 0} for m in ("rl_A", "rl_scratch", "bc")}
    src = _results_file(tmp_path / "tree.json", runs, "python benchmarks/x.py --b")
    data = json.loads(src.read_text())
    data.update(commit="bbbbbbb", machine={"cpu_model": "Some CPU"})
    src.write_text(json.dumps(data))
    before = into.read_bytes()
    # a filter that selects nothing is refused, naming the fields there are
    assert merge_results.main([str(src), "--into", str(into), "--only", "method=nosuch"]) == 2
    assert "its runs' fields: method, seed" in capsys.readouterr().err
    assert into.read_bytes() == before
    # a field given twice takes either value
    only = ["--only", "method=rl_A", "--only", "method=rl_scratch"]
    assert merge_results.main([str(src), "--into", str(into), *only]) == 0
    merged = json.loads(into.read_text())["runs"]
    assert set(merged) == {"T/rl_A/0", "T/rl_scratch/0"}
    # runs that did not record their commit and processor take their file's, not the target's
    assert merged["T/rl_A/0"]["commit"] == "bbbbbbb" and merged["T/rl_A/0"]["cpu"] == "Some CPU"
    # another script's results file is refused
    other = _results_file(tmp_path / "o.json", runs, "python benchmarks/y.py")
    assert merge_results.main([str(other), "--into", str(into)]) == 2
    assert "made by y.py, not x.py" in capsys.readouterr().err


def test_ratios_when_ours_never_succeeds_have_no_level_to_reach(tmp_path):
    adapt_action_space = pytest.importorskip("adapt_action_space")
    from _experiments import NEVER, Results

    res = Results(tmp_path / "aas.json", {}, measured=False)
    flat = [{"episodes": 2, "success_rate": 0.0}]
    res.data["runs"] = {
        "T/f/ours/0": {"task": "T", "frame": "f", "method": "ours", "seed": 0, "curve": flat},
        "T/f/rl/0": {"task": "T", "frame": "f", "method": "rl", "seed": 0, "curve": flat},
        "T/f/bc/0/8": {"task": "T", "frame": "f", "method": "bc", "seed": 0, "pairs": 8,
                       "success_rate": 0.0},
    }  # fmt: skip
    r = adapt_action_space.ratios(res, "T", "f")
    assert r["rl_episodes_to_target"] == r["bc_pairs_to_target"] == NEVER
    assert r["ours_episodes_to_target"] == NEVER and r["rl_over_ours_episodes"] is None
    assert r["reading"].startswith("ours never succeeds by 2 episodes")


def test_a_new_command_keeps_the_one_it_replaces(tmp_path):
    from _experiments import Results

    path = tmp_path / "r.json"
    Results(path, {"command": "python benchmarks/x.py --a"}).save()
    Results(path, {"command": "python benchmarks/x.py --b"}).save()
    Results(path, {"command": "python benchmarks/x.py --b"}).save()  # the same again
    data = json.loads(path.read_text())
    assert data["command"] == "python benchmarks/x.py --b"
    assert data["earlier_commands"] == ["python benchmarks/x.py --a"]


def test_each_shipped_task_has_a_solvable_new_action_space():
    adapt_action_space = pytest.importorskip("adapt_action_space")
    from _experiments import TASK_RECIPES

    from torchrl_goalmap.config import ACTION_FRAMES

    frames = adapt_action_space.TASK_FRAMES
    assert set(frames) == set(TASK_RECIPES) and set(frames.values()) <= set(ACTION_FRAMES)
    # lifting a block needs z and the gripper: no frame that drops a dimension
    assert frames["FetchPickAndPlace-v4"] not in ("xyz_only", "planar")
    assert adapt_action_space.frames_for("FetchSlide-v4", None) == ["planar"]
    assert adapt_action_space.frames_for("FetchSlide-v4", ["mirror_y"]) == ["mirror_y"]
    with pytest.raises(ValueError, match="has no shipped frame; name one or more of identity"):
        adapt_action_space.frames_for("PointMaze_UMaze-v3", None)


def test_action_space_reading_names_every_arm():
    adapt_action_space = pytest.importorskip("adapt_action_space")

    def run(method, curve=(), **more):
        points = [{"episodes": e, "success_rate": v} for e, v in curve]
        return {"task": "T", "frame": "f", "method": method, "seed": 0, "curve": points, **more}

    ours = run("ours", [(400, 0.2), (800, 1.0), (1200, 1.0)])
    res = type("R", (), {})()
    res.runs = lambda **m: [r for r in runs if all(r.get(k) == v for k, v in m.items())]
    runs = [ours]
    assert adapt_action_space.ratios(res, "T", "f")["reading"] == (
        "ours 1.00 at 1,200 episodes, 0 new demonstrations (0.95 first at 800) / BC not run / "
        "RL not run (ours 1 seed, RL 0 seeds, BC 0 seeds)"
    )
    runs += [
        run("rl", [(400, 0.0), (800, 0.1), (1200, 0.1)]),
        {"task": "T", "frame": "f", "method": "bc", "seed": 0, "pairs": 64, "success_rate": 0.5},
    ]
    assert adapt_action_space.ratios(res, "T", "f")["reading"] == (
        "ours 1.00 at 1,200 episodes, 0 new demonstrations (0.95 first at 800) / BC not reached "
        "within 64 pairs (0.50 there) / RL at ours' budget, 1,200 episodes: 0.10 (1 seed each)"
    )
    runs[1] = run("rl", [(400, 0.0), (800, 0.1), (1200, 0.96), (2400, 0.96)])
    assert adapt_action_space.ratios(res, "T", "f")["reading"].split(" / ")[2] == (
        "RL reaches 0.95 at 1,200 episodes (1 seed each)"
    )
    # two RL seeds evaluated at no common point: runs there are, a curve there is not
    runs.append({**run("rl", [(500, 0.0)]), "seed": 1})
    assert adapt_action_space.ratios(res, "T", "f")["reading"].split(" / ")[2] == (
        "RL: its seeds share no evaluation point (ours 1 seed, RL 2 seeds, BC 1 seed)"
    )


def _screen_run(source, variant, seed, successes):
    evals = [
        {"env_steps": 10 * (i + 1), "wall_s": float(i + 1), "success_rate": s}
        for i, s in enumerate(successes)
    ]
    return {"variant": variant, "seed": seed, "source": str(source), "done": True, "evals": evals}


def test_screen_keeps_runs_whose_directory_is_gone_and_takes_a_median_per_variant(
    tmp_path, monkeypatch
):
    """A run lost with its machine stays in the results with the file's commit and processor;
    the run directories there are read; a variant's seeds give one median curve."""
    stage2_screen = pytest.importorskip("stage2_screen")
    task_dir = tmp_path / "runs" / "FetchPush-v4"
    (task_dir / "nstep3-s1").mkdir(parents=True)
    lost = _screen_run(task_dir / "nstep3-s0", "nstep3", 0, [0.0, 0.9, 0.8])
    here = _screen_run(task_dir / "nstep3-s1", "nstep3", 1, [0.2, 0.5, 1.0])
    monkeypatch.setattr(stage2_screen, "read_run", lambda d: {**here, "commit": "new"})
    provenance = {"commit": "old", "cpu": "AMD EPYC"}
    runs = stage2_screen.gathered_runs(task_dir, [lost], provenance)
    assert [(r["seed"], r["commit"]) for r in runs] == [(0, "old"), (1, "new")]
    assert runs[0]["cpu"] == "AMD EPYC" and runs[0]["evals"] == lost["evals"]
    (variant,) = stage2_screen.summarise_variants(runs, 0.9).values()
    assert variant["seeds"] == 2 and variant["env_steps_to_median_0.9"] == 30
    assert list(variant["median_success"].values()) == pytest.approx([0.1, 0.7, 0.9])
    assert variant["at_levels"]["0.7"] == {"env_steps": 20, "median_wall_s": 2.0}
    assert variant["at_levels"]["0.95"] == {"env_steps": None, "median_wall_s": None}
    # the same variant and seed both read here and recorded from a gone directory: refused
    twin = {**lost, "seed": 1, "source": str(tmp_path / "elsewhere" / "nstep3-s1")}
    with pytest.raises(SystemExit, match="nstep3-s1 is both in"):
        stage2_screen.gathered_runs(task_dir, [twin], provenance)


def test_goal_motion_reads_episodes_in_collected_order_and_bins_them():
    goal_motion = pytest.importorskip("goal_motion")
    from torchrl_goalmap import keys

    # four 2-step episodes in a full ring whose oldest sits at the cursor (index 4): episodes
    # c, d, a, b in storage order, collected a, b, c, d; b and d move their goal 0.1, d solves
    moves = {"a": 0.0, "b": 0.1, "c": 0.0, "d": 0.1}
    achieved, goal = [], []
    for name in "cdab":
        achieved += [[0.0, 0, 0], [moves[name], 0, 0]]
        goal += [[0.1 if name == "d" else 1.0, 0, 0]] * 2
    state = {
        "len": 8,
        "capacity": 8,
        "cursor": 4,
        "data": {
            goal_motion.ACHIEVED: torch.tensor(achieved),
            keys.GOAL: torch.tensor(goal),
            goal_motion.DONE: torch.tensor([[False], [True]] * 4),
        },
    }
    table = goal_motion.episode_table(goal_motion.collected_order(state), radius=0.05)
    assert table["moved"] == [False, True, False, True]
    assert table["solved"] == [False, False, False, True]
    bins = goal_motion.binned(table, every=4)
    assert [(b["env_steps"], b["moved"], b["solved"]) for b in bins] == [
        (4, 0.5, 0.0),
        (8, 0.5, 0.5),
    ]


def test_goal_height_splits_success_by_goals_level_and_raised():
    goal_height = pytest.importorskip("goal_height")
    from tensordict import TensorDict

    def episode(goal_z, start_z, success):
        td = TensorDict(
            {
                keys.GOAL: torch.tensor([[0.0, 0.0, goal_z]] * 2),
                keys.ACHIEVED_GOAL: torch.tensor([[0.0, 0.0, start_z]] * 2),
                keys.NEXT: {keys.SUCCESS: torch.tensor([[False], [success]])},
            },
            batch_size=[2],
        )
        return td

    rollouts = [
        episode(0.42, 0.42, True),
        episode(0.44, 0.42, True),  # within the radius: level
        episode(0.60, 0.42, False),
        episode(0.70, 0.42, True),
    ]
    split = goal_height.split_by_height(rollouts, axis=2, radius=0.05)
    assert split["all"] == {"episodes": 4, "success_rate": 0.75}
    assert split["level"] == {"episodes": 2, "success_rate": 1.0}
    assert split["raised"] == {"episodes": 2, "success_rate": 0.5}
    # only level goals: the raised share says it has none rather than a rate of nothing
    assert goal_height.split_by_height(rollouts[:2], 2, 0.05)["raised"] == {
        "episodes": 0,
        "success_rate": None,
    }


def test_run_dir_arguments_refuse_bad_input_in_one_line(tmp_path, capsys):
    goal_height = pytest.importorskip("goal_height")
    goal_motion = pytest.importorskip("goal_motion")
    for module, spec in ((goal_height, f"a={tmp_path}"), (goal_motion, str(tmp_path))):
        with pytest.raises(SystemExit) as stop:
            module.main([spec])
        assert stop.value.code == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and repr(spec) in err and "NAME=RUN_DIR" in err
    assert not list(tmp_path.iterdir()), "nothing written"
