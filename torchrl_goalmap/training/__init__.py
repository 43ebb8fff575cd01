"""Training loops over built parts: the goal-conditioned policy (DDPG + HER), behaviour cloning
and the distance head. From a recipe: :mod:`torchrl_goalmap.workflows.train`."""

from torchrl_goalmap.training.distance import build_tuples, train_distance_head
from torchrl_goalmap.training.policy import PolicyLoop, PolicyResult, Updater

__all__ = ["Updater", "PolicyLoop", "PolicyResult", "build_tuples", "train_distance_head"]
