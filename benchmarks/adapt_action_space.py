"""The paper's Figs. 6-7: adapting to a new action space.

    python benchmarks/adapt_action_space.py --tasks FetchReach-v4 --frames xyz_only mirror_y
    python benchmarks/adapt_action_space.py --tasks FetchPickAndPlace-v4  # its own: rotate_z_90

Ours retrains only the policy, in the new space (``env.action_frame``; ``xyz_only`` gives the
actor another output size, ``mirror_y`` is a linear frame), and reuses the distance head it had
in the original space with no new demonstrations: at each evaluation, the whole pipeline is
that head, the CEM planner and the new actor. The RL baseline retrains in the new space; BC
clones N pairs of an expert acting in it (ours' retrained policy, given g*). One evaluation
function for all. Ratios under ``"ratios"``: the RL episodes and BC pairs needed to reach 0.95 x
ours' final median. ``--methods`` picks the arms (BC needs ours' policy of the same seed: its
expert). Resumable: a finished point is kept in the results file, and each point that trains
(ours, RL) checkpoints into ``--runs-dir`` every ``--checkpoint-every`` env steps, so that a
point stopped by SIGTERM (exit 143) continues there when the command is rerun. Writes
benchmarks/results/adapt_action_space.json and .png.
"""

from __future__ import annotations

import argparse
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
    curve_point,
    draw_bc,
    episode_steps,
    experiment_parser,
    legend_below,
    median,
    median_curve,
    pairs_reaching,
    parse_experiment,
    ratio,
    reached,
    recipe_for,
    replot,
    rl_point,
    rl_reading,
    run_bc,
    say_not_run,
    say_readings,
    seeds_text,
    stoppable,
    train_point,
    with_seeds,
)

from torchrl_goalmap.assets import zoo_goal_pairs_path
from torchrl_goalmap.config import ACTION_FRAMES
from torchrl_goalmap.data.goal_pairs import load_goal_pairs
from torchrl_goalmap.envs import goal_box
from torchrl_goalmap.modules.pipeline import instruction_pipeline
from torchrl_goalmap.run_files import POLICY_FILE
from torchrl_goalmap.seeding import seed_everything
from torchrl_goalmap.training.distance import build_tuples, train_distance_head
from torchrl_goalmap.workflows.common import calibrated_threshold, recipe_planner
from torchrl_goalmap.workflows.train import (
    evaluate_instruction_policy,
    load_instructions,
)

MATCH = 0.95
ROOT = Path(__file__).resolve().parents[1]
# Each shipped task's new action space when --frames names none: one that keeps the task
# solvable, so that the figure measures adapting to it, not a task made impossible.
TASK_FRAMES = {
    "FetchReach-v4": "xyz_only",  # reaching needs no gripper: another actor, 3 outputs
    "FetchPush-v4": "planar",  # the block slides on the table: dx, dy suffice
    # lifting needs z and the grip, so fewer dimensions would make it unsolvable: a rotated
    # frame keeps all four and moves every learned displacement
    "FetchPickAndPlace-v4": "rotate_z_90",
    "FetchSlide-v4": "planar",  # the puck slides on the table: dx, dy suffice, as on Push
}


def frames_for(task: str, given: list[str] | None) -> list[str]:
    """The action frames a task's points run in: ``--frames`` if given, else the task's own
    (:data:`TASK_FRAMES`); ValueError for a task of one's own without ``--frames``."""
    if given:
        return given
    if task not in TASK_FRAMES:
        raise ValueError(
            f"--frames: {task} has no shipped frame; name one or more of {', '.join(ACTION_FRAMES)}"
            " (or env.action_transform in --override)"
        )
    return [TASK_FRAMES[task]]


def original_head(recipe, instructions):
    """The head of the original action space: the recipe's demonstrations over the zoo policy's
    stored goal-reaching pairs (the zoo's policy acts in the original space)."""
    low, high = goal_box(recipe.env)
    pairs = load_goal_pairs(zoo_goal_pairs_path(recipe.env.task))
    tuples = build_tuples(instructions, pairs, instructions.make_encoder())
    return train_distance_head(tuples, low, high, recipe.distance, progress=False).head


def run_ours(recipe, instructions, episodes: int, run_dir: Path) -> dict:
    seed_everything(recipe.seed)
    head = original_head(recipe, instructions)
    planner = recipe_planner(recipe, head, calibrated_threshold(recipe, head, instructions))

    def evaluate(agent) -> dict:
        pipe = instruction_pipeline(instructions.make_encoder(), planner, agent.actor)
        m = evaluate_instruction_policy(recipe, instructions, pipe, episodes)
        return {"instruction_success_rate": m["success_rate"]}

    result = train_point(recipe, run_dir, evaluate_with=evaluate)
    return {
        "curve": [curve_point(r, episode_steps(recipe)) for r in result.evals],
        "env_steps": result.env_steps,
        "train_s": result.wall_time_s,
        "new_demonstrations": 0,
    }


