"""Losses: DDPG for goal-conditioned agents (TorchRL's ``DDPGLoss``) and its target update."""

from torchrl_goalmap.objectives.ddpg import ForeachSoftUpdate, GoalDDPGLoss

__all__ = ["ForeachSoftUpdate", "GoalDDPGLoss"]
