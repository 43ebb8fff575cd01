"""The goal-conditioned actors, bounded to the action spec: deterministic π(observation, goal) →
action (DDPG, TD3) and stochastic, a tanh-squashed Gaussian over actions (SAC, TQC, CrossQ, REDQ).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict.nn import NormalParamExtractor, TensorDictModule
from tensordict.utils import NestedKey
from torch import nn
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal

from torchrl_goalmap import keys
from torchrl_goalmap.modules.normalizer import GoalObsNormalizer, NormalizerSnapshot
from torchrl_goalmap.modules.precision import mlp_forward


def action_bounds(action_spec) -> tuple[torch.Tensor, torch.Tensor]:
    """The action box's corners, flat float32 tensors."""
    low = torch.as_tensor(action_spec.space.low, dtype=torch.float32).reshape(-1)
    return low, torch.as_tensor(action_spec.space.high, dtype=torch.float32).reshape(-1)


class _ActorNet(nn.Module):
    def __init__(
        self,
        obs_dim,
        goal_dim,
        action_low,
        action_high,
        normalizer,
        num_cells,
        mlp: nn.Module | None = None,
        squash: bool = True,
    ):
        super().__init__()
        self.squash = squash
        self.mlp = (
            mlp
            if mlp is not None
            else MLP(
                in_features=obs_dim + goal_dim,
                out_features=action_low.numel(),
                num_cells=list(num_cells),
                activation_class=nn.ReLU,
                # In place: no new tensor per hidden layer (1-3 % of an update: plain PyTorch with
                # and without it in benchmarks/throughput.py); the next layer reads the output only.
                activation_kwargs={"inplace": True},
            )
        )
        # Constants of the action box, not learned; harmless in the target copy.
        self.register_buffer("action_scale", (action_high - action_low) / 2)
        self.register_buffer("action_bias", (action_high + action_low) / 2)
        # A plain GoalObsNormalizer stays a plain attribute, out of the parameters (normalizer.py);
        # a NormalizerSnapshot (an nn.Module) registers as a submodule, for collection workers.
        self.normalizer = normalizer

    def forward(self, observation: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        return self.from_input(self.input(observation, goal))

    def input(self, observation: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        """The normalised (observation, goal) the MLP reads; the critic reads the same."""
        return torch.cat([self.normalizer.observation(observation), self.normalizer.goal(goal)], -1)

    def from_input(self, x: torch.Tensor, hidden_dtype: torch.dtype | None = None) -> torch.Tensor:
        """The action from the normalised input ``x``; ``hidden_dtype``: see ``precision.py``."""
        out = mlp_forward(self.mlp, x, hidden_dtype)
        return (torch.tanh(out) if self.squash else out) * self.action_scale + self.action_bias


class GoalConditionedActor(TensorDictModule):
    """(``observation``, ``goal``) → ``action`` ∈ [low, high] of the action spec.

    Args:
        action_spec: the env's action spec (its ``space.low``/``space.high`` bound the output).
        obs_dim, goal_dim: input sizes.
        normalizer: shared observation/goal normaliser (statistics outside the parameters).
        num_cells: hidden layer widths (HER paper: 3 × 256).
        in_keys, out_keys: override the glossary's keys.
        mlp: share an existing MLP instead of creating one (see :meth:`collection_copy`).
        net: a network of one's own on the normalised, concatenated (observation, goal), whose
            outputs are actions in [-1, 1] (``policy.actor``'s factories make one); the actor
            scales them to the action box. ``None``: an MLP of ``num_cells`` squashed by tanh.

    Example:
        >>> actor = GoalConditionedActor(env.action_spec, 10, 3, GoalObsNormalizer(10, 3))
        >>> actor(env.reset())["action"].shape
        torch.Size([4])
    """

    def __init__(
        self,
        action_spec,
        obs_dim: int,
        goal_dim: int,
        normalizer: GoalObsNormalizer | NormalizerSnapshot,
        num_cells: Sequence[int] = (256, 256, 256),
        in_keys: Sequence[NestedKey] = (keys.OBSERVATION, keys.GOAL),
        out_keys: Sequence[NestedKey] = (keys.ACTION,),
        mlp: nn.Module | None = None,
        net: nn.Module | None = None,
    ):
        low, high = action_bounds(action_spec)
        module = _ActorNet(
            obs_dim,
            goal_dim,
            low,
            high,
            normalizer,
            num_cells,
            mlp if net is None else net,
            squash=net is None,
        )
        super().__init__(module, in_keys=list(in_keys), out_keys=list(out_keys))
        self.action_spec = action_spec
        self._dims = (obs_dim, goal_dim, tuple(num_cells))

    @property
    def num_cells(self) -> tuple[int, ...]:
        return self._dims[2]

    def collection_copy(self, snapshot: NormalizerSnapshot) -> GoalConditionedActor:
        """An actor sharing this one's MLP but normalising with ``snapshot``: what a multi-process
        collector can ship to its workers, normaliser statistics included."""
        obs_dim, goal_dim, num_cells = self._dims
        return GoalConditionedActor(
            self.action_spec,
            obs_dim,
            goal_dim,
            snapshot,
            num_cells,
            self.in_keys,
            self.out_keys,
            mlp=self.module.mlp if self.module.squash else None,
            net=None if self.module.squash else self.module.mlp,
        )


class _GaussianNet(nn.Module):
    """(observation, goal) → (loc, scale) of the Gaussian a ``TanhNormal`` squashes into the
    action box: the network's ``2 · action_dim`` outputs split, the scale made positive."""

    def __init__(self, obs_dim, goal_dim, action_dim, normalizer, num_cells, mlp=None):
        super().__init__()
        self.mlp = (
            mlp
            if mlp is not None
            else MLP(
                in_features=obs_dim + goal_dim,
                out_features=2 * action_dim,
                num_cells=list(num_cells),
                activation_class=nn.ReLU,
                activation_kwargs={"inplace": True},
            )
        )
        self.split = NormalParamExtractor()
        self.normalizer = normalizer  # plain attribute: see normalizer.py

    input = _ActorNet.input

    def forward(self, observation: torch.Tensor, goal: torch.Tensor):
        return self.split(self.mlp(self.input(observation, goal)))


class StochasticGoalActor(ProbabilisticActor):
    """(``observation``, ``goal``) → ``action`` drawn from a tanh-squashed Gaussian over the
    action box: the actor of the entropy-regularised losses (``loss.kind`` sac, tqc, crossq,
    redq). Collection samples it; deterministic episodes (evaluation, the pipeline) act with its
    mode, so it chains behind the planner as the deterministic actor does.

    ``net``: a network of one's own on the normalised, concatenated (observation, goal) with
    ``2 · action_dim`` outputs, the Gaussian's location and pre-softplus scale (``policy.actor``'s
    factories make one). Other arguments as :class:`GoalConditionedActor`'s.
    """

    def __init__(
        self,
        action_spec,
        obs_dim: int,
        goal_dim: int,
        normalizer: GoalObsNormalizer | NormalizerSnapshot,
        num_cells: Sequence[int] = (256, 256, 256),
        in_keys: Sequence[NestedKey] = (keys.OBSERVATION, keys.GOAL),
        out_keys: Sequence[NestedKey] = (keys.ACTION,),
        net: nn.Module | None = None,
    ):
        low, high = action_bounds(action_spec)
        params = TensorDictModule(
            _GaussianNet(obs_dim, goal_dim, low.numel(), normalizer, num_cells, net),
            in_keys=list(in_keys),
            out_keys=["loc", "scale"],
        )
        super().__init__(
            params,
            in_keys=["loc", "scale"],
            out_keys=list(out_keys),
            spec=action_spec,
            distribution_class=TanhNormal,
            distribution_kwargs={"low": low, "high": high},
        )
        self.action_spec = action_spec
        self._dims = (obs_dim, goal_dim, tuple(num_cells))
        self._keys = (list(in_keys), list(out_keys))

    @property
    def num_cells(self) -> tuple[int, ...]:
        return self._dims[2]

    def collection_copy(self, snapshot: NormalizerSnapshot) -> StochasticGoalActor:
        """An actor sharing this one's network but normalising with ``snapshot`` (as
        :meth:`GoalConditionedActor.collection_copy`)."""
        obs_dim, goal_dim, num_cells = self._dims
        return StochasticGoalActor(
            self.action_spec,
            obs_dim,
            goal_dim,
            snapshot,
            num_cells,
            *self._keys,
            net=self.module[0].module.mlp,
        )
