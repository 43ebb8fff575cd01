"""The checkpoint zoo's use cases: evaluate its policies, and add a trained one to it.

Where the zoo's files are and what its index records: :mod:`torchrl_goalmap.assets`.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

from torchrl_goalmap.assets import ZOO_DIR, ZOO_INDEX, zoo_env, zoo_index, zoo_path
from torchrl_goalmap.collectors.episodes import episode_metrics, run_episodes
from torchrl_goalmap.config import EnvConfig
from torchrl_goalmap.envs import as_task, make_env
from torchrl_goalmap.modules.agent import GoalAgent, load_policy, policy_action_frame, save_policy
from torchrl_goalmap.run_files import GOAL_PAIRS_FILE
from torchrl_goalmap.tasks import TASKS


def load_zoo_policy(task: str, env) -> tuple[GoalAgent, dict]:
    return load_policy(zoo_path(task), env, task)


def evaluate_policy_file(path, task: str | EnvConfig, episodes: int, seed: int = 12345) -> dict:
    """Deterministic success of a policy file on ``episodes`` fresh true goals of ``task`` (an
    id, or the ``env`` section it was trained in)."""
    env = make_env(task, seed=seed, action_frame=policy_action_frame(path))
    agent, _ = load_policy(path, env, as_task(task).id)
    metrics = episode_metrics(run_episodes(env, agent.actor, episodes))
    env.close()
    return metrics


def add_to_zoo(
    policy_file: str | Path,
    task: str | EnvConfig,
    *,
    episodes: int,
    command: str,
    seed: int = 12345,
) -> dict:
    """Evaluates a trained policy and stores its actor + normaliser in the zoo with the figure.
    ``task``: the recipe's ``env`` section it was trained in (stored with a task beyond Fetch,
    whose kwargs and episode length the evaluation needs), or a Fetch id."""
    section = task if isinstance(task, EnvConfig) else None
    task = as_task(task).id
    env = make_env(section or task, seed=seed, action_frame=policy_action_frame(policy_file))
    agent, info = load_policy(policy_file, env, task)
    metrics = episode_metrics(run_episodes(env, agent.actor, episodes))
    env.close()
    ZOO_DIR.mkdir(exist_ok=True)
    name = f"{task}.pt"
    tmp = ZOO_DIR / (name + ".new")
    save_policy(agent, tmp, task=task, num_cells=agent.actor.num_cells, with_critic=False, **info)
    shutil.move(tmp, ZOO_DIR / name)
    pairs = Path(policy_file).parent / GOAL_PAIRS_FILE
    if pairs.exists():  # the goal-reaching data the distance head learns from travels along
        shutil.copy(pairs, ZOO_DIR / f"{task}.goal_pairs.pt")
    entry = {
        "file": name,
        "goal_pairs": f"{task}.goal_pairs.pt" if pairs.exists() else None,
        "recorded_success_rate": metrics["success_rate"],
        "recorded_episodes": episodes,
        "env_steps": info.get("env_steps"),
        "train_command": command,
        "eval_seed": seed,
    }
    if section is not None and task not in TASKS:
        entry["env"] = dataclasses.asdict(section)
    index = zoo_index()
    index[task] = entry
    ZOO_INDEX.write_text(json.dumps(index, indent=2) + "\n")
    return entry


def evaluate_zoo(tasks=None, episodes: int = 100, seed: int = 777) -> dict:
    """Success of each zoo policy on true goals next to the success it was recorded at."""
    index = zoo_index()
    tasks = list(tasks or index)
    out = {}
    for task in tasks:
        metrics = evaluate_policy_file(zoo_path(task), zoo_env(task), episodes, seed)
        out[task] = {
            "success_rate": metrics["success_rate"],
            "episodes": metrics["episodes"],
            "recorded_success_rate": index[task]["recorded_success_rate"],
        }
    return out
