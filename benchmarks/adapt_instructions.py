"""The paper's Figs. 4-5: adapting to a second instruction set for the same task.

    python benchmarks/adapt_instructions.py --tasks FetchReach-v4 --seeds 0 1 2

Sets A and B are continuous-code sets drawn at random from the seed (``_instruction_sets.py``:
random affine code maps, demonstrations at random places in the goal box): B has new codes for
new places. Ours keeps its policy (the zoo's, and its goal-reaching pairs) and retrains only the
distance head on k of B's demonstrations, k in ``--ks``; the RL baseline trains on B from its
set-A weights and from scratch, against episodes; BC clones N expert pairs on B. Every method is
evaluated on the same ``--test`` unseen B codes, by one function. Ratios under ``"ratios"``: the
BC pairs and the RL episodes (each start) needed to reach 0.95 x ours' median at k = 8.
Resumable: a finished point is kept in the results file, and each RL point checkpoints into
``--runs-dir`` every ``--checkpoint-every`` env steps, so that a point stopped by SIGTERM (exit
143) continues there when the command is rerun. Writes benchmarks/results/adapt_instructions.json
and .png (``--out``: another file, its PNG beside it).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from _experiments import (
    Results,
    bc_by_pairs,
    bc_reading,
    draw_bc,
    experiment_parser,
    legend_below,
    median,
    median_curve,
    pairs_reaching,
    parse_experiment,
    reached,
    recipe_for,
    replot,
    run_rl,
    say_readings,
    stoppable,
    with_seeds,
)
from _instruction_sets import CodeMap

from torchrl_goalmap.assets import zoo_entry, zoo_goal_pairs_path, zoo_path
from torchrl_goalmap.data.goal_pairs import load_goal_pairs
from torchrl_goalmap.envs import goal_box, make_env
from torchrl_goalmap.errors import CheckpointError
from torchrl_goalmap.modules.agent import load_policy
from torchrl_goalmap.modules.pipeline import instruction_pipeline
from torchrl_goalmap.seeding import seed_everything
from torchrl_goalmap.training.distance import build_tuples, train_distance_head
from torchrl_goalmap.workflows.common import calibrated_threshold, recipe_planner
from torchrl_goalmap.workflows.train import evaluate_instruction_policy, record_expert, train_bc

MATCH = 0.95
ROOT = Path(__file__).resolve().parents[1]


def sets_for(task: str, seed: int, pool: int, test: int):
    """Set A's pool and unseen test codes, set B's pool and unseen test codes, from ``seed``."""
    a, b = CodeMap(task, "affine", 1000 + seed), CodeMap(task, "affine", 2000 + seed)
    return a.draw(pool), a.draw(test), b.draw(pool), b.draw(test)


def ours(recipe, demos, test) -> dict:
    """Stage 1 only: a head on ``demos`` over the zoo policy's stored pairs, then the pipeline."""
    task = recipe.env.task
    start = time.perf_counter()
    low, high = goal_box(task)
    tuples = build_tuples(demos, load_goal_pairs(zoo_goal_pairs_path(task)), demos.make_encoder())
    head = train_distance_head(tuples, low, high, recipe.distance, progress=False).head
    threshold = calibrated_threshold(recipe, head, demos)
    adapt_s = time.perf_counter() - start
    env = make_env(task, instructions=test)
    agent, _ = load_policy(zoo_path(task), env, task)
    env.close()
    pipe = instruction_pipeline(
        test.make_encoder(), recipe_planner(recipe, head, threshold), agent.actor
    )
    m = evaluate_instruction_policy(recipe, test, pipe, len(test))
    return {"success_rate": m["success_rate"], "adapt_s": adapt_s}


