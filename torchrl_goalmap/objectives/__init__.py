"""Losses: DDPG for goal-conditioned agents (TorchRL's ``DDPGLoss``), as a module and as the
pure function it calls."""

from torchrl_goalmap.objectives.ddpg import (
    LOSS_TERMS,
    GoalDDPGLoss,
    LossTerms,
    Networks,
    Transitions,
    actor_loss,
    critic_loss,
    ddpg_loss,
)

__all__ = [
    "LOSS_TERMS",
    "GoalDDPGLoss",
    "LossTerms",
    "Networks",
    "Transitions",
    "actor_loss",
    "critic_loss",
    "ddpg_loss",
]
