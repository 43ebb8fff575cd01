"""Collection: TorchRL's collectors over the Fetch envs, and deterministic evaluation episodes."""

from torchrl_goalmap.collectors.episodes import episode_metrics, run_episodes
from torchrl_goalmap.collectors.local import busy_cores, make_collector, shutdown_collector

__all__ = [
    "episode_metrics",
    "busy_cores",
    "make_collector",
    "run_episodes",
    "shutdown_collector",
]