def main(argv=None) -> int:
    p = experiment_parser(
        __doc__,
        "adapt_instructions",
        own_tasks=False,  # ours keeps the zoo's policy of the task
        eval_every=2000,
        bc_pairs=[2**k for k in range(3, 15)],
        runs_dir=ROOT / "runs",
        checkpoint_help="env steps between an RL point's checkpoints; a rerun resumes the point",
        eval_help="env steps between an RL point's evaluations",
    )
    p.add_argument(
        "--ks", default="1,2,4,8,16,32", help="ours' demonstrations of B (comma-separated)"
    )
    p.add_argument("--rl-frames", type=int, default=24000, help="RL env steps on B (each start)")
    p.add_argument("--rl-pretrain-frames", type=int, default=12000, help="RL env steps on A")
    p.add_argument(
        "--pool", type=int, default=512, help="instructions the RL and BC envs draw from"
    )
    p.add_argument("--test", type=int, default=24, help="unseen B codes every method is tested on")
    a = parse_experiment(p, argv)
    if a.replot:
        return replot(a.out, a.script, finish)
    ks = [int(k) for k in a.ks.split(",") if k]
    res = Results(
        a.out,
        {
            "command": "python benchmarks/adapt_instructions.py " + " ".join(a.argv),
            "match": MATCH,
            "family": "affine",
            "code_dim": 4,
        },
    )
    for task in a.tasks:
        for seed in a.seeds:
            pool_a, test_a, pool_b, test = sets_for(task, seed, a.pool, a.test)
            recipe = recipe_for(task, seed, a.override)
            methods = a.methods
            for k in ks if "ours" in methods else ():
                key = f"{task}/ours/{seed}/{k}"
                if not res.has(key):
                    seed_everything(seed)
                    demos = CodeMap(task, "affine", 2000 + seed)
                    demos.g.manual_seed(3000 + seed)  # the k demonstrations: B's map, other places
                    res.put(
                        key,
                        {
                            "task": task,
                            "method": "ours",
                            "seed": seed,
                            "k": k,
                            **ours(recipe, demos.draw(k), test),
                        },
                    )
                    print(key, res.data["runs"][key], flush=True)
            rl_keys = [  # every RL point's: its evaluations and checkpoints
                f"evaluation.every_frames={a.eval_every}",
                "evaluation.train_episodes=1",
                f"checkpoint.every_frames={a.checkpoint_every}",
            ]
            run_a = a.runs_dir / f"adapt_instructions_{task}_{seed}_A"  # set A's weights
            key = f"{task}/rl_A/{seed}"
            if "rl" in methods and (not res.has(key) or not (run_a / "policy.pt").exists()):
                r = recipe_for(
                    task,
                    seed,
                    [f"collector.total_frames={a.rl_pretrain_frames}", *rl_keys, *a.override],
                )
                res.put(
                    key,
                    {
                        "task": task,
                        "method": "rl_A",
                        "seed": seed,
                        **run_rl(r, pool_a, a.test, run_a, eval_set=test_a),
                    },
                )
                print(key, res.data["runs"][key]["curve"][-1], flush=True)
            starts = (("rl_from_A", str(run_a / "policy.pt")), ("rl_scratch", ""))
            for start, init in starts if "rl" in methods else ():
                key = f"{task}/{start}/{seed}"
                if not res.has(key):
                    r = recipe_for(
                        task,
                        seed,
                        [
                            f"collector.total_frames={a.rl_frames}",
                            *rl_keys,
                            *([f"policy.init_from={init}"] if init else []),
                            *a.override,
                        ],
                    )
                    run_dir = a.runs_dir / f"adapt_instructions_{task}_{seed}_{start}"
                    run = run_rl(r, pool_b, a.test, run_dir, eval_set=test)
                    res.put(key, {"task": task, "method": start, "seed": seed, **run})
                    print(key, run["curve"][-1], flush=True)
            for n in [int(n) for n in a.bc_pairs.split(",") if n] if "bc" in methods else ():
                key = f"{task}/bc/{seed}/{n}"
                if not res.has(key):
                    seed_everything(seed)
                    data = record_expert(recipe, pool_b, n)
                    result = train_bc(recipe, pool_b, data.pairs)
                    # numeric codes are their own embedding: the clone reads the test codes as they are
                    m = evaluate_instruction_policy(recipe, test, result.policy, len(test))
                    res.put(
                        key,
                        {
                            "task": task,
                            "method": "bc",
                            "seed": seed,
                            "pairs": n,
                            "success_rate": m["success_rate"],
                            "expert_success_rate": data.expert_success_rate,
                            "train_s": result.wall_time_s,
                        },
                    )
                    print(key, m["success_rate"], flush=True)
    return finish(res, a.out)


def finish(res: Results, out: Path) -> int:
    """The ratios of every task the results file holds, saved, and the figure."""
    tasks = res.distinct("task")
    res.data["ratios"] = {task: ratios(res, task) for task in tasks}
    res.save()
    plot(res, tasks, out.with_suffix(".png"))
    say_readings(res)
    return 0


def ratios(res: Results, task: str) -> dict:
    by_k: dict[int, list[float]] = {}
    for r in res.runs(task=task, method="ours"):
        by_k.setdefault(r["k"], []).append(r["success_rate"])
    if 8 not in by_k:
        return {}
    target = MATCH * median(by_k[8])
    out = {
        "ours_median_success_by_k": {k: median(v) for k, v in sorted(by_k.items())},
        "ours_worst_seed_by_k": {k: min(v) for k, v in sorted(by_k.items())},
        "target_success": target,
        "ours_demonstrations": 8,
    }
    for start in ("rl_from_A", "rl_scratch"):
        curve = median_curve(res.runs(task=task, method=start))
        out[f"{start}_episodes_to_target"] = reached(curve, target)
        out[f"{start}_final_median_success"] = curve[-1][1] if curve else None
    bc = bc_by_pairs(res.runs(task=task, method="bc"))
    out["bc_pairs_to_target"] = pairs_reaching(bc, target)
    out["bc_median_success_by_pairs"] = {n: median(v) for n, v in sorted(bc.items())}
    out["reading"] = reading(res, task, out, by_k)
    return out