def main(argv=None) -> int:
    p = experiment_parser(
        __doc__,
        "adapt_action_space",
        eval_every=500,
        bc_pairs=[2**k for k in range(3, 14)],
        runs_dir=ROOT / "runs",
        methods_help="bc needs ours' policy in its run directory: the expert acting in the new "
        "space",
    )
    p.add_argument(
        "--frames",
        nargs="+",
        help="the new action spaces (env.action_frame), for every task; default: each shipped "
        "task's own, " + ", ".join(f"{t} {f}" for t, f in TASK_FRAMES.items()),
    )
    p.add_argument("--budget", type=int, default=4000, help="ours: env steps of retraining")
    p.add_argument("--rl-factor", type=float, default=3.0, help="RL budget = this x --budget")
    p.add_argument(
        "--rl-frames",
        type=int,
        help="RL budget in env steps instead of --rl-factor x --budget (ours' own budget)",
    )
    p.add_argument(
        "--eval-episodes", type=int, default=24, help="episodes per evaluation, every arm alike"
    )
    a = parse_experiment(p, argv)
    if a.replot:
        return replot(a.out, a.script, finish)
    try:
        a.frames_of = {task: frames_for(task, a.frames) for task in a.tasks}
    except ValueError as err:
        p.error(str(err))
    return stoppable(lambda: run(a, a.argv))


def run(a: argparse.Namespace, argv) -> int:
    res = Results(
        a.out,
        {
            "command": "python benchmarks/adapt_action_space.py " + " ".join(argv),
            "match": MATCH,
            "budget": a.budget,
            "rl_factor": a.rl_factor,
        },
    )
    for task in a.tasks:
        for frame in a.frames_of[task]:
            common = [
                f"env.action_frame={frame}",
                f"evaluation.every_frames={a.eval_every}",
                *a.override,
            ]
            trains = [f"checkpoint.every_frames={a.checkpoint_every}"]
            for seed in a.seeds:
                run_dir = a.runs_dir / f"adapt_action_space_{task}_{frame}_{seed}"
                key = f"{task}/{frame}/ours/{seed}"
                if "ours" in a.methods and (
                    not res.has(key) or not (run_dir / POLICY_FILE).exists()
                ):
                    r = recipe_for(
                        task,
                        seed,
                        [
                            f"collector.total_frames={a.budget}",
                            f"evaluation.train_episodes={a.eval_episodes}",
                            "evaluation.goal_pairs_episodes=0",
                            *trains,
                            *common,
                        ],
                    )
                    res.put(
                        key,
                        {
                            "task": task,
                            "frame": frame,
                            "method": "ours",
                            "seed": seed,
                            **run_ours(r, load_instructions(r), a.eval_episodes, run_dir),
                        },
                    )
                    print(key, res.data["runs"][key]["curve"][-1], flush=True)
                key = f"{task}/{frame}/rl/{seed}"
                if "rl" in a.methods and not res.has(key):
                    rl_dir = a.runs_dir / f"adapt_action_space_{task}_{frame}_rl_{seed}"
                    run = rl_point(task, seed, a, common, rl_dir, 1)
                    res.put(
                        key, {"task": task, "frame": frame, "method": "rl", "seed": seed, **run}
                    )
                    print(key, res.data["runs"][key]["curve"][-1], flush=True)
                for n in [int(n) for n in a.bc_pairs.split(",") if n]:
                    key = f"{task}/{frame}/bc/{seed}/{n}"
                    if "bc" in a.methods and not res.has(key):
                        # the expert acting in the new space: ours' retrained policy, given g*
                        r = recipe_for(
                            task, seed, [*common, f"baseline.bc_expert={run_dir / POLICY_FILE}"]
                        )
                        t = time.perf_counter()
                        run = run_bc(r, load_instructions(r), n, a.eval_episodes)
                        res.put(
                            key,
                            {
                                "task": task,
                                "frame": frame,
                                "method": "bc",
                                "seed": seed,
                                "total_s": time.perf_counter() - t,
                                **run,
                            },
                        )
                        print(key, run["success_rate"], flush=True)
    return finish(res, a.out)


def finish(res: Results, out: Path) -> int:
    """The ratios of every (task, frame) the results file holds, saved, and the figure."""
    cols = [(t, f) for t, f in res.distinct("task", "frame") if f is not None]
    res.data["ratios"] = {f"{t}/{f}": ratios(res, t, f) for t, f in cols}
    res.save()
    plot(res, cols, out.with_suffix(".png"))
    say_readings(res)
    return 0


