"""Training loops: the goal-conditioned policy (DDPG + HER) and the distance head."""

from torchrl_goalmap.training.distance import build_tuples, train_distance_head
from torchrl_goalmap.training.policy import DDPGUpdater, PolicyResult, train_policy

__all__ = ["DDPGUpdater", "PolicyResult", "build_tuples", "train_distance_head", "train_policy"]
