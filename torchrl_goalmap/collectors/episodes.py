"""Deterministic episodes of a policy and their metrics: success and goal error."""

from __future__ import annotations

import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_goalmap import keys
from torchrl_goalmap.envs.goal_env import episode_steps


@torch.no_grad()
def run_episodes(
    env, policy, episodes: int, max_steps: int | None = None, frame=None
) -> list[TensorDict]:
    """``episodes`` deterministic rollouts, one tensordict ``[T]`` each, ``T`` up to
    ``max_steps`` (default: the task's episode length; an episode that ends at its goal is
    shorter). ``frame()``, when given, is called on the state after the reset and after every
    step: ``T + 1`` calls an episode (``EnvBase.rollout``'s own callback misses the first state
    and the last)."""
    max_steps = max_steps or episode_steps(env)
    out = []
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        for _ in range(episodes):
            if frame is None:
                out.append(env.rollout(max_steps, policy, break_when_any_done=True))
                continue
            start = env.reset()
            frame()
            out.append(
                env.rollout(
                    max_steps,
                    policy,
                    break_when_any_done=True,
                    auto_reset=False,
                    tensordict=start,
                    callback=lambda *_: frame(),
                )
            )
            frame()
    return out


def episode_metrics(rollouts: list[TensorDict]) -> dict:
    """Success of the final step (the HER convention), and ‖goal − target_goal‖ when known."""
    success = torch.stack([td["next", keys.SUCCESS][-1].float().reshape(()) for td in rollouts])
    metrics = {"success_rate": success.mean().item(), "episodes": len(rollouts)}
    if keys.TARGET_GOAL in rollouts[0].keys() and keys.GOAL in rollouts[0].keys():
        err = torch.stack([(td[keys.GOAL][0] - td[keys.TARGET_GOAL][0]).norm() for td in rollouts])
        metrics["goal_error_m"] = err.mean().item()
    return metrics
