"""``goalmap``: the command line.

    goalmap train-policy   RECIPE [--out DIR] [key=value ...]
    goalmap train-distance RECIPE [--out DIR] [key=value ...]
    goalmap evaluate       RECIPE [--out DIR] [key=value ...]
    goalmap run            RECIPE [--out DIR] [key=value ...]   (all three in turn)
    goalmap adapt RECIPE --demos TRAIN.jsonl [--eval TEST.jsonl] [--policy zoo|RUN] [--out DIR]
    goalmap follow RECIPE --instruction "..." [--video out.mp4] [--run DIR] [--distance-from DIR] [--json]
    goalmap baseline       RECIPE [--out DIR] [key=value ...]   (baseline.kind: rl or bc)
    goalmap keys                                                (every recipe key, documented)
    goalmap evaluate-zoo [TASK ...] [--episodes N] [--out DIR]  (zoo policies on true goals)
    goalmap zoo-add RUN_DIR --train-command "..." [--episodes N] (store a trained policy in the zoo)
    goalmap train-language-prior --out FILE [--demos english_prior.jsonl] [--model M]
                                                              (extra: language)

Bad input (recipe, demonstrations, task, checkpoint) prints one line and exits with status 2.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import os
import shlex
import sys
import time
from pathlib import Path

from torchrl_goalmap.errors import ConfigError, GoalmapError, RunFailed, TrainingStopped
from torchrl_goalmap.record import check_video_path, write_result

RUN_COMMANDS = ("train-policy", "train-distance", "evaluate", "run")


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="goalmap", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    for name in RUN_COMMANDS:
        p = sub.add_parser(name)
        p.add_argument("recipe", help="recipe YAML file (see recipes/)")
        p.add_argument("overrides", nargs="*", help="section.key=value overrides")
        p.add_argument("--out", default=None, help="run directory (default: runs/<recipe>-<time>)")
        if name in ("evaluate", "run"):
            p.add_argument(
                "--video",
                default=None,
                help="also render the pipeline's first episodes (one per instruction, at most 8) "
                "to this file: .mp4 (the 'video' extra), .gif, .mkv, .avi, .mov, .webm",
            )
        if name == "evaluate":
            p.add_argument(
                "--distance-from",
                default=None,
                help="use this run directory's distance head unchanged (e.g. after a new action space)",
            )
        if name in ("train-policy", "run"):
            p.add_argument(
                "--resume",
                action="store_true",
                help="continue policy training from the run directory's last checkpoint",
            )
    p = sub.add_parser(
        "baseline", help="train and evaluate an end-to-end baseline (baseline.kind: rl or bc)"
    )
    p.add_argument("recipe", help="recipe YAML file (see recipes/)")
    p.add_argument("overrides", nargs="*", help="section.key=value overrides")
    p.add_argument(
        "--out", default=None, help="run directory (default: runs/<recipe>-baseline-<time>)"
    )
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue training from the run directory's last checkpoint",
    )
    p = sub.add_parser("adapt", help="retrain only the distance head on new demonstrations")
    p.add_argument("recipe")
    p.add_argument("overrides", nargs="*", help="section.key=value overrides")
    p.add_argument("--demos", required=True, help="training demonstrations (JSON lines)")
    p.add_argument("--eval", default=None, help="evaluation lines; goal null = should be refused")
    p.add_argument(
        "--policy", default="zoo", help="'zoo' or a run directory with policy.pt and goal_pairs.pt"
    )
    p.add_argument("--episodes-per-instruction", type=int, default=1)
    p.add_argument(
        "--no-leave-one-out",
        action="store_true",
        help="skip the leave-one-out estimate (it retrains the head once per demonstration)",
    )
    p.add_argument("--out", default=None)
    p = sub.add_parser("follow", help="one episode for one instruction")
    p.add_argument("recipe")
    p.add_argument("overrides", nargs="*", help="section.key=value overrides")
    p.add_argument("--instruction", required=True)
    p.add_argument(
        "--run", default=None, help="run directory whose policy and distance head to use"
    )
    p.add_argument("--policy", default="zoo", help="without --run: 'zoo' or a run directory")
    p.add_argument(
        "--distance-from",
        default=None,
        help="a run or `goalmap adapt` directory whose distance head to use (the recipe's "
        "instructions must be the ones it learned: instructions.demonstrations=...)",
    )
    p.add_argument(
        "--video", default=None, help="write the rollout to this file (.mp4, .gif, … as evaluate's)"
    )
    p.add_argument(
        "--json",
        action="store_true",
        help="print the result as one JSON object (instruction, chosen, reached and target "
        "goals, predicted distance, understood, success) instead of a sentence",
    )
    sub.add_parser("keys", help="list every recipe key with its default and documentation")
    p = sub.add_parser(
        "task",
        help="what the library reads from the recipe's env (goal box, episode length, success "
        "key and radius, rewards), as JSON, before anything trains",
    )
    p.add_argument("recipe")
    p.add_argument("overrides", nargs="*", help="section.key=value overrides")
    p = sub.add_parser("evaluate-zoo", help="evaluate zoo policies on true goals")
    p.add_argument("tasks", nargs="*", help="tasks (default: every task in the zoo)")
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument(
        "--out", default=None, help="directory for summary.json (default: runs/zoo-<time>)"
    )
    p = sub.add_parser("zoo-add", help="evaluate a run's policy and store it in the zoo")
    p.add_argument("run_dir", help="run directory holding policy.pt and recipe.yaml")
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument(
        "--train-command", required=True, help="the command that trained it, recorded with it"
    )
    p = sub.add_parser(
        "train-language-prior", help="train the spatial-language prior for English instructions"
    )
    p.add_argument(
        "--demos", default="english_prior.jsonl", help="English demonstrations (JSON lines)"
    )
    p.add_argument("--task", default="FetchReach-v4", help="task whose goal box the goals lie in")
    p.add_argument("--steps", type=int, default=800)
    p.add_argument(
        "--model",
        default="",
        help="sentence-transformers model the prior reads (instructions.model): a local model "
        "directory or a cached name; default: the bundled all-MiniLM-L6-v2",
    )
    p.add_argument(
        "--out",
        required=True,
        help="prior file to write (then instructions.prior=FILE); the bundled one is "
        "torchrl_goalmap/assets/zoo/spatial_language_prior.pt",
    )
    return parser


def _default_out(recipe_path: str) -> Path:
    return Path("runs") / f"{Path(recipe_path).stem}-{time.strftime('%Y%m%d-%H%M%S')}"


def demonstrations_given(recipe) -> bool:
    """Whether the recipe names demonstrations or its task has bundled ones."""
    from torchrl_goalmap.tasks import BUNDLED_DEMONSTRATIONS

    return bool(recipe.instructions.demonstrations) or recipe.env.task in BUNDLED_DEMONSTRATIONS


def distance_text(d: float, task: str, goal_dim: int) -> str:
    """A goal-space distance as a reader takes it: millimetres for the Fetch tasks' 3-d goals
    (metres), else the number, named as the norm over the task's goal dimensions."""
    from torchrl_goalmap.tasks import TASKS

    if task in TASKS:
        return f"{d * 1000:.1f} mm"
    return f"{d:.4g} (norm of the {goal_dim}-d goal difference)"


