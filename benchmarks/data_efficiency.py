"""The paper's Figs. 2-3: instruction-following success against the data each method needs.

    python benchmarks/data_efficiency.py --tasks FetchReach-v4 --seeds 0 1 2 --budget 4000

Fig. 2: success of the whole pipeline (not the oracle) against training episodes, for ours
(stage 2 trained for ``--budget`` env steps; at each evaluation a distance head on the recipe's
demonstrations and the CEM planner) and for the RL baseline (DDPG on observation and instruction,
no goals, no HER) trained for ``--rl-factor`` times the budget. Fig. 3: the BC baseline against
the N expert state-action pairs it clones, with ours' level as a reference line: the better of
the zoo's policy and the curve trained here (a curve that stops at the RL arm's budget is
Fig. 2's, not a lower bar for BC).

Every method is evaluated by one function on the same instructions and episode count; networks,
exploration, collectors and updates are the recipe's for both RL methods. Ratios (written under
``"ratios"``): the episodes the RL baseline needs to reach 0.95 x ours' final median success,
over ours' episodes to reach it, or where it never does, its median success at its budget beside
ours'; the smallest N at which BC's median reaches 0.95 x ours' level (``bc_target_success``).
Where ours never succeeds there is no level to reach, and the ratios say so.

Resumable at two grains: a rerun skips every run already in the results file, and a point that
trains (ours, the RL baseline) checkpoints under ``--runs-dir`` every ``--checkpoint-every`` env
steps, so a point stopped part-way (SIGTERM, SIGINT: exit 128 + the signal) continues from there
when the same command is rerun. Writes benchmarks/results/data_efficiency.json and .png.

    python benchmarks/data_efficiency.py --tasks FetchPush-v4 --methods rl --seeds 0 1 2 \
        --ours-from zoo --rl-frames 380000 --eval-every 20000 --eval-episodes 24
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from _common import speed_at_start
from _experiments import (
    Results,
    bc_by_pairs,
    draw_bc,
    experiment_parser,
    legend_below,
    median,
    median_curve,
    pairs_reaching,
    parse_experiment,
    point_dir,
    ratio,
    reached,
    recipe_for,
    replot,
    rl_point,
    rl_reading,
    run_bc,
    run_ours,
    run_ours_zoo,
    say_readings,
    stoppable,
    with_seeds,
)

from torchrl_goalmap.workflows.train import load_instructions

MATCH = 0.95  # "matches ours": a median success at least this fraction of ours' final median


def main(argv=None) -> int:
    p = experiment_parser(
        __doc__,
        "data_efficiency",
        eval_every=500,
        bc_pairs=[2**k for k in range(3, 15)],
        runs_dir=Path("runs/data_efficiency"),
    )
    p.add_argument("--budget", type=int, default=4000, help="ours: env steps of stage 2 training")
    p.add_argument("--rl-factor", type=float, default=3.0, help="RL budget = this x --budget")
    p.add_argument(
        "--rl-frames",
        type=int,
        help="RL budget in env steps (instead of --rl-factor x --budget): ours' own budget, the "
        "env steps ours' stage 2 took to reach its level; what --ours-from zoo needs for an RL arm",
    )
    p.add_argument(
        "--eval-episodes", type=int, default=24, help="episodes per evaluation, every arm alike"
    )
    p.add_argument(
        "--pairs-episodes",
        type=int,
        default=100,
        help="ours: goal-reaching episodes for the head at each evaluation",
    )
    p.add_argument(
        "--ours-from",
        choices=("train", "zoo"),
        default="train",
        help="ours' stage 2: trained here for --budget env steps, or the zoo's policy at the env "
        "steps its index records, with its recorded goal pairs (tasks whose training is beyond "
        "the machine; the RL arm then needs --rl-frames, since a multiple of the zoo's budget is "
        "not ours' env steps to its level)",
    )
    a = parse_experiment(p, argv)
    if a.replot:
        return replot(a.out, a.script, finish)
    if a.ours_from == "zoo" and "rl" in a.methods and a.rl_frames is None:
        p.error("--ours-from zoo and the RL arm need --rl-frames: ours' budget is the zoo's")
    return stoppable(lambda: run(a))


def run(a: argparse.Namespace) -> int:
    bc_pairs = [int(n) for n in a.bc_pairs.split(",") if n]
    res = Results(
        a.out,
        {
            "command": "python benchmarks/data_efficiency.py " + " ".join(a.argv),
            "budget": a.budget,
            "rl_factor": a.rl_factor,
            "match": MATCH,
            # the machine's own speed where this invocation started (a resumed point spans
            # starts, perhaps machines: each run records its own too)
            "raw_steps_per_s": speed_at_start(),
        },
    )
    # A task's runs keep the command and budget they were made with when another task is added.
    for task in a.tasks:
        res.data.setdefault("by_task", {})[task] = {
            k: res.data[k] for k in ("command", "budget", "rl_factor")
        }
    common = [f"evaluation.every_frames={a.eval_every}", *a.override]
    trains = [f"checkpoint.every_frames={a.checkpoint_every}"]
    speed = {"raw_steps_per_s": res.data["raw_steps_per_s"]}
    for task in a.tasks:
        for seed in a.seeds:
            # the zoo's point and ours trained here are runs of their own: a task may hold both
            method = "ours_zoo" if a.ours_from == "zoo" else "ours"
            key = f"{task}/{method}/{seed}"
            if "ours" in a.methods and not res.has(key):
                if a.ours_from == "zoo":
                    recipe = recipe_for(task, seed, common)
                    run = run_ours_zoo(recipe, load_instructions(recipe), a.eval_episodes)
                else:
                    recipe = recipe_for(
                        task,
                        seed,
                        [
                            f"collector.total_frames={a.budget}",
                            f"evaluation.train_episodes={a.eval_episodes}",
                            *trains,
                            *common,
                        ],
                    )
                    run = run_ours(
                        recipe,
                        load_instructions(recipe),
                        a.pairs_episodes,
                        a.eval_episodes,
                        point_dir(a.runs_dir, key),
                    )
                res.put(key, {"task": task, "method": method, "seed": seed, **run, **speed})
                print(key, res.data["runs"][key]["curve"][-1], flush=True)
            key = f"{task}/rl/{seed}"
            if "rl" in a.methods and not res.has(key):
                run = rl_point(task, seed, a, common, point_dir(a.runs_dir, key), 8)
                res.put(key, {"task": task, "method": "rl", "seed": seed, **run, **speed})
                print(key, res.data["runs"][key]["curve"][-1], flush=True)
            for n in bc_pairs:
                key = f"{task}/bc/{seed}/{n}"
                if "bc" in a.methods and not res.has(key):
                    recipe = recipe_for(task, seed, common)
                    res.put(
                        key,
                        {
                            "task": task,
                            "method": "bc",
                            "seed": seed,
                            **run_bc(recipe, load_instructions(recipe), n, a.eval_episodes),
                        },
                    )
                    print(key, res.data["runs"][key]["success_rate"], flush=True)
    return finish(res, a.out)


def finish(res: Results, out: Path) -> int:
    """The ratios and the figure from every run the file holds."""
    tasks = res.distinct("task")
    res.data["ratios"] = {task: ratios(res, task) for task in tasks}
    res.save()
    plot(res, tasks, out.with_suffix(".png"))
    say_readings(res)
    return 0


def ours_runs_of(res: Results, task: str) -> list[dict]:
    """Ours' runs of ``task`` that the ratios read: stage 2 trained here where the file holds
    such runs (a curve over episodes), else the zoo's policy at its recorded env steps."""
    return res.runs(task=task, method="ours") or res.runs(task=task, method="ours_zoo")