def ratios(res: Results, task: str, frame: str) -> dict:
    ours_runs = res.runs(task=task, frame=frame, method="ours")
    rl_runs = res.runs(task=task, frame=frame, method="rl")
    ours, rl = median_curve(ours_runs), median_curve(rl_runs)
    if not ours:
        return {}
    target = MATCH * ours[-1][1]
    ours_ep, rl_ep = reached(ours, target), reached(rl, target)
    bc_runs = res.runs(task=task, frame=frame, method="bc")
    bc = bc_by_pairs(bc_runs)
    bc_to_target = pairs_reaching(bc, target)
    bc_medians = {k: median(v) for k, v in sorted(bc.items())}
    bc_seeds = len({r["seed"] for r in bc_runs})
    return {
        "reading": reading(ours, ours_ep, rl, rl_ep, target, bc_medians, bc_to_target, rl_runs)
        + f" ({seeds_text(ours=len(ours_runs), RL=len(rl_runs), BC=bc_seeds)})",
        "ours_final_median_success": ours[-1][1],
        "target_success": target,
        "ours_new_demonstrations": 0,
        "ours_episodes_to_target": ours_ep,
        "rl_episodes_to_target": rl_ep,
        "rl_over_ours_episodes": ratio(rl_ep, ours_ep),
        "rl_final_median_success": rl[-1][1] if rl else None,
        "rl_budget_episodes": rl[-1][0] if rl else None,
        "bc_pairs_to_target": bc_to_target,
        "bc_median_success_by_pairs": bc_medians,
        "seeds": len(ours_runs),
        "rl_seeds": len(rl_runs),
        "bc_seeds": bc_seeds,
    }


SHARE_NO_POINT = "its seeds share no evaluation point"


def reading(ours, ours_ep, rl, rl_ep, target: float, bc: dict, bc_to_target, rl_runs) -> str:
    """ "ours / BC N / RL at ours' budget", in one line, from the median curves: where ours'
    policy, retrained in the new space with the old head, reaches its level; the new expert
    pairs BC needs for it; where the RL baseline reaches that level, else where it stands at
    its last evaluation (ours' budget, or a multiple of it)."""
    if target <= 0:
        return rl_reading(ours, rl, target, 0, 0)
    ours_text = f"ours {ours[-1][1]:.2f} at {ours[-1][0]:,} episodes, 0 new demonstrations" + (
        f" ({target:.2f} first at {ours_ep:,})" if isinstance(ours_ep, int) else ""
    )
    if not rl:
        rl_text = f"RL: {SHARE_NO_POINT}" if rl_runs else "RL not run"
    elif isinstance(rl_ep, int):
        rl_text = f"RL reaches {target:.2f} at {rl_ep:,} episodes"
    else:
        times = rl[-1][0] / ours[-1][0]
        budget = "ours' budget" if times == 1 else f"{times:.3g}× ours' budget"
        rl_text = f"RL at {budget}, {rl[-1][0]:,} episodes: {rl[-1][1]:.2f}"
    return f"{ours_text} / {bc_reading(bc, bc_to_target)} / {rl_text}"


def plot(res: Results, cols: list[tuple[str, str]], path: Path) -> None:
    fig, axes = plt.subplots(2, len(cols), figsize=(4.5 * len(cols), 7), squeeze=False)
    for col, (task, frame) in enumerate(cols):
        ax = axes[0][col]
        for method, color, label in (
            ("ours", "C0", "ours (policy only, old head)"),
            ("rl", "C3", "RL baseline"),
        ):
            runs = res.runs(task=task, frame=frame, method=method)
            curve = median_curve(runs)
            if curve:
                x, m, lo, hi = zip(*curve, strict=True)
                ax.plot(x, m, color=color, label=with_seeds(label, runs))
                ax.fill_between(x, lo, hi, color=color, alpha=0.2)
            elif method == "rl":
                why = SHARE_NO_POINT if runs else "not run"
                say_not_run(ax, "RL baseline", color, why)
        ax.set(
            title=f"{task}, {frame}: Fig. 6",
            xlabel="training episodes in the new space",
            ylabel="success",
            ylim=(-0.02, 1.02),
        )
        legend_below(ax)
        ax = axes[1][col]
        ours = median_curve(res.runs(task=task, frame=frame, method="ours"))
        draw_bc(
            ax,
            res.runs(task=task, frame=frame, method="bc"),
            "BC, new expert pairs",
            (ours[-1][1], "ours at its last evaluation, 0 new demonstrations") if ours else None,
            title=f"{task}, {frame}: Fig. 7",
            xlabel="expert pairs in the new space (N)",
        )
        legend_below(ax)
    fig.suptitle(res.made_by(), fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


if __name__ == "__main__":
    sys.exit(main())