def _print_summary(summary: dict, goal_dim: int) -> None:
    error = distance_text(summary["goal_error_m"], summary["task"], goal_dim)
    print(
        f"{summary['task']}: pipeline success {summary['success_rate']:.3f}, "
        f"oracle success {summary['oracle_success_rate']:.3f}, "
        f"goal error {error} over {summary['episodes']} episodes "
        f"({summary['env_steps']} policy env steps, {summary['wall_time_s']:.0f} s)"
    )


def _cmd_train_language_prior(args, argv) -> int:
    """goalmap train-language-prior: an instruction encoder's prior from demonstrations."""
    from torchrl_goalmap.training.language_prior import build_prior

    out = Path(args.out)
    command = "goalmap " + " ".join(argv)
    meta = build_prior(
        args.demos, args.task, out, steps=args.steps, command=command, model=args.model
    )
    print(
        f"language prior: {out} ({meta['sentences']} sentences, "
        f"training axis accuracy {meta['train_axis_accuracy']:.3f})"
    )
    return 0


def _cmd_keys(args, argv) -> int:
    """goalmap keys: every recipe key, its default and what it means."""
    from torchrl_goalmap.config import describe_keys

    print("\n".join(describe_keys()))
    return 0


def _cmd_task(args, argv) -> int:
    """goalmap task: what the library reads off a recipe's task, its derived defaults too."""
    from torchrl_goalmap.config import load_recipe
    from torchrl_goalmap.envs import describe_task
    from torchrl_goalmap.workflows.defaults import task_defaults

    recipe = load_recipe(args.recipe, args.overrides)
    task = describe_task(recipe.env)
    task.box  # noqa: B018 - a task the planner cannot search: one line, exit 2
    if recipe.buffer.reward == "env" and task.has_compute_reward:
        task.check_compute_reward()  # HER's reward: one value per goal of a batch
    summary = {**task.summary(), "derived_defaults": task_defaults(recipe, task)}
    print(json.dumps(summary, indent=2))
    return 0