def ours_level(res: Results, task: str) -> tuple[float, str] | None:
    """The pipeline success BC is asked to match (Fig. 3), and whose it is: the better of the
    zoo's policy and the end of the curve trained here. A user gets the zoo's policy; a curve
    that stops at the RL arm's budget is Fig. 2's, not a lower bar for BC."""
    levels = [
        (curve[-1][1], name)
        for name, method in (("trained", "ours"), ("zoo", "ours_zoo"))
        if (curve := median_curve(res.runs(task=task, method=method)))
    ]
    return max(levels, default=None)


def ratios(res: Results, task: str) -> dict:
    ours_runs = ours_runs_of(res, task)
    ours = median_curve(ours_runs)
    rl = median_curve(res.runs(task=task, method="rl"))
    if not ours:
        return {}
    final = ours[-1][1]
    target = MATCH * final
    ours_ep, rl_ep = reached(ours, target), reached(rl, target)
    bc = bc_by_pairs(res.runs(task=task, method="bc"))
    level, level_of = ours_level(res, task)
    bc_target = MATCH * level
    rl_max = rl[-1][0] if rl else None
    rl_runs = res.runs(task=task, method="rl")
    return {
        "reading": rl_reading(
            ours,
            rl,
            target,
            len(ours_runs),
            len(rl_runs),
            "ours (the zoo's policy)" if ours_runs[0]["method"] == "ours_zoo" else "ours' curve",
        ),
        "ours_final_median_success": final,
        "target_success": target,
        "ours_episodes_to_target": ours_ep,
        "rl_episodes_to_target": rl_ep,
        "rl_over_ours_episodes": ratio(rl_ep, ours_ep),
        "rl_final_median_success": rl[-1][1] if rl else None,
        "rl_final_worst_success": rl[-1][2] if rl else None,
        "rl_budget_episodes": rl_max,
        "rl_seeds": len(rl_runs),
        "bc_target_success": bc_target,
        "bc_target_is_ours": level_of,
        "bc_pairs_to_target": pairs_reaching(bc, bc_target),
        # the recipe's demonstrations, as the runs recorded them (tasks' sets differ in size)
        "ours_demonstrations": max(r["demonstrations"] for r in ours_runs),
        "bc_median_success_by_pairs": {n: median(v) for n, v in sorted(bc.items())},
        "seeds": len(ours_runs),
        "bc_seeds": len({r["seed"] for r in res.runs(task=task, method="bc")}),
        "ours_policy": "zoo" if any(r.get("policy") == "zoo" for r in ours_runs) else "trained",
        "ours_zoo_median_success": median_curve(res.runs(task=task, method="ours_zoo"))[-1][1]
        if res.runs(task=task, method="ours_zoo")
        else None,
    }


