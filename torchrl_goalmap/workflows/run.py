"""The three stages a run directory goes through, each reading what the previous one wrote
(file names: :mod:`torchrl_goalmap.run_files`)."""

from __future__ import annotations

import atexit
import dataclasses
import json
import os
import shutil
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import yaml

from torchrl_goalmap.assets import zoo_entry, zoo_goal_pairs_path, zoo_index, zoo_path
from torchrl_goalmap.config import Recipe, recipe_to_dict
from torchrl_goalmap.envs import GoalTask
from torchrl_goalmap.errors import CheckpointError, ConfigError, GoalmapError
from torchrl_goalmap.modules.agent import check_action_frame, policy_info
from torchrl_goalmap.modules.distance_head import load_distance_head, save_distance_head
from torchrl_goalmap.record import log_video, make_logger, write_result, write_video
from torchrl_goalmap.run_files import (
    CHECKPOINT_DIR,
    DISTANCE_FILE,
    GOAL_PAIRS_FILE,
    LOCK_FILE,
    METRICS_DIR,
    POLICY_FILE,
    RECIPE_FILE,
    STAGES_FILE,
    SUMMARY_FILE,
)
from torchrl_goalmap.seeding import seed_everything
from torchrl_goalmap.training.policy import check_resume_seed
from torchrl_goalmap.workflows.common import (
    check_head_instructions,
    fit_distance_head,
    plan_and_follow,
)
from torchrl_goalmap.workflows.defaults import task_of
from torchrl_goalmap.workflows.train import load_instructions, train_policy


def prepare_run_dir(recipe: Recipe, run_dir: str | Path) -> Path:
    """Creates (or reopens) ``run_dir``, takes its lock for this process, writes the recipe."""
    run_dir = Path(run_dir)
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ConfigError(f"--out {str(run_dir)!r} cannot be created ({err.strerror})") from None
    lock_run_dir(run_dir)
    (run_dir / RECIPE_FILE).write_text(yaml.safe_dump(recipe_to_dict(recipe), sort_keys=False))
    return run_dir


# What a training run leaves that a second one from scratch would mix with its own: metrics
# appended to, an earlier policy's goal pairs kept beside a new policy.
TRAINING_OUTPUTS = (POLICY_FILE, GOAL_PAIRS_FILE, CHECKPOINT_DIR, METRICS_DIR)


@contextmanager
def opened_run_dir(
    recipe: Recipe,
    run_dir: str | Path,
    resume: bool = False,
    trains: bool = False,
    copies_zoo: bool = False,
):
    """:func:`prepare_run_dir` for one command; where the command then refuses its input (a
    ``GoalmapError``) before writing anything else, the directory is left as it was found: its
    previous ``recipe.yaml`` back, or a directory this call created removed. ``resume``: the
    seed is checked against the run's checkpoints first, before its recipe is rewritten.
    ``trains``: the command trains from scratch, and a directory holding an earlier training
    run is refused (one line, nothing in it touched). ``copies_zoo``: the command puts the zoo's
    policy in the directory (``policy.source: zoo``), which is refused where it holds a policy
    trained there."""
    run_dir = Path(run_dir)
    if copies_zoo:
        check_no_trained_policy(run_dir, recipe.env.task)
    if resume:
        check_resume_seed(run_dir, recipe.seed)
        say_changed_keys(run_dir, recipe)
    elif trains:
        earlier = [name for name in TRAINING_OUTPUTS if (run_dir / name).exists()]
        if earlier:
            raise ConfigError(
                f"--out {str(run_dir)!r} holds an earlier run ({', '.join(earlier)}); "
                f"--resume continues it, a new --out starts another (nothing in it was changed)"
            )
    existed = run_dir.exists()
    recipe_file = run_dir / RECIPE_FILE
    before = recipe_file.read_bytes() if recipe_file.is_file() else None
    start = time.time()
    path = prepare_run_dir(recipe, run_dir)
    try:
        yield path
    except GoalmapError:
        ours = {recipe_file, run_dir / LOCK_FILE}
        written = [
            f
            for f in run_dir.rglob("*")
            if f not in ours and f.is_file() and f.stat().st_mtime >= start
        ]
        if not written:  # refused before anything else was written: nothing to keep
            if before is not None:
                recipe_file.write_bytes(before)
            else:
                recipe_file.unlink(missing_ok=True)
            if not existed:  # everything in it is this command's, and nothing was written
                shutil.rmtree(run_dir, ignore_errors=True)
        raise