def _cmd_evaluate_zoo(args, argv) -> int:
    """goalmap evaluate-zoo: the zoo's policies on their tasks' true goals."""
    from torchrl_goalmap.workflows.zoo import evaluate_zoo

    results = evaluate_zoo(args.tasks, args.episodes)
    out = Path(args.out) if args.out else Path("runs") / f"zoo-{time.strftime('%Y%m%d-%H%M%S')}"
    out.mkdir(parents=True, exist_ok=True)
    write_result(out / "summary.json", results)
    for task, r in results.items():
        print(
            f"{task}: success {r['success_rate']:.3f} over {r['episodes']} episodes "
            f"(recorded {r['recorded_success_rate']:.3f})"
        )
    print(f"summary: {out / 'summary.json'}")
    return 0


def _cmd_baseline(args, argv) -> int:
    """goalmap baseline: an end-to-end baseline (DDPG on (c, o), or BC) trained and scored."""
    from torchrl_goalmap.config import load_recipe
    from torchrl_goalmap.envs import as_task
    from torchrl_goalmap.workflows.baseline import run_baseline
    from torchrl_goalmap.workflows.run import opened_run_dir
    from torchrl_goalmap.workflows.train import load_instructions

    recipe = load_recipe(args.recipe, args.overrides)
    task = as_task(recipe.env)  # described once, handed down
    load_instructions(recipe, task=task)  # the demonstrations are checked before any training
    out = args.out or _default_out(args.recipe + "-baseline")
    with opened_run_dir(recipe, out, resume=args.resume, trains=True) as run_dir:
        s = run_baseline(recipe, run_dir, resume=args.resume, task=task)
    oracle = s["oracle_success_rate"]
    print(
        f"{s['task']}: {s['baseline']} baseline success {s['success_rate']:.3f}"
        + (f", expert {oracle:.3f}" if oracle is not None else "")
        + f" over {s['episodes']} episodes ({s['env_steps']} env steps, "
        f"{s['wall_time_s']:.0f} s)"
    )
    print(f"policy: {run_dir / s['policy']}")
    print(f"summary: {run_dir / 'summary.json'}")
    return 0


def _cmd_adapt(args, argv) -> int:
    """goalmap adapt: only the distance head retrained on new demonstrations."""
    from torchrl_goalmap.config import load_recipe
    from torchrl_goalmap.envs import check_task_id
    from torchrl_goalmap.workflows.adapt import adapt

    recipe = load_recipe(args.recipe, args.overrides)
    given = [o for o in args.overrides if _key_of(o) == "instructions.demonstrations"]
    if given:  # adapt trains on --demos: an override naming another set would go unread
        raise ConfigError(
            f"goalmap adapt: {given[-1]!r} is not read: the head is retrained on --demos "
            f"({args.demos!r}); drop the override, or pass its file as --demos"
        )
    check_task_id(recipe.env.task, recipe.env.gym_packages)
    out = Path(args.out) if args.out else _default_out(args.recipe + "-adapt")
    s = adapt(
        recipe,
        args.demos,
        args.eval,
        out,
        args.policy,
        args.episodes_per_instruction,
        leave_out=not args.no_leave_one_out,
    )
    line = f"{s['task']}: head retrained on {s['demonstrations']} demonstrations in {s['adapt_wall_time_s']:.1f} s"
    if "success_rate" in s:
        r = s["rejected"]
        line += (
            f"; pipeline success {s['success_rate']:.3f}, oracle {s['oracle_success_rate']:.3f}, "
            f"refused {r['out_of_domain']}/{r['out_of_domain_total']} out-of-domain and "
            f"{r['valid']}/{r['valid_total']} valid instructions"
        )
    print(line)
    loo = s.get("leave_one_out", {})
    if loo.get("goal_error_m"):
        e = loo["goal_error_m"]
        print(
            f"leave-one-out: each demonstration planned by a head trained on the others is "
            f"{e['median'] * 1000:.0f} mm from its goal at the median, {e['max'] * 1000:.0f} mm "
            f"at worst; {loo['within_success_radius']:.0%} within the task's "
            f"{loo['success_radius']:g} m success radius"
            + (
                ""
                if e["median"] <= loo["success_radius"]
                else " — expect unseen instructions to miss"
            )
        )
    elif loo:
        print(f"leave-one-out: not estimated ({loo['why_not']})")
    print(f"summary: {out / 'summary.json'}")
    return 0


