"""A user's own networks, named in recipes by import path (``user_parts:actor``)."""

from torch import nn


def actor(obs_dim: int, goal_dim: int, action_dim: int) -> nn.Module:
    """(observation, goal) normalised and concatenated -> actions in [-1, 1]."""
    return nn.Sequential(
        nn.Linear(obs_dim + goal_dim, 24), nn.ELU(), nn.Linear(24, action_dim), nn.Tanh()
    )


def critic(obs_dim: int, goal_dim: int, action_dim: int) -> nn.Module:
    """(observation, goal, action) -> Q of shape (n, 1)."""
    return nn.Sequential(nn.Linear(obs_dim + goal_dim + action_dim, 24), nn.ELU(), nn.Linear(24, 1))


def not_a_module(obs_dim: int, goal_dim: int, action_dim: int):
    return "a string"


def wrong_shape(obs_dim: int, goal_dim: int, action_dim: int) -> nn.Module:
    return nn.Linear(obs_dim + goal_dim, action_dim + 1)
