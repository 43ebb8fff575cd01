"""Saving and loading the trained parts. Files hold only tensors and plain values and load with
``torch.load(weights_only=True)``; a missing, corrupt or mismatched file is a ``CheckpointError``."""

from __future__ import annotations

from pathlib import Path

import torch

from torchrl_goalmap.errors import CheckpointError

POLICY_FORMAT = "torchrl_goalmap.policy/1"
DISTANCE_FORMAT = "torchrl_goalmap.distance/3"
# training checkpoints (policy, RL baseline, BC): training/checkpointer.py


def save(obj: dict, path: str | Path) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(obj, tmp)
    tmp.replace(path)  # atomic: a crash mid-write never leaves a half-written checkpoint


# The largest file goalmap writes is a replay buffer (a million Fetch transitions: a few hundred
# MB); a file past this is not one of its checkpoints.
MAX_CHECKPOINT_BYTES = 8 << 30


def read(path: str | Path, what: str = "checkpoint"):
    """``torch.load(weights_only=True)`` of ``path``; missing, oversized or unreadable is a
    ``CheckpointError``."""
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"{what} {str(path)!r} not found")
    if not path.is_file():
        raise CheckpointError(f"{what} {str(path)!r} is not a file")
    if path.stat().st_size > MAX_CHECKPOINT_BYTES:
        raise CheckpointError(
            f"{what} {str(path)!r} is {path.stat().st_size} bytes; at most "
            f"{MAX_CHECKPOINT_BYTES} are read"
        )
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # noqa: BLE001 - any unpickling failure means a bad file
        raise CheckpointError(
            f"{what} {str(path)!r} is corrupt or not a torch file ({type(err).__name__})"
        ) from None


def load(path: str | Path, expected_format: str) -> dict:
    obj = read(path)
    fmt = obj.get("format") if isinstance(obj, dict) else None
    if fmt != expected_format:
        raise CheckpointError(
            f"checkpoint {str(path)!r} has format {fmt!r}; expected {expected_format!r}"
        )
    return obj
