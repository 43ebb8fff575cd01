"""Running mean/std normalisation of observations and goals, as in the HER paper.

The statistics deliberately live in a plain object, not in ``nn.Module`` buffers: ``DDPGLoss``
clones every buffer of the networks it is handed into its target parameters and ``SoftUpdate``
would then Polyak-average the statistics. Held here, actor, critic and their target copies all
read the same, current statistics. They are saved and loaded with the policy checkpoint.
"""

from __future__ import annotations

import torch


def normalise(
    x: torch.Tensor, mean: torch.Tensor, std: torch.Tensor, clip_obs: float, clip_range: float
) -> torch.Tensor:
    """``clip((clip(x, ±clip_obs) − mean) / std, ±clip_range)``: the first clamp's new tensor,
    shifted and scaled in place; ``x`` is left alone. The last clamp is not in place: torch.func
    has no batching rule for an in-place clamp, and the ensembles of TD3 and the SAC family
    run their critics under ``vmap``."""
    return x.clamp(-clip_obs, clip_obs).sub_(mean).div_(std).clamp(-clip_range, clip_range)


class RunningNormalizer:
    """``clip((clip(x, ±clip_obs) − mean) / std, ±clip_range)`` with running statistics.

    Args:
        size: feature size.
        eps: floor of the standard deviation (HER paper: 0.01).
        clip_range: clip of the normalised value (HER paper: 5).
        clip_obs: clip of the raw input before normalising (HER paper: 200).
    """

    def __init__(
        self, size: int, eps: float = 0.01, clip_range: float = 5.0, clip_obs: float = 200.0
    ):
        self.size, self.eps, self.clip_range, self.clip_obs = size, eps, clip_range, clip_obs
        self.count = torch.zeros((), dtype=torch.float64)
        self.sum = torch.zeros(size, dtype=torch.float64)
        self.sumsq = torch.zeros(size, dtype=torch.float64)
        self.mean = torch.zeros(size)
        self.std = torch.ones(size)

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        x = x.reshape(-1, self.size).clamp(-self.clip_obs, self.clip_obs).double()
        self.count += x.shape[0]
        self.sum += x.sum(0)
        self.sumsq += x.pow(2).sum(0)
        mean = self.sum / self.count
        var = (self.sumsq / self.count - mean.pow(2)).clamp_min(self.eps**2)
        self.mean = mean.float()
        self.std = var.sqrt().float()

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        return normalise(x, self.mean, self.std, self.clip_obs, self.clip_range)

    def to(self, device) -> RunningNormalizer:
        """Moves the statistics (in place: actor and critic keep reading this object)."""
        for name in ("count", "sum", "sumsq", "mean", "std"):
            setattr(self, name, getattr(self, name).to(device))
        return self

    def state_dict(self) -> dict[str, torch.Tensor]:
        return {
            "count": self.count,
            "sum": self.sum,
            "sumsq": self.sumsq,
            "mean": self.mean,
            "std": self.std,
        }

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        for name in ("count", "sum", "sumsq", "mean", "std"):
            value = state[name]
            if name in ("sum", "sumsq", "mean", "std") and value.shape != (self.size,):
                raise ValueError(
                    f"normaliser statistic {name!r} has shape {tuple(value.shape)}, expected ({self.size},)"
                )
            # on this normaliser's device, whichever device wrote the checkpoint
            setattr(self, name, value.to(self.mean.device, copy=True))


class GoalObsNormalizer:
    """The pair of normalisers shared by actor and critic: one for ``observation``, one for ``goal``.

    Goals are normalised with statistics of achieved goals too, so relabelled goals (HER) are in
    range from the start.
    """

    def __init__(self, obs_dim: int, goal_dim: int, **kwargs):
        self.observation = RunningNormalizer(obs_dim, **kwargs)
        self.goal = RunningNormalizer(goal_dim, **kwargs)

    def update(self, observation: torch.Tensor, *goals: torch.Tensor) -> None:
        self.observation.update(observation)
        for g in goals:
            self.goal.update(g)

    def to(self, device) -> GoalObsNormalizer:
        self.observation.to(device)
        self.goal.to(device)
        return self

    def state_dict(self) -> dict:
        return {"observation": self.observation.state_dict(), "goal": self.goal.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        self.observation.load_state_dict(state["observation"])
        self.goal.load_state_dict(state["goal"])


class NormalizerSnapshot(torch.nn.Module):
    """The normaliser's current statistics as *buffers*, for policies that run in other processes.

    A collector ships a policy's parameters and buffers to its workers; the learner's
    :class:`GoalObsNormalizer` is deliberately invisible to that (see above). The collection
    policy holds this snapshot instead, refreshed with :meth:`sync_from` before each weight update.
    Same call interface: ``snapshot.observation(x)``, ``snapshot.goal(x)``.
    """

    def __init__(self, normalizer: GoalObsNormalizer):
        super().__init__()
        self._clip = {}
        for name in ("observation", "goal"):
            part: RunningNormalizer = getattr(normalizer, name)
            self.register_buffer(f"{name}_mean", part.mean.clone())
            self.register_buffer(f"{name}_std", part.std.clone())
            self._clip[name] = (part.clip_obs, part.clip_range)

    @torch.no_grad()
    def sync_from(self, normalizer: GoalObsNormalizer) -> None:
        for name in ("observation", "goal"):
            part = getattr(normalizer, name)
            getattr(self, f"{name}_mean").copy_(part.mean)
            getattr(self, f"{name}_std").copy_(part.std)

    def _apply_norm(self, name: str, x: torch.Tensor) -> torch.Tensor:
        clip_obs, clip_range = self._clip[name]
        return normalise(
            x, getattr(self, f"{name}_mean"), getattr(self, f"{name}_std"), clip_obs, clip_range
        )

    def observation(self, x: torch.Tensor) -> torch.Tensor:
        return self._apply_norm("observation", x)

    def goal(self, x: torch.Tensor) -> torch.Tensor:
        return self._apply_norm("goal", x)
