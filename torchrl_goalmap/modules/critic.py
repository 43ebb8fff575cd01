"""The goal-conditioned critic Q(observation, goal, action) → state_action_value: one value, or
TQC's return quantiles; its hidden layers optionally normalised (``policy.critic_norm``)."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey
from torch import nn
from torchrl.modules import MLP, BatchRenorm1d

from torchrl_goalmap import keys
from torchrl_goalmap.modules.normalizer import GoalObsNormalizer
from torchrl_goalmap.modules.precision import mlp_forward

# ``policy.critic_norm``: a normalisation after each hidden layer's Linear (before its ReLU).
# LayerNorm bounds the features a high replay ratio drives up; batch renormalisation is CrossQ's,
# which needs no target network because the critic sees current and next states in one batch.
CRITIC_NORMS = {
    "none": None,
    "layer": lambda width, device=None: nn.LayerNorm(width, device=device),
    "batch": lambda width, device=None: BatchRenorm1d(width).to(device),
}


def critic_mlp(in_features: int, outputs: int, num_cells, norm: str = "none") -> MLP:
    """The library's critic MLP: ReLU hidden layers of ``num_cells``, ``norm`` after each."""
    make_norm = CRITIC_NORMS[norm]
    return MLP(
        in_features=in_features,
        out_features=outputs,
        num_cells=list(num_cells),
        activation_class=nn.ReLU,
        # In place: no new tensor per hidden layer (1-3 % of an update: plain PyTorch with and
        # without it in benchmarks/throughput.py); the next layer reads the output only.
        activation_kwargs={"inplace": True},
        norm_class=None if make_norm is None else make_norm,
        norm_kwargs=None if make_norm is None else [{"width": w} for w in num_cells],
    )


class _CriticNet(nn.Module):
    def __init__(
        self,
        obs_dim,
        goal_dim,
        action_dim,
        action_scale,
        normalizer,
        num_cells,
        net=None,
        outputs: int = 1,
        norm: str = "none",
    ):
        super().__init__()
        self.mlp = (
            net
            if net is not None
            else critic_mlp(obs_dim + goal_dim + action_dim, outputs, num_cells, norm)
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
    in [-1, 1]) returning Q of shape ``(..., outputs)`` (``policy.critic``'s factories make one);
    ``None``: an MLP of ``num_cells``, its hidden layers normalised by ``norm``
    (:data:`CRITIC_NORMS`). ``outputs``: 1, or the return quantiles of a TQC critic.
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
        outputs: int = 1,
        norm: str = "none",
    ):
        high = torch.as_tensor(action_spec.space.high, dtype=torch.float32).reshape(-1)
        module = _CriticNet(
            obs_dim,
            goal_dim,
            high.numel(),
            high.abs().clamp_min(1e-6),
            normalizer,
            num_cells,
            net,
            outputs,
            norm,
        )
        super().__init__(module, in_keys=list(in_keys), out_keys=list(out_keys))
        self.outputs, self.norm = outputs, norm
