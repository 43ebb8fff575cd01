"""One place that seeds every random stream a run draws from."""

from __future__ import annotations

import numpy as np
import torch


def seed_everything(seed: int) -> None:
    """Seeds torch's and numpy's global generators (envs are seeded by their factories)."""
    torch.manual_seed(seed)
    np.random.seed(seed)