def plot(res: Results, tasks, path: Path) -> None:
    fig, axes = plt.subplots(2, len(tasks), figsize=(4.5 * len(tasks), 7), squeeze=False)
    for col, task in enumerate(tasks):
        ax = axes[0][col]
        for method, color in (("ours", "C0"), ("ours_zoo", "C0"), ("rl", "C3")):
            runs = res.runs(task=task, method=method)
            curve = median_curve(runs)
            if curve:
                x, m, lo, hi = zip(*curve, strict=True)
                label = with_seeds(
                    {
                        "ours": "ours (pipeline), stage 2 training",
                        "ours_zoo": "ours, the zoo's policy",
                        "rl": "RL baseline",
                    }[method],
                    runs,
                )
                if method == "ours_zoo":  # one point, trained past its level elsewhere
                    ax.plot(x, m, color=color, marker="*", ms=10, ls="", label=label)
                else:
                    marker = "o" if len(x) == 1 else None
                    ax.plot(x, m, color=color, marker=marker, label=label)
                ax.fill_between(x, lo, hi, color=color, alpha=0.2)
        # the RL runs given a budget end there: their last point is that budget in episodes
        rl_runs = res.runs(task=task, method="rl")
        budgets = [r["curve"][-1]["episodes"] for r in rl_runs if r.get("budget")]
        if budgets and res.runs(task=task, method="ours_zoo"):
            # ours is the zoo's policy, trained past its level: the RL arm's budget is the env
            # steps ours' stage 2 took to reach that level (policy_learning.json), or a multiple
            ax.axvline(max(budgets), color="C3", ls=":", label="RL's budget")
        ax.set(
            title=f"{task}: Fig. 2",
            xlabel="training episodes",
            ylabel="success",
            ylim=(-0.02, 1.02),
        )
        legend_below(ax)
        ax = axes[1][col]
        runs = res.runs(task=task, method="bc")
        level = ours_level(res, task)
        demos = max((r["demonstrations"] for r in ours_runs_of(res, task)), default=0)
        draw_bc(
            ax,
            runs,
            "BC (median)",
            (level[0], f"ours ({level[1]}), {demos} demonstrations") if level else None,
            title=f"{task}: Fig. 3",
            xlabel="expert state-action pairs (N)",
        )
        if runs:
            expert = median([r["expert_success_rate"] for r in runs])
            ax.axhline(expert, color="gray", ls=":", label="BC's expert")
        legend_below(ax)
    fig.suptitle(res.made_by(), fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


if __name__ == "__main__":
    sys.exit(main())
