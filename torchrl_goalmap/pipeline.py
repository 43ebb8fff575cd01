"""The evaluation pipelines as named ``TensorDictSequential`` stages.

``instruction_pipeline``: encoder (instruction → embedding) → planner (embedding → goal) → actor
(observation, goal → action). ``goal`` is an *output* of the sequence, never an input: what the
actor is conditioned on comes from the planner alone.

``oracle_pipeline``: the same actor handed the true goal g* (``target_goal``), the ceiling of the
instruction pipeline.
"""
from __future__ import annotations

from collections import OrderedDict

from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn

from torchrl_goalmap import keys


def instruction_pipeline(encoder, planner, actor) -> TensorDictSequential:
    return TensorDictSequential(OrderedDict(encoder=encoder, planner=planner, actor=actor))


def oracle_pipeline(actor) -> TensorDictSequential:
    reveal = TensorDictModule(nn.Identity(), in_keys=[keys.TARGET_GOAL], out_keys=[keys.GOAL])
    return TensorDictSequential(OrderedDict(reveal_goal=reveal, actor=actor))
