"""The evaluation pipelines as named ``TensorDictSequential`` stages.

``instruction_pipeline``: encoder (instruction → embedding) → planner (embedding → goal) → actor
(observation, goal → action). ``goal`` is an *output* of the sequence, never an input: what the
actor is conditioned on comes from the planner alone.

``oracle_pipeline``: the same actor handed the true goal g* (``target_goal``), the ceiling of the
instruction pipeline.
"""

from __future__ import annotations

from collections import OrderedDict

import torch
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn

from torchrl_goalmap import keys


class _Hold(nn.Module):
    def __init__(self, hold_action: torch.Tensor | None):
        super().__init__()
        self.register_buffer("hold_action", hold_action)

    def forward(self, action: torch.Tensor, understood: torch.Tensor) -> torch.Tensor:
        still = torch.zeros_like(action) if self.hold_action is None else self.hold_action
        return torch.where(understood, action, still.to(action).expand_as(action))


def hold_if_not_understood(
    hold_action: torch.Tensor | None = None,
    action_key=keys.ACTION,
    understood_key=keys.UNDERSTOOD,
) -> TensorDictModule:
    """``action`` → ``hold_action`` where the planner did not understand the instruction: the
    arm holds its position instead of moving toward a guessed goal. ``hold_action``: the
    policy's action that means "stay" in its own action space
    (:func:`~torchrl_goalmap.envs.action_spaces.hold_action` finds it); ``None``: zero, which
    is "stay" for Fetch's displacement actions and the shipped frames."""
    return TensorDictModule(
        _Hold(hold_action), in_keys=[action_key, understood_key], out_keys=[action_key]
    )


def instruction_pipeline(
    encoder, planner, actor, hold: bool = True, hold_action: torch.Tensor | None = None
) -> TensorDictSequential:
    stages = OrderedDict(encoder=encoder, planner=planner, actor=actor)
    if hold:
        stages["hold"] = hold_if_not_understood(hold_action)
    return TensorDictSequential(stages)


def oracle_pipeline(actor) -> TensorDictSequential:
    reveal = TensorDictModule(nn.Identity(), in_keys=[keys.TARGET_GOAL], out_keys=[keys.GOAL])
    return TensorDictSequential(OrderedDict(reveal_goal=reveal, actor=actor))
