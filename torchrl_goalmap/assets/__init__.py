"""Files bundled with the package: demonstration sets, the spatial-language prior and the zoo.

``zoo/index.json`` records, per task, the policy file, the deterministic success it was recorded
at (over how many episodes), the env steps it was trained for, and the command that trained it;
an entry of a task beyond Fetch also stores the recipe's ``env`` section it was trained and is
evaluated in (``zoo_env``: its kwargs, episode length, success key). Zoo files hold actor
weights and normaliser statistics only and load with ``weights_only=True``.
"""

from __future__ import annotations

import json
from pathlib import Path

from torchrl_goalmap.errors import CheckpointError

ASSETS_DIR = Path(__file__).parent
DEMOS_DIR = ASSETS_DIR / "demonstrations"
ZOO_DIR = ASSETS_DIR / "zoo"
ZOO_INDEX = ZOO_DIR / "index.json"
DEFAULT_PRIOR_FILE = ZOO_DIR / "spatial_language_prior.pt"


def zoo_index() -> dict:
    return json.loads(ZOO_INDEX.read_text()) if ZOO_INDEX.exists() else {}


def zoo_path(task: str) -> Path:
    """The zoo's policy file for ``task``; a task without one is a ``CheckpointError``."""
    entry = zoo_index().get(task)
    if entry is None:
        available = ", ".join(zoo_index()) or "none"
        raise CheckpointError(
            f"no zoo policy for {task!r}; the zoo has: {available} "
            f"(train one with policy.source=train)"
        )
    return ZOO_DIR / entry["file"]


def zoo_entry(task: str) -> dict:
    """The index entry of ``task`` (file, recorded success, env steps, training command)."""
    zoo_path(task)
    return zoo_index()[task]


def zoo_env(task: str):
    """What a zoo policy acts in: its entry's ``env`` section (an ``EnvConfig``), or the task
    id for an entry without one (the Fetch tasks, made as registered)."""
    from torchrl_goalmap.config import env_section

    section = zoo_entry(task).get("env")
    return env_section(section) if section else task


def zoo_goal_pairs_path(task: str) -> Path:
    """The (asked goal, reached goal) pairs recorded with the zoo's policy for ``task``."""
    zoo_path(task)
    name = zoo_index()[task].get("goal_pairs")
    if not name:
        raise CheckpointError(f"the zoo policy for {task!r} has no goal-reaching pairs stored")
    return ZOO_DIR / name