# what a resume is for: going on further
EXTENDING_KEYS = ("collector.total_frames",)


def say_changed_keys(run_dir: Path, recipe: Recipe) -> None:
    """On ``--resume``, one line naming the recipe keys that differ from the run's own
    ``recipe.yaml`` (besides how far to train): the run goes on under the new values, which the
    run never stopped would not have had. The CLI reads the recipe and overrides given now."""
    saved = run_dir / RECIPE_FILE
    if not saved.is_file():
        return
    try:
        before = _flat(yaml.safe_load(saved.read_text()) or {})
    except yaml.YAMLError:
        return
    now = _flat(recipe_to_dict(recipe))
    changed = [
        f"{k} ({before.get(k)!r} -> {now.get(k)!r})"
        for k in sorted(set(before) | set(now))
        if before.get(k) != now.get(k) and k not in EXTENDING_KEYS
    ]
    if changed:
        print(
            f"goalmap: --resume with recipe keys that differ from {str(saved)!r}: "
            f"{', '.join(changed)}; the run's state is put back as saved and goes on under "
            f"the new values (repeat the run's overrides to continue it as it was)",
            file=sys.stderr,
        )


def _flat(tree: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in tree.items():
        if isinstance(v, dict) and k != "kwargs":
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def check_no_trained_policy(run_dir: Path, task: str) -> None:
    """A run directory whose policy was trained there (a checkpoint, or a ``policy.pt`` that is
    not the zoo's) is not overwritten by the zoo's policy: one line that says how to go on."""
    policy = run_dir / POLICY_FILE
    zoo = zoo_path(task) if task in zoo_index() else None
    trained = (run_dir / CHECKPOINT_DIR).exists() or (
        policy.is_file() and (zoo is None or policy.read_bytes() != zoo.read_bytes())
    )
    if trained:
        raise ConfigError(
            f"recipe key 'policy.source': zoo would replace the policy trained in "
            f"{str(run_dir)!r}; valid: policy.source=train with the run's own overrides to "
            f"--resume it (its recipe.yaml holds them), or a new --out (nothing was changed)"
        )


def lock_run_dir(run_dir: Path) -> None:
    """One process at a time in a run directory: a second one refuses, in one line, rather than
    interleave its checkpoints and heads with the first's. A lock whose process is gone is
    taken over; the lock goes when this process exits."""
    lock = run_dir / LOCK_FILE
    for _ in range(2):
        try:
            fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:
            try:
                pid = int(lock.read_text().strip() or 0)
            except (OSError, ValueError):
                pid = 0
            if pid == os.getpid():
                return
            if pid and _alive(pid):
                raise ConfigError(
                    f"run directory {str(run_dir)!r} is in use by process {pid}; "
                    f"wait for it or choose another --out"
                ) from None
            lock.unlink(missing_ok=True)  # its process is gone
            continue
        with os.fdopen(fd, "w") as f:
            f.write(str(os.getpid()))
        atexit.register(
            lambda: (
                lock.unlink(missing_ok=True)
                if lock.exists() and lock.read_text().strip() == str(os.getpid())
                else None
            )
        )
        return
    raise ConfigError(f"run directory {str(run_dir)!r}: cannot take its lock {str(lock)!r}")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _record_stage(run_dir: Path, name: str, **figures) -> None:
    path = run_dir / STAGES_FILE
    stages = json.loads(path.read_text()) if path.exists() else {}
    stages[name] = figures
    path.write_text(json.dumps(stages, indent=2))


def _stages(run_dir: Path) -> dict:
    path = run_dir / STAGES_FILE
    return json.loads(path.read_text()) if path.exists() else {}


def stage_train_policy(
    recipe: Recipe, run_dir: Path, resume: bool = False, task: GoalTask | None = None
) -> dict:
    """Trains the policy, or with ``policy.source: zoo`` takes the zoo's (policy and goal pairs
    copied into the run directory, so that the later stages read them as if trained here)."""
    source = recipe.policy.source
    if source == "zoo":
        check_action_frame(zoo_path(recipe.env.task), recipe.env.action_frame)
        shutil.copy(zoo_path(recipe.env.task), run_dir / POLICY_FILE)
        shutil.copy(zoo_goal_pairs_path(recipe.env.task), run_dir / GOAL_PAIRS_FILE)
        entry = zoo_entry(recipe.env.task)
        print(
            f"goalmap: policy.source is 'zoo': the zoo's {recipe.env.task} policy "
            f"({entry['env_steps']} env steps) is copied into {str(run_dir)!r}, nothing is "
            f"trained; policy.source=train trains one",
            file=sys.stderr,
        )
        figures = {
            "source": "zoo",
            "env_steps": entry["env_steps"],
            "wall_time_s": 0.0,
            "success_rate": entry["recorded_success_rate"],
            "train_command": entry["train_command"],
        }
        _record_stage(run_dir, "train_policy", **figures)
        return figures
    if source != "train":
        raise ConfigError(f"policy.source={source!r}; valid: 'train', 'zoo'")
    result = train_policy(recipe, run_dir, resume=resume, task=task)
    figures = {
        "env_steps": result.env_steps,
        "wall_time_s": result.wall_time_s,
        "success_rate": result.evals[-1]["success_rate"],
    }
    _record_stage(run_dir, "train_policy", **figures)
    return figures


def stage_train_distance(recipe: Recipe, run_dir: Path, task: GoalTask | None = None) -> dict:
    seed_everything(recipe.seed)
    task = task_of(recipe, task)
    instructions = load_instructions(recipe, task=task)
    pairs_path = run_dir / GOAL_PAIRS_FILE
    if not pairs_path.exists():
        raise CheckpointError(
            f"{str(pairs_path)!r} not found: run 'goalmap train-policy' on this run directory first"
        )
    logger = make_logger(recipe.logger.backend, run_dir, "distance", recipe.logger.project)
    result = fit_distance_head(
        recipe, instructions, pairs_path, logger=logger, progress=True, task=task
    )
    save_distance_head(result.head, run_dir / DISTANCE_FILE, task=recipe.env.task)
    figures = {
        "tuples": result.tuples,
        "final_loss": result.final_loss,
        "wall_time_s": result.wall_time_s,
        "reached_gain": result.reached_gain,
        "reached_gain_from": result.reached_gain_from,
    }
    _record_stage(run_dir, "train_distance", **figures)
    return figures


def stage_evaluate(
    recipe: Recipe,
    run_dir: Path,
    distance_from: Path | None = None,
    video: str | None = None,
    task: GoalTask | None = None,
) -> dict:
    """Pipeline and oracle on the recipe's instructions. ``distance_from``: take the distance
    head from another run directory, unchanged (a new action space retrains only the policy).
    ``video``: also render one pipeline episode per instruction (at most 8, and at most
    ``evaluation.episodes``) to this file, and to the wandb or TensorBoard logger when the recipe
    selects one."""
    start = time.perf_counter()
    seed_everything(recipe.seed)
    described, episodes = task_of(recipe, task), recipe.evaluation.episodes
    task = described.id
    if distance_from is not None:
        check_head_instructions(distance_from, recipe)
    instructions = load_instructions(recipe, task=described)
    policy_file = run_dir / POLICY_FILE
    head = load_distance_head(
        (distance_from or run_dir) / DISTANCE_FILE, instructions.embedding_dim
    )
    # the oracle: the same actor given g*, on the same instructions and seeds
    planner, metrics = plan_and_follow(
        recipe,
        instructions,
        head,
        policy_file,
        episodes,
        render_episodes=min(len(instructions), 8) if video else 0,
        task=described,
    )
    if video:
        frames = metrics.pop("frames")
        write_video(video, frames)
        logger = make_logger(recipe.logger.backend, run_dir, "evaluate", recipe.logger.project)
        log_video(logger, "eval/pipeline", frames)
    info = policy_info(policy_file)
    _record_stage(run_dir, "evaluate", wall_time_s=time.perf_counter() - start)
    stages = _stages(run_dir)
    summary = {
        "task": task,
        # what read the instructions: the demonstrations, encoder, sentence model, prior
        "instructions_section": dataclasses.asdict(recipe.instructions),
        "env_steps": info.get("env_steps"),
        "wall_time_s": sum(s.get("wall_time_s", 0.0) for s in stages.values()),
        "success_rate": metrics["success_rate"],
        "oracle_success_rate": metrics["oracle_success_rate"],
        "goal_error_m": metrics["goal_error_m"],
        "refusal_threshold": planner.refusal_threshold,
        "episodes": metrics["episodes"],
        "instructions": len(instructions),
        "stages": stages,
        "per_instruction": metrics["per_instruction"],
    }
    write_result(run_dir / SUMMARY_FILE, summary)
    return summary
