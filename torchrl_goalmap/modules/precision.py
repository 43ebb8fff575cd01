"""Precision of the DDPG update: ``optim.precision``.

``float32`` (the default) runs the update in float32 throughout. ``bfloat16`` runs the hidden
layers of actor and critic under ``torch.autocast(dtype=torch.bfloat16)`` inside the update only:
weights, gradients, optimiser state, the normaliser, the output layers (so Q and the action keep
float32 resolution: bfloat16 resolves only 0.125 near Q = -16) and the losses stay float32, and
collection and evaluation never see bfloat16. It pays on processors with bfloat16 matrix units
(``amx_bf16`` / ``avx512_bf16`` in /proc/cpuinfo): ``benchmarks/update_precision.py`` times it.
Elsewhere bfloat16 is emulated and slower. ``auto`` picks bfloat16 where the processor has AMX
(``amx_bf16``: there, measured, about half the update time at batch 1024), float32 elsewhere.
"""

from __future__ import annotations

from functools import cache

import torch
from torch import nn

from torchrl_goalmap.errors import ConfigError

PRECISIONS: dict[str, torch.dtype | None] = {"float32": None, "bfloat16": torch.bfloat16}
AUTO = "auto"


@cache
def cpu_bf16_flags() -> tuple[str, ...]:
    """The processor's bfloat16 instruction sets (``/proc/cpuinfo`` flags); () where unknown."""
    try:
        with open("/proc/cpuinfo") as f:
            flags = next(
                (line.split(":", 1)[1].split() for line in f if line.startswith("flags")), []
            )
    except OSError:
        flags = []
    return tuple(sorted(f for f in flags if "bf16" in f))


def hidden_dtype(name: str) -> torch.dtype | None:
    """The autocast dtype of ``optim.precision=name`` (``None``: float32 throughout)."""
    if name == AUTO:
        return torch.bfloat16 if "amx_bf16" in cpu_bf16_flags() else None
    if name not in PRECISIONS:
        valid = ", ".join(map(repr, [*PRECISIONS, AUTO]))
        raise ConfigError(f"optim.precision={name!r}; valid: {valid}")
    return PRECISIONS[name]


def mlp_forward(mlp: nn.Module, x: torch.Tensor, dtype: torch.dtype | None = None) -> torch.Tensor:
    """``mlp(x)``; with ``dtype``, every layer but the last under autocast to ``dtype``, the last
    (a ``Linear``) in float32. A module that is not such a sequence runs wholly under autocast."""
    if dtype is None:
        return mlp(x)
    layers = list(mlp) if isinstance(mlp, nn.Sequential) else []
    if not layers or not isinstance(layers[-1], nn.Linear):
        with torch.autocast(x.device.type, dtype=dtype):
            return mlp(x).float()
    with torch.autocast(x.device.type, dtype=dtype):
        for layer in layers[:-1]:
            x = layer(x)
    return layers[-1](x.float())
