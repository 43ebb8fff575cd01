"""The goal-conditioned critic Q(observation, goal, action) → state_action_value."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey
from torch import nn
from torchrl.modules import MLP

from torchrl_goalmap import keys
from torchrl_goalmap.modules.normalizer import GoalObsNormalizer
from torchrl_goalmap.modules.precision import mlp_forward


class _CriticNet(nn.Module):
    def __init__(
        self, obs_dim, goal_dim, action_dim, action_scale, normalizer, num_cells, net=None
    ):
        super().__init__()
        self.mlp = (
            net
            if net is not None
            else MLP(
                in_features=obs_dim + goal_dim + action_dim,
                out_features=1,
                num_cells=list(num_cells),
                activation_class=nn.ReLU,
                # In place: no new tensor per hidden layer (1-3 % of an update: plain PyTorch with
                # and without it in benchmarks/throughput.py); the next layer reads the output only.
                activation_kwargs={"inplace": True},
            )
        )
        self.register_buffer("action_scale", action_scale)
        self.normalizer = normalizer  # plain attribute: see normalizer.py

    def forward(self, observation, goal, action) -> torch.Tensor:
        x = torch.cat([self.normalizer.observation(observation), self.normalizer.goal(goal)], -1)
        return self.from_input(x, action)

    def from_input(
        self, x: torch.Tensor, action: torch.Tensor, hidden_dtype: torch.dtype | None = None
    ) -> torch.Tensor:
        """Q from the normalised (observation, goal) ``x`` (``_ActorNet.input``) and the action;
        ``hidden_dtype``: see ``precision.py``."""
        return mlp_forward(self.mlp, torch.cat([x, action / self.action_scale], -1), hidden_dtype)


class GoalConditionedCritic(TensorDictModule):
    """(``observation``, ``goal``, ``action``) → ``state_action_value`` of shape ``(..., 1)``.

    Shares the actor's normaliser; actions are scaled to [-1, 1] by the action spec's bound.
    ``net``: a network of one's own on the normalised, concatenated (observation, goal, action
    in [-1, 1]) returning Q of shape ``(..., 1)`` (``policy.critic``'s factories make one);
    ``None``: an MLP of ``num_cells``.
    """

    def __init__(
        self,
        action_spec,
        obs_dim: int,
        goal_dim: int,
        normalizer: GoalObsNormalizer,
        num_cells: Sequence[int] = (256, 256, 256),
        in_keys: Sequence[NestedKey] = (keys.OBSERVATION, keys.GOAL, keys.ACTION),
        out_keys: Sequence[NestedKey] = (keys.STATE_ACTION_VALUE,),
        net: nn.Module | None = None,
    ):
        high = torch.as_tensor(action_spec.space.high, dtype=torch.float32).reshape(-1)
        module = _CriticNet(
            obs_dim, goal_dim, high.numel(), high.abs().clamp_min(1e-6), normalizer, num_cells, net
        )
        super().__init__(module, in_keys=list(in_keys), out_keys=list(out_keys))
