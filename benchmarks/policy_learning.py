"""Deterministic success of DDPG + HER against env steps and training wall seconds.

    python benchmarks/policy_learning.py --tasks FetchReach-v4 --seeds 3 --env-steps 5000
    python benchmarks/policy_learning.py --tasks --keep --add-run FetchPush-v4:0:runs/push

Trains ``--tasks`` × ``--seeds`` here. Long runs are trained in the background with
``goalmap train-policy RECIPE --out DIR`` (checkpointed, resumable) and added with
``--add-run TASK:SEED:DIR``: their evaluations (env steps, training wall seconds, success) come
from the run's checkpoint (its ``progress``). ``--keep`` keeps the runs already in the results
file (of tasks and seeds not given again). Writes benchmarks/results/policy_learning.json and .png.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from _common import RESULTS, write_json
from matplotlib.ticker import FuncFormatter

from torchrl_goalmap.config import ExplorationConfig, LossConfig, load_recipe
from torchrl_goalmap.modules.precision import AUTO, hidden_dtype
from torchrl_goalmap.training.checkpointer import RunCheckpoint
from torchrl_goalmap.workflows.train import train_policy

RECIPES = Path(__file__).parents[1] / "recipes"
# the recipe an in-script run starts from (others: base.yaml with env.task set)
RECIPE = {
    "FetchReach-v4": RECIPES / "fetch_reach.yaml",
    "PointMaze_UMaze-v3": RECIPES / "point_maze_umaze.yaml",
}
TASK_RECIPES = {
    "FetchReach-v4": RECIPES / "fetch_reach.yaml",
    "FetchPush-v4": RECIPES / "fetch_push.yaml",
    "FetchPickAndPlace-v4": RECIPES / "fetch_pick_and_place.yaml",
    "FetchSlide-v4": RECIPES / "fetch_slide.yaml",
    "PointMaze_UMaze-v3": RECIPES / "point_maze_umaze.yaml",
}
# every variant's median is also read at these levels (the stage-2 targets lie among them)
LEVELS = (0.5, 0.7, 0.8, 0.9, 0.95)
# the success each task is asked to reach
TARGETS = {
    "PointMaze_UMaze-v3": 0.9,
    "FetchReach-v4": 0.95,
    "FetchPush-v4": 0.9,
    "FetchPickAndPlace-v4": 0.8,
    "FetchSlide-v4": 0.5,
}


def settings_of(recipe) -> dict:
    """The policy settings that tell runs of one task apart. ``update_precision: auto`` is
    resolved on the machine that reads the recipe (float32 or bfloat16), as training there would
    resolve it: give background runs an explicit precision, as benchmarks/results/ COMMANDs do."""
    from torchrl_goalmap.envs import describe_task
    from torchrl_goalmap.workflows.defaults import with_task_defaults

    r = with_task_defaults(recipe, describe_task(recipe.env))  # the sizes the run used
    out = {
        "batch_size": r.buffer.batch_size,
        "gamma": r.loss.gamma,
        "tau": r.loss.tau,
        "workers": r.collector.workers,
        "envs_per_worker": r.collector.envs_per_worker,
        "collector": r.collector.kind,
        "frames_per_batch": r.collector.frames_per_batch,
        "updates_per_batch": r.optim.updates_per_batch,
        "update_precision": r.optim.precision,
        "grasped_start": r.policy.grasped_start,
        "loss": r.loss.kind,
        "n_step": r.loss.n_step,
        "motion_share": r.buffer.motion_share,
        "critic_norm": r.policy.critic_norm,
        "noise_std": r.exploration.noise_std,
        "random_eps": r.exploration.random_eps,
        "decay_frames": r.exploration.decay_frames,
        "final_scale": r.exploration.final_scale,
    }
    if out["update_precision"] == AUTO:
        out["update_precision"] = "float32" if hidden_dtype(AUTO) is None else "bfloat16"
    return out


def recipe_variants(path: Path) -> list[str]:
    """The labels a recipe's runs carry: as this machine resolves it first, then, for
    ``optim.precision: auto``, as the other CPU kind does (bfloat16 with amx_bf16, else float32)."""
    recipe = load_recipe(path)
    here = variant_of({"settings": settings_of(recipe)})
    if recipe.optim.precision != AUTO:
        return [here]
    both = [
        variant_of({"settings": settings_of(load_recipe(path, [f"optim.precision={p}"]))})
        for p in ("float32", "bfloat16")
    ]
    return [here, *(v for v in both if v != here)]


def variant_of(run: dict) -> str:
    """A run's settings as a short label; runs with one label are seeds of one variant."""
    st = run.get("settings")
    if not st:
        return "recipe"
    precision = st.get("update_precision", "float32")  # runs recorded before it was a key: float32
    return (
        f"batch {st['batch_size']}, gamma {st.get('gamma', 0.98)}, {st['workers']} workers x "
        f"{st.get('envs_per_worker', 1)} envs, {st['updates_per_batch']} updates per "
        f"{st['frames_per_batch']} steps"
        + ("" if precision == "float32" else f", {precision} updates")
        # runs recorded before they were keys trained DDPG with the plain critic
        + ("" if st.get("loss", "ddpg") == "ddpg" else f", {st['loss']} loss")
        + ("" if st.get("critic_norm", "none") == "none" else f", {st['critic_norm']}-norm critic")
        + ("" if st.get("n_step", 1) == 1 else f", {st['n_step']}-step returns")
        # runs recorded before it was a setting moved their targets at the default pace
        + ("" if st.get("tau", LossConfig.tau) == LossConfig.tau else f", tau {st['tau']:g}")
        + (f", motion share {st['motion_share']:g}" if st.get("motion_share") else "")
        # runs recorded before it was a key started as the task does
        + (
            f", {st['grasped_start']:g} of episodes start grasped"
            if st.get("grasped_start")
            else ""
        )
        + _exploration_label(st)
    )