def ours_budget(task: str) -> int | None:
    """The env steps ours' stage 2 trained for (the zoo entry's), or None for a task the zoo
    has no entry of (a user's own)."""
    try:
        return zoo_entry(task)["env_steps"]
    except CheckpointError:
        return None


def reading(res: Results, task: str, out: dict, by_k: dict[int, list[float]]) -> str:
    """ "ours k / BC N / RL at its budget", in one line: the figures the three arms reach on
    set B, and what the RL arm's budget is beside the env steps ours' policy trained for."""
    target = out["target_success"]
    k_first = next((k for k in sorted(by_k) if median(by_k[k]) >= target), None) if target else None
    ours = f"ours {median(by_k[8]):.2f} with k = 8 demonstrations" + (
        f" (95 % of that from k = {k_first})" if k_first is not None else ""
    )
    bc_text = bc_reading(out["bc_median_success_by_pairs"], out["bc_pairs_to_target"])
    rl = {s: median_curve(res.runs(task=task, method=s)) for s in ("rl_from_A", "rl_scratch")}
    ends = {s: c[-1] for s, c in rl.items() if c}
    if not ends:
        return f"{ours} / {bc_text} / RL not run"
    runs = res.runs(task=task, method=next(iter(ends)))
    steps = max(r["env_steps"] for r in runs)
    budget = ours_budget(task)
    of_ours = f", {steps / budget:.2g}× the {budget:,} ours' policy trained for" if budget else ""
    # what "from A" transfers: the A policy's own success on A at its last evaluation
    on_a = median_curve(res.runs(task=task, method="rl_A"))
    of_a = f" (its start {on_a[-1][1]:.2f} on A)" if on_a else ""
    starts = ", ".join(
        f"from A {end[1]:.2f}{of_a}" if s == "rl_from_A" else f"from scratch {end[1]:.2f}"
        for s, end in ends.items()
    )
    return f"{ours} / {bc_text} / RL at {steps:,} env steps on B{of_ours}: {starts}"


def plot(res: Results, tasks, path: Path) -> None:
    fig, axes = plt.subplots(3, len(tasks), figsize=(4.5 * len(tasks), 10), squeeze=False)
    for col, task in enumerate(tasks):
        by_k: dict[int, list[float]] = {}
        ours_runs = res.runs(task=task, method="ours")
        for r in ours_runs:
            by_k.setdefault(r["k"], []).append(r["success_rate"])
        ks = sorted(by_k)
        ax = axes[0][col]
        if ks:
            ours = with_seeds("ours (head only)", ours_runs)
            ax.plot(ks, [median(by_k[k]) for k in ks], "o-", color="C0", label=ours)
            ax.fill_between(
                ks, [min(by_k[k]) for k in ks], [max(by_k[k]) for k in ks], color="C0", alpha=0.2
            )
        ax.set(
            xscale="log",
            title=f"{task}: Fig. 4, ours",
            xlabel="demonstrations of set B (k)",
            ylabel="success on unseen B codes",
            ylim=(-0.02, 1.02),
        )
        legend_below(ax)
        ax = axes[1][col]
        # the two starts often sit on the same few episodes: markers tell them apart
        for start, color, style in (("rl_from_A", "C3", "o-"), ("rl_scratch", "C1", "x--")):
            runs = res.runs(task=task, method=start)
            curve = median_curve(runs)
            if curve:
                x, m, lo, hi = zip(*curve, strict=True)
                label = with_seeds(f"RL baseline, {start[3:].replace('_', ' ')}", runs)
                ax.plot(x, m, style, color=color, ms=4, label=label)
                ax.fill_between(x, lo, hi, color=color, alpha=0.2)
        if 8 in by_k:
            ax.axhline(median(by_k[8]), color="C0", ls="--", label="ours, k = 8 (no new episodes)")
        ax.set(
            title=f"{task}: Fig. 5, RL on set B",
            xlabel="training episodes on B",
            ylabel="success",
            ylim=(-0.02, 1.02),
        )
        legend_below(ax)
        ax = axes[2][col]
        draw_bc(
            ax,
            res.runs(task=task, method="bc"),
            "BC on set B",
            (median(by_k[8]), "ours, k = 8") if 8 in by_k else None,
            title=f"{task}: Fig. 5, BC on set B",
            xlabel="expert pairs (N)",
        )
        legend_below(ax)
    fig.suptitle(res.made_by(), fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


if __name__ == "__main__":
    sys.exit(stoppable(main))