def _cmd_follow(args, argv) -> int:
    """goalmap follow: one episode for one instruction."""
    from torchrl_goalmap.config import load_recipe
    from torchrl_goalmap.workflows.follow import follow, parse_instruction

    if args.video:
        check_video_path(args.video)
        os.environ.setdefault("MUJOCO_GL", "egl")
    recipe = load_recipe(args.recipe, args.overrides)
    instruction = parse_instruction(args.instruction)
    # with --json, stdout is the JSON object alone: whatever else prints (a library's
    # notice) goes to stderr
    with contextlib.redirect_stdout(sys.stderr if args.json else sys.stdout):
        r = follow(
            recipe,
            instruction,
            run_dir=args.run,
            policy_source=args.policy,
            distance_from=args.distance_from,
            video=args.video,
        )
    if args.json:
        print(json.dumps(r))
        return 0
    goal = ", ".join(f"{x:.3f}" for x in r["chosen_goal"])
    task, dim = recipe.env.task, r["goal_dim"]
    threshold = r["refusal_threshold"]
    verdict = (
        f"understood {r['understood']} (refused above {distance_text(threshold, task, dim)})"
        if threshold is not None
        else f"understood {r['understood']} (planner.refusal off)"
    )
    print(
        f"instruction {r['instruction']!r}: goal ({goal}), predicted distance "
        f"{distance_text(r['predicted_distance'], task, dim)}, {verdict}, "
        + (
            "reached it"
            if r["success"]
            else "did not get there"
            if r["understood"]
            else "the arm held its position"
        )
        + (f"; video: {r['video']}" if r.get("video") else "")
    )
    return 0


def _cmd_zoo_add(args, argv) -> int:
    """goalmap zoo-add: a run's policy scored and entered in the zoo."""
    from torchrl_goalmap.config import load_recipe
    from torchrl_goalmap.workflows.zoo import add_to_zoo

    run_dir = Path(args.run_dir)
    recipe = load_recipe(run_dir / "recipe.yaml")
    entry = add_to_zoo(
        run_dir / "policy.pt",
        recipe.env,
        episodes=args.episodes,
        command=args.train_command,
    )
    print(json.dumps({recipe.env.task: entry}))
    return 0


# recipe keys that only stage 2's training reads: with policy.source=zoo nothing trains
TRAINING_ONLY_KEYS = (
    "loss.",
    "optim.",
    "buffer.",
    "exploration.",
    "collector.",
    "checkpoint.",
    "evaluation.every_frames",
    "evaluation.train_episodes",
    "evaluation.goal_pairs_episodes",
    "policy.num_cells",
    "policy.critic_norm",
    "policy.grasped_start",
    "policy.actor",
    "policy.critic",
    "policy.init_from",
)


def _key_of(override: str) -> str:
    return override.split("=", 1)[0].strip()


def _cmd_run_stages(args, argv) -> int:
    """train-policy, train-distance, evaluate and run: stages of one run directory."""
    from torchrl_goalmap.config import load_recipe
    from torchrl_goalmap.envs import as_task, check_task_id
    from torchrl_goalmap.run_files import SUMMARY_FILE
    from torchrl_goalmap.workflows import run
    from torchrl_goalmap.workflows.train import load_instructions

    recipe = load_recipe(args.recipe, args.overrides)
    check_task_id(recipe.env.task, recipe.env.gym_packages)
    if getattr(args, "video", None):
        check_video_path(args.video)
    task = as_task(recipe.env)  # described once, handed to every stage
    # Validate the demonstrations before any training time is spent (policy training alone
    # reads none: a task without any trains its policy all the same).
    if args.command != "train-policy" or demonstrations_given(recipe):
        load_instructions(recipe, task=task)
    if args.command in ("train-distance", "evaluate") and not (
        args.out and Path(args.out).is_dir()
    ):
        given = f"--out {args.out!r} is no directory" if args.out else "no --out given"
        raise ConfigError(
            f"goalmap {args.command} reads a run directory: {given}; train one with "
            "'goalmap train-policy RECIPE --out DIR' (or 'goalmap run') first"
        )
    resume = getattr(args, "resume", False)
    trains = args.command in ("train-policy", "run") and recipe.policy.source == "train"
    out = args.out or _default_out(args.recipe)
    copies_zoo = args.command in ("train-policy", "run") and recipe.policy.source == "zoo"
    unread = [o for o in args.overrides if _key_of(o).startswith(TRAINING_ONLY_KEYS)]
    # the zoo's policy is copied as it was trained: a training override would go unread
    if copies_zoo and unread:
        raise ConfigError(
            f"recipe override {unread[0]!r} is read only when stage 2 trains, and "
            f"policy.source is 'zoo': the zoo's {recipe.env.task} policy is copied and nothing "
            f"trains; valid: add policy.source=train to train with it, or leave it out"
        )
    with run.opened_run_dir(recipe, out, resume, trains=trains, copies_zoo=copies_zoo) as run_dir:
        if args.command in ("train-policy", "run"):
            trained = run.stage_train_policy(recipe, run_dir, resume=args.resume, task=task)
            print(json.dumps({"train_policy": trained}))
        if args.command in ("train-distance", "run"):
            print(json.dumps({"train_distance": run.stage_train_distance(recipe, run_dir, task)}))
        if args.command in ("evaluate", "run"):
            head_dir = getattr(args, "distance_from", None)
            video = getattr(args, "video", None)
            if video:
                os.environ.setdefault("MUJOCO_GL", "egl")
            summary = run.stage_evaluate(
                recipe, run_dir, Path(head_dir) if head_dir else None, video=video, task=task
            )
            _print_summary(summary, task.goal_dim)
            if video:
                print(f"video: {video}")
            print(f"summary: {run_dir / SUMMARY_FILE}")
    return 0