def _exploration_label(settings: dict) -> str:
    """The exploration noise where it is not the library's default (runs recorded before it was
    a setting explored with the default)."""
    default = ExplorationConfig()
    std = settings.get("noise_std", default.noise_std)
    eps = settings.get("random_eps", default.random_eps)
    decay = settings.get("decay_frames", default.decay_frames)
    label = (
        ""
        if (std, eps) == (default.noise_std, default.random_eps)
        else f", noise {std:g}, eps {eps:g}"
    )
    if decay:
        label += (
            f", noise to {settings.get('final_scale', default.final_scale):g}x over {decay} steps"
        )
    return label


def evals_of(records: list[dict]) -> dict:
    """A run's evaluation curve, the processors its wall seconds were measured on and the
    library commits that trained it, in the order they did (runs recorded before evaluations
    named these have none)."""
    cpus = sorted({e["cpu"] for e in records if e.get("cpu")})
    commits = list(dict.fromkeys(e["commit"] for e in records if e.get("commit")))
    return {
        "evals": [{k: e[k] for k in ("env_steps", "wall_s", "success_rate")} for e in records],
        **({"cpus": cpus} if cpus else {}),
        **({"trained_by": commits} if commits else {}),
    }


def final_rollouts(recipe, run_dir: Path, episodes: int, seed: int = 777) -> tuple[list, dict]:
    """The run's final policy on ``episodes`` fresh deterministic episodes of its task's own
    goals: the rollouts, and what its policy file says of it (``env_steps``)."""
    from torchrl_goalmap.collectors.episodes import run_episodes
    from torchrl_goalmap.envs import make_env
    from torchrl_goalmap.modules.agent import load_policy

    env = make_env(recipe.env, seed=seed, action_frame=recipe.env.action_frame)
    agent, info = load_policy(
        run_dir / "policy.pt",
        env,
        recipe.env.task,
        actor=recipe.policy.actor,
        critic=recipe.policy.critic,
    )
    rollouts = run_episodes(env, agent.actor, episodes)
    env.close()
    return rollouts, info


def final_success(recipe, run_dir: Path, episodes: int, seed: int = 777) -> dict:
    """:func:`final_rollouts`' success rate ({} when ``episodes`` is 0)."""
    if not episodes:
        return {}
    from torchrl_goalmap.collectors.episodes import episode_metrics

    rollouts, info = final_rollouts(recipe, run_dir, episodes, seed)
    metrics = episode_metrics(rollouts)
    return {
        "final_success_rate": metrics["success_rate"],
        "final_episodes": episodes,
        "final_env_steps": info.get("env_steps"),
        "final_eval_seed": seed,
    }


def median_curve(runs: list[dict]) -> tuple[list[int], list[float], list[float], list[dict]]:
    """The env steps every run evaluated at; there, the median over runs of success and of
    training wall seconds; and each run's evaluations by env steps."""
    at = [{e["env_steps"]: e for e in r["evals"]} for r in runs]
    common = sorted(set.intersection(*(set(a) for a in at)))
    success = [statistics.median(a[s]["success_rate"] for a in at) for s in common]
    wall = [statistics.median(a[s]["wall_s"] for a in at) for s in common]
    return common, success, wall, at


