"""Exploration as in the HER paper: Gaussian noise on the action, and with probability
``random_eps`` a uniformly random action instead. Inactive under deterministic exploration."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs.utils import ExplorationType, exploration_type

from torchrl_goalmap import keys


class GaussianEpsilonNoise(TensorDictModuleBase):
    """``a ← clip(a + N(0, (noise_std·a_max)²))``, then with prob. ``random_eps`` ``a ~ U(low, high)``.

    ``scheduled``: both scaled by the ``scale`` buffer (:meth:`set_scale`), an exploration
    schedule; off, the arithmetic is the constant noise's exactly."""

    def __init__(
        self,
        action_spec,
        noise_std: float = 0.2,
        random_eps: float = 0.3,
        action_key=keys.ACTION,
        scheduled: bool = False,
    ):
        super().__init__()
        self.in_keys = self.out_keys = [action_key]
        self.register_buffer("low", torch.as_tensor(action_spec.space.low, dtype=torch.float32))
        self.register_buffer("high", torch.as_tensor(action_spec.space.high, dtype=torch.float32))
        self.noise_std, self.random_eps, self.action_key = noise_std, random_eps, action_key
        # what is left of noise_std and random_eps under a schedule (set_scale); a buffer, so
        # that it travels with the policy's weights to collector workers
        # only a scheduled noise has the buffer: the constant one's state (in checkpoints of
        # the collection policy) stays what it always was
        self.scheduled = scheduled  # fixed at construction: collector workers get a copy
        if scheduled:
            self.register_buffer("scale", torch.ones(()))

    def set_scale(self, scale: float) -> None:
        """Scales ``noise_std`` and ``random_eps`` by ``scale`` (an exploration schedule)."""
        if not self.scheduled:
            raise ValueError("set_scale on a noise made without scheduled=True")
        self.scale.fill_(scale)

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        if exploration_type() in (
            ExplorationType.DETERMINISTIC,
            ExplorationType.MODE,
            ExplorationType.MEAN,
        ):
            return td
        action = td.get(self.action_key)
        half = (self.high - self.low) / 2
        std, eps = self.noise_std, self.random_eps
        if self.scheduled:
            std, eps = std * self.scale, eps * self.scale
        noisy = action + std * half * torch.randn_like(action)
        noisy = torch.maximum(torch.minimum(noisy, self.high), self.low)
        uniform = self.low + (self.high - self.low) * torch.rand_like(action)
        pick = torch.rand(action.shape[:-1] + (1,), device=action.device) < eps
        td.set(self.action_key, torch.where(pick, uniform, noisy))
        return td
