"""Behaviour cloning's data: (instruction, observation, action) pairs of an expert, and the
replay buffer that serves them as TorchRL's offline examples do (a fixed storage, sampled
without replacement)."""

from __future__ import annotations

from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, SamplerWithoutReplacement, TensorDictReplayBuffer

from torchrl_goalmap import keys

PAIR_KEYS = (keys.INSTRUCTION, keys.OBSERVATION, keys.ACTION)


def expert_pairs(rollouts: list[TensorDict], pairs: int) -> TensorDict:
    """The first ``pairs`` state-action pairs of ``rollouts`` (whole episodes, in order; the last
    one cut where the count is reached). Only the instruction, the observation and the expert's
    action are kept: no goal reaches the clone."""
    steps = TensorDict.cat([td.select(*PAIR_KEYS) for td in rollouts], 0)
    if steps.shape[0] < pairs:
        raise ValueError(f"{steps.shape[0]} steps recorded, {pairs} pairs asked for")
    return steps[:pairs].clone()


def make_pairs_buffer(data: TensorDict, batch_size: int) -> TensorDictReplayBuffer:
    """``data`` in a buffer that draws batches of ``batch_size`` without replacement (an epoch
    visits every pair once), refilling as each epoch ends."""
    buffer = TensorDictReplayBuffer(
        storage=LazyTensorStorage(data.shape[0]),
        sampler=SamplerWithoutReplacement(drop_last=False),
        batch_size=min(batch_size, data.shape[0]),
    )
    buffer.extend(data)
    return buffer
