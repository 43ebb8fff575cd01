"""Exploration as in the HER paper: Gaussian noise on the action, and with probability
``random_eps`` a uniformly random action instead. Inactive under deterministic exploration."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs.utils import ExplorationType, exploration_type

from torchrl_goalmap import keys


class GaussianEpsilonNoise(TensorDictModuleBase):
    """``a ← clip(a + N(0, (noise_std·a_max)²))``, then with prob. ``random_eps`` ``a ~ U(low, high)``."""

    def __init__(
        self, action_spec, noise_std: float = 0.2, random_eps: float = 0.3, action_key=keys.ACTION
    ):
        super().__init__()
        self.in_keys = self.out_keys = [action_key]
        self.register_buffer("low", torch.as_tensor(action_spec.space.low, dtype=torch.float32))
        self.register_buffer("high", torch.as_tensor(action_spec.space.high, dtype=torch.float32))
        self.noise_std, self.random_eps, self.action_key = noise_std, random_eps, action_key

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        if exploration_type() in (
            ExplorationType.DETERMINISTIC,
            ExplorationType.MODE,
            ExplorationType.MEAN,
        ):
            return td
        action = td.get(self.action_key)
        half = (self.high - self.low) / 2
        noisy = action + self.noise_std * half * torch.randn_like(action)
        noisy = torch.maximum(torch.minimum(noisy, self.high), self.low)
        uniform = self.low + (self.high - self.low) * torch.rand_like(action)
        pick = torch.rand(action.shape[:-1] + (1,), device=action.device) < self.random_eps
        td.set(self.action_key, torch.where(pick, uniform, noisy))
        return td