# each subcommand: a function of its parsed arguments (and the command line, for the records)
HANDLERS = {
    "train-language-prior": _cmd_train_language_prior,
    "keys": _cmd_keys,
    "task": _cmd_task,
    "evaluate-zoo": _cmd_evaluate_zoo,
    "baseline": _cmd_baseline,
    "adapt": _cmd_adapt,
    "follow": _cmd_follow,
    "zoo-add": _cmd_zoo_add,
    "train-policy": _cmd_run_stages,
    "train-distance": _cmd_run_stages,
    "evaluate": _cmd_run_stages,
    "run": _cmd_run_stages,
}


def _main(argv) -> int:
    parser = _parser()
    args, extra = parser.parse_known_args(argv)
    # overrides may also follow the options (… RECIPE --resume key=value)
    if extra and (not hasattr(args, "overrides") or any(e.startswith("-") for e in extra)):
        parser.error(f"unrecognized arguments: {' '.join(extra)}")
    if extra:
        args.overrides += extra
    return HANDLERS[args.command](args, argv)


def main(argv=None) -> int:
    # TorchRL's INFO lines (a storage's size, in colour) are not the command's output; its
    # level is read from the environment when torchrl is first imported (workers inherit it)
    os.environ.setdefault("RL_LOGGING_LEVEL", "WARNING")
    logging.getLogger("torchrl").setLevel(os.environ["RL_LOGGING_LEVEL"])
    try:
        return _main(sys.argv[1:] if argv is None else argv)
    except GoalmapError as err:
        print(f"goalmap: error: {err}", file=sys.stderr)
        return 2
    except TrainingStopped as stop:
        saved = "checkpoint written" if stop.checkpointed else "no run directory, nothing saved"
        resume = f"; resume with: {resume_command(sys.argv[1:] if argv is None else argv)}"
        print(
            f"goalmap: stopped by signal {stop.signum} at {stop.at}, {saved}"
            + (resume if stop.checkpointed else ""),
            file=sys.stderr,
        )
        return 128 + stop.signum
    except RunFailed as fail:
        print(failure_message(fail, sys.argv[1:] if argv is None else argv), file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("goalmap: interrupted", file=sys.stderr)
        return 130


def resume_command(argv) -> str:
    """The command line that resumes this one, quoted for a shell."""
    args = list(argv) + ([] if "--resume" in argv else ["--resume"])
    return shlex.join(["goalmap", *args])


def failure_message(fail: RunFailed, argv) -> str:
    """The user's own error (where there is one), then one line: what failed where, what was
    kept, the last checkpoint, and the command that resumes from it."""
    if fail.checkpoint is not None:
        path, steps = fail.checkpoint
        kept = f"last checkpoint {path!r} at {steps} env steps; resume with: {resume_command(argv)}"
    else:
        kept = "no checkpoint yet (none was due, or checkpoint.every_frames=0 or no --out)"
    note = f"; {fail.note}" if fail.note else ""
    line = f"goalmap: {fail.what} {fail.where}{note}; {kept}"
    return f"{fail.report}\n{line}" if fail.report else line


if __name__ == "__main__":
    sys.exit(main())