def summarise(task_runs: list[dict], target: float) -> dict:
    """The median over seeds at the env steps every run evaluated at; when it first reaches
    ``target``, and the training wall seconds there (median over seeds, and each seed's)."""
    common, median, walls, at = median_curve(task_runs)

    def first(level):
        # success rates are float32 (45/50 is stored as 0.89999998): compare with a tolerance
        return next((s for s, m in zip(common, median, strict=True) if m >= level - 1e-6), None)

    reached = first(target)
    wall = dict(zip(common, walls, strict=True))
    last = common[-1] if common else None
    return {
        "seeds": len(task_runs),
        "seed_ids": [r["seed"] for r in task_runs],
        "eval_episodes": sorted({r.get("eval_episodes") for r in task_runs}),
        "median_success": dict(zip(map(str, common), median, strict=True)),
        "target": target,
        f"env_steps_to_median_{target}": reached,
        "median_wall_s_at_target": wall.get(reached),
        "wall_s_at_target_per_seed": [a[reached]["wall_s"] for a in at]
        if reached is not None
        else None,
        "last_common_env_steps": last,
        "median_wall_s_at_last": wall.get(last),
        "best_median_success": max(median) if median else None,
        # each level's first env steps and median training seconds there (None: not reached)
        "at_levels": {
            str(level): {"env_steps": steps, "median_wall_s": wall.get(steps)}
            for level, steps in ((level, first(level)) for level in LEVELS)
        },
    }


