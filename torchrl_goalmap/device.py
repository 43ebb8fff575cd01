"""The learner's device, from the recipe's ``device`` key."""

from __future__ import annotations

import torch

from torchrl_goalmap.errors import ConfigError


def resolve_device(name: str) -> torch.device:
    """``auto``: CUDA when this machine has it, else CPU; ``cuda`` where there is none is an
    error that says so (a recipe moved from a GPU machine should not silently run 50x slower)."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise ConfigError(
            "recipe key 'device': 'cuda' but torch sees no CUDA device here; valid: auto, cpu"
        )
    return torch.device(name)
