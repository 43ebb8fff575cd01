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
    def forward(self, action: torch.Tensor, understood: torch.Tensor) -> torch.Tensor:
        # Fetch actions are gripper displacements (and the finger command): zero holds still.
        return torch.where(understood, action, torch.zeros_like(action))


def hold_if_not_understood(
    action_key=keys.ACTION, understood_key=keys.UNDERSTOOD
) -> TensorDictModule:
    """``action`` → 0 where the planner did not understand the instruction: the arm holds its
    position instead of moving toward a guessed goal."""
    return TensorDictModule(_Hold(), in_keys=[action_key, understood_key], out_keys=[action_key])


def instruction_pipeline(encoder, planner, actor, hold: bool = True) -> TensorDictSequential:
    stages = OrderedDict(encoder=encoder, planner=planner, actor=actor)
    if hold:
        stages["hold"] = hold_if_not_understood()
    return TensorDictSequential(stages)


def oracle_pipeline(actor) -> TensorDictSequential:
    reveal = TensorDictModule(nn.Identity(), in_keys=[keys.TARGET_GOAL], out_keys=[keys.GOAL])
    return TensorDictSequential(OrderedDict(reveal_goal=reveal, actor=actor))
