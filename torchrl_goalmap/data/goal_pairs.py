"""The policy's goal-reaching data: per episode, the goal it was asked for (g) and the goal it
reached at the end (g′). The distance head learns from these pairs (no new env interaction)."""

from __future__ import annotations

import torch
from tensordict import TensorDict

from torchrl_goalmap import checkpoint, keys
from torchrl_goalmap.errors import CheckpointError


def goal_pairs(rollouts: list[TensorDict]) -> TensorDict:
    """(g, g′) per episode: the goal the policy was asked for and the goal it reached at the end."""
    asked = torch.stack([td[keys.GOAL][0] for td in rollouts])
    reached = torch.stack([td["next", keys.ACHIEVED_GOAL][-1] for td in rollouts])
    return TensorDict({"asked_goal": asked, "reached_goal": reached}, batch_size=[len(rollouts)])


def save_goal_pairs(pairs: TensorDict, path) -> None:
    torch.save(pairs.to_dict(), path)


def load_goal_pairs(path) -> TensorDict:
    """The (asked, reached) goal pairs of ``save_goal_pairs``; a bad file is a ``CheckpointError``."""
    data = checkpoint.read(path, "goal pairs")
    found = sorted(data) if isinstance(data, dict) else type(data).__name__
    if not isinstance(data, dict) or not {"asked_goal", "reached_goal"} <= set(data):
        raise CheckpointError(
            f"goal pairs {str(path)!r} hold {found}; expected 'asked_goal' and 'reached_goal'"
        )
    asked, reached = data["asked_goal"], data["reached_goal"]
    if asked.ndim != 2 or asked.shape != reached.shape:
        raise CheckpointError(
            f"goal pairs {str(path)!r}: asked_goal {tuple(asked.shape)} and reached_goal "
            f"{tuple(reached.shape)} must both be [pairs, goal_dim]"
        )
    return TensorDict(data, batch_size=[asked.shape[0]])
