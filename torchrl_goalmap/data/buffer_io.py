"""The replay buffer in a checkpoint, without pickle.

TorchRL's ``ReplayBuffer.dumps``/``loads`` write its writer's and sampler's state with ``pickle``
and read it back with ``pickle.load``: a run directory handed over by someone else could then
run code on ``--resume``. Here the stored transitions are one flat dict of tensors, loaded with
``torch.load(weights_only=True)``, and the writer's position is a plain integer beside them.
Both the HER buffer and the plain one (a ``LazyTensorStorage`` with a round-robin writer) are
restored exactly: the same transitions at the same storage indices, the next write where it
would have gone.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict

from torchrl_goalmap.errors import CheckpointError

BUFFER_FORMAT = "torchrl_goalmap.replay_buffer/1"


def buffer_state(buffer) -> dict:
    """What :func:`load_buffer_state` restores: the stored transitions and the writer cursor."""
    n = len(buffer)
    # a copy of the stored rows: a slice is a view, and torch.save writes a view's whole
    # storage (the buffer's capacity, however little of it is filled)
    data = buffer.storage[:n].clone() if n else None
    return {
        "format": BUFFER_FORMAT,
        "len": n,
        "capacity": buffer.storage.max_size,
        "cursor": int(buffer.writer.state_dict().get("_cursor", n)),
        "data": {} if data is None else data.flatten_keys("/").to_dict(),
    }


class BufferPart:
    """A replay buffer as a checkpoint part: its ``state_dict`` is :func:`buffer_state`'s,
    ``load_state_dict`` refills an empty buffer of the same capacity from it."""

    def __init__(self, buffer):
        self.buffer = buffer

    def state_dict(self) -> dict:
        return buffer_state(self.buffer)

    def load_state_dict(self, state: dict) -> None:
        load_buffer_state(self.buffer, state)


def load_buffer_state(buffer, state: dict) -> None:
    """Refills an empty ``buffer`` of the same capacity from :func:`buffer_state`'s state."""
    if not isinstance(state, dict) or state.get("format") != BUFFER_FORMAT:
        raise CheckpointError(f"the saved replay buffer is not of format {BUFFER_FORMAT!r}")
    if state["capacity"] != buffer.storage.max_size:
        raise CheckpointError(
            f"the saved replay buffer holds a capacity of {state['capacity']}; this run's "
            f"buffer has {buffer.storage.max_size} (buffer.size)"
        )
    n = int(state["len"])
    if n:
        flat = state["data"]
        if not isinstance(flat, dict) or not all(
            isinstance(v, torch.Tensor) for v in flat.values()
        ):
            raise CheckpointError("the saved replay buffer does not hold tensors")
        data = TensorDict(flat, batch_size=[n]).unflatten_keys("/")
        buffer.extend(data)  # indices 0..n-1, as stored
    # the next write where it would have gone: the writer's own state, its cursor set
    writer_state = buffer.writer.state_dict()
    writer_state["_cursor"] = int(state["cursor"]) % max(buffer.storage.max_size, 1)
    buffer.writer.load_state_dict(writer_state)
