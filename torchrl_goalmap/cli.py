"""``goalmap``: the command line.

    goalmap train-policy   RECIPE [--out DIR] [key=value ...]
    goalmap train-distance RECIPE [--out DIR] [key=value ...]
    goalmap evaluate       RECIPE [--out DIR] [key=value ...]
    goalmap run            RECIPE [--out DIR] [key=value ...]   (all three in turn)
    goalmap keys                                                (every recipe key, documented)

Bad input (recipe, demonstrations, task, checkpoint) prints one line and exits with status 2.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from torchrl_goalmap.errors import GoalmapError

COMMANDS = ("train-policy", "train-distance", "evaluate", "run")


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="goalmap", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    for name in COMMANDS:
        p = sub.add_parser(name)
        p.add_argument("recipe", help="recipe YAML file (see recipes/)")
        p.add_argument("overrides", nargs="*", help="section.key=value overrides")
        p.add_argument("--out", default=None, help="run directory (default: runs/<recipe>-<time>)")
    sub.add_parser("keys", help="list every recipe key with its default and documentation")
    return parser


def _default_out(recipe_path: str) -> Path:
    return Path("runs") / f"{Path(recipe_path).stem}-{time.strftime('%Y%m%d-%H%M%S')}"


def _print_summary(summary: dict) -> None:
    print(
        f"{summary['task']}: pipeline success {summary['success_rate']:.3f}, "
        f"oracle success {summary['oracle_success_rate']:.3f}, "
        f"goal error {summary['goal_error_m'] * 1000:.1f} mm over {summary['episodes']} episodes "
        f"({summary['env_steps']} policy env steps, {summary['wall_time_s']:.0f} s)"
    )


def _main(argv) -> int:
    args = _parser().parse_args(argv)
    if args.command == "keys":
        from torchrl_goalmap.config import describe_keys

        print("\n".join(describe_keys()))
        return 0
    from torchrl_goalmap import workflows
    from torchrl_goalmap.config import load_recipe
    from torchrl_goalmap.envs import check_task
    from torchrl_goalmap.instructions import load_demonstrations

    recipe = load_recipe(args.recipe, args.overrides)
    check_task(recipe.env.task)
    # Validate the demonstrations before any training time is spent.
    load_demonstrations(recipe.instructions.demonstrations)
    run_dir = workflows.prepare_run_dir(recipe, args.out or _default_out(args.recipe))
    if args.command in ("train-policy", "run"):
        print(json.dumps({"train_policy": workflows.stage_train_policy(recipe, run_dir)}))
    if args.command in ("train-distance", "run"):
        print(json.dumps({"train_distance": workflows.stage_train_distance(recipe, run_dir)}))
    if args.command in ("evaluate", "run"):
        _print_summary(workflows.stage_evaluate(recipe, run_dir))
        print(f"summary: {run_dir / workflows.SUMMARY_FILE}")
    return 0


def main(argv=None) -> int:
    try:
        return _main(sys.argv[1:] if argv is None else argv)
    except GoalmapError as err:
        print(f"goalmap: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("goalmap: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