def plot(result: dict, path) -> None:
    """policy_learning.png from a policy_learning.json result: a row per task, each variant's
    median over its seeds (bold; at the env steps every seed reached) against env steps and
    against training wall seconds, and its seeds' own curves thin in the same colour."""
    runs, summary = result["runs"], result["summary"]
    tasks = list(summary)
    fig, axes = plt.subplots(len(tasks), 2, figsize=(13, 4 * len(tasks)), squeeze=False)
    legends = []
    for row, task in zip(axes, tasks, strict=True):
        by_variant: dict[str, list[dict]] = {}
        for r in (r for r in runs if r["task"] == task):
            by_variant.setdefault(r["variant"], []).append(r)
        for i, (variant, seeds) in enumerate(by_variant.items()):
            color = f"C{i % 10}"
            for r in seeds:
                ys = [e["success_rate"] for e in r["evals"]]
                row[0].plot(
                    [e["env_steps"] for e in r["evals"]], ys, color=color, lw=0.6, alpha=0.35
                )
                row[1].plot([e["wall_s"] for e in r["evals"]], ys, color=color, lw=0.6, alpha=0.35)
            common, med, wall, _ = median_curve(seeds)
            cpus = sorted({c for r in seeds for c in r.get("cpus", [])})
            on = f", on {' + '.join(cpus)}" if cpus else ""
            episodes = "/".join(str(e) for e in sorted({r.get("eval_episodes") for r in seeds}))
            label = f"{variant} (median of {len(seeds)}, {episodes} episodes per point{on})"
            row[0].plot(common, med, color=color, marker=".", lw=1.8, label=label)
            row[1].plot(wall, med, color=color, marker=".", lw=1.8, label=label)
        for ax, xlabel in zip(row, ("env steps", "training wall seconds"), strict=True):
            ax.axhline(summary[task]["target"], color="grey", lw=0.8, ls="--")
            ax.set_xlabel(xlabel)
            ax.set_ylabel("deterministic success")
            ax.set_title(task, fontsize=9)
            ax.set_ylim(-0.02, 1.02)
            ax.grid(alpha=0.3)
        row[0].xaxis.set_major_formatter(
            FuncFormatter(lambda x, _: f"{x / 1000:.0f}k" if abs(x) >= 10_000 else f"{x:.0f}")
        )
        # beside the row, not over its curves
        legend = row[1].legend(
            fontsize=6, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0
        )
        legend.set_in_layout(False)  # the axes keep their size; the saved image widens instead
        legends.append(legend)
    fig.suptitle("DDPG + HER (torchrl_goalmap)")
    fig.tight_layout(rect=(0, 0, 1, 0.98))  # room for the title
    fig.savefig(path, dpi=120, bbox_inches="tight", bbox_extra_artists=legends)
    plt.close(fig)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--tasks", nargs="*", default=["FetchReach-v4"])
    parser.add_argument(
        "--add-run",
        action="append",
        default=[],
        metavar="TASK:SEED:DIR",
        help="add a background run's evaluations (its checkpoint's progress)",
    )
    parser.add_argument(
        "--final-episodes",
        type=int,
        default=0,
        help="with --add-run: also the run's policy.pt on this many fresh episodes of the "
        "task's own goals (its recipe's env, seed 777), as final_success_rate",
    )
    parser.add_argument(
        "--keep", action="store_true", help="keep the runs already in the results file"
    )
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--env-steps", type=int, default=5000)
    parser.add_argument("--eval-every", type=int, default=500)
    parser.add_argument("--eval-episodes", type=int, default=100)
    parser.add_argument(
        "--target",
        type=float,
        default=None,
        help="success level to report reaching (default: per task, TARGETS)",
    )
    parser.add_argument("overrides", nargs="*", help="recipe overrides, section.key=value")
    args = parser.parse_args(argv)

    runs = []
    for spec in args.add_run:
        task, seed, run_dir = spec.split(":", 2)
        state = RunCheckpoint(run_dir, "train").progress()
        recipe = load_recipe(Path(run_dir) / "recipe.yaml")
        runs.append(
            {
                "task": task,
                "seed": int(seed),
                "source": run_dir,
                "eval_episodes": recipe.evaluation.train_episodes,
                "settings": settings_of(recipe),
                **evals_of(state["evals"]),
                **final_success(recipe, Path(run_dir), args.final_episodes),
            }
        )
    for task in args.tasks:
        for seed in range(args.seeds):
            recipe = load_recipe(
                RECIPE.get(task, RECIPES / "base.yaml"),
                [
                    f"env.task={task}",
                    f"seed={seed}",
                    f"collector.total_frames={args.env_steps}",
                    f"evaluation.every_frames={args.eval_every}",
                    f"evaluation.train_episodes={args.eval_episodes}",
                    "evaluation.goal_pairs_episodes=0",
                    *args.overrides,
                ],
            )
            result = train_policy(
                recipe, progress=False, on_eval=lambda e, t=task, s=seed: print(t, s, e, flush=True)
            )
            runs.append(
                {
                    "task": task,
                    "seed": seed,
                    "eval_episodes": args.eval_episodes,
                    "settings": settings_of(recipe),
                    **evals_of(result.evals),
                }
            )

    previous = RESULTS / "policy_learning.json"
    this_command = "python benchmarks/policy_learning.py " + " ".join(
        sys.argv[1:] if argv is None else argv
    )
    earlier_commands = []
    if args.keep and previous.exists():
        given = {(r["task"], r["seed"], variant_of(r)) for r in runs}
        sources = {Path(r["source"]).resolve() for r in runs if "source" in r}
        old = json.loads(previous.read_text())
        earlier_commands = old.get("earlier_commands", [])
        if old.get("command") != this_command:  # the same command again re-reads the same runs
            earlier_commands = earlier_commands + [
                {"command": old.get("command"), "commit": old.get("commit")}
            ]
        for r in old["runs"]:
            r.setdefault("eval_episodes", old.get("eval_episodes"))
            # a run given again (same task, seed and settings, or the same run directory)
            # replaces its old entry
            if (r["task"], r["seed"], variant_of(r)) not in given and Path(
                r.get("source", "-")
            ).resolve() not in sources:
                runs.append(r)

    for r in runs:
        r["variant"] = variant_of(r)
    summary, variants = {}, {}
    for task in dict.fromkeys(r["task"] for r in runs):
        target = args.target if args.target is not None else TARGETS.get(task, 0.95)
        by_variant = {}
        for r in (r for r in runs if r["task"] == task):
            by_variant.setdefault(r["variant"], []).append(r)
        variants[task] = {v: summarise(rs, target) for v, rs in by_variant.items()}
        # the task's headline: the variant of the task's recipe as it is now (as this machine
        # resolves it, else as another CPU kind does), else the one with the most seeds
        recipe_path = TASK_RECIPES.get(task)
        of_recipe = [
            v
            for v in (recipe_variants(recipe_path) if recipe_path and recipe_path.exists() else [])
            if v in by_variant
        ]
        main_variant = (
            of_recipe[0] if of_recipe else max(by_variant, key=lambda v: len(by_variant[v]))
        )
        summary[task] = {
            "variant": main_variant,
            "is_the_recipe": bool(of_recipe),
            **variants[task][main_variant],
            # the recipe's rows on the other CPU kind (``precision: auto``), beside the headline
            "recipe_elsewhere": {v: variants[task][v] for v in of_recipe[1:]},
        }

    path = write_json(
        "policy_learning.json",
        {
            "command": this_command,
            "earlier_commands": earlier_commands,
            "runs": runs,
            "summary": summary,
            "variants": variants,
        },
    )

    plot(json.loads(path.read_text()), RESULTS / "policy_learning.png")
    print(f"wrote {path}")
    print(summary)
    return 0


if __name__ == "__main__":
    sys.exit(main())
