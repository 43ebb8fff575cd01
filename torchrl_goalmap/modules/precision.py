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
from weakref import WeakKeyDictionary

import torch
import torch.nn.functional as F
from torch import nn
from torch.nn.modules import module as _module
from torchrl.modules import MLP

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
    (a ``Linear``) in float32. A module that is not such a sequence runs wholly under autocast.

    An MLP of ``Linear (ReLU Linear)*`` with no hooks (the actor's and critic's) runs through
    the layers' functionals: the same operations on the same tensors (each layer's parameters
    read at the call, so ``functional_call`` and ``to_module`` swaps hold), without seven
    ``nn.Module`` calls per MLP (``benchmarks/update_pairs.py`` times the update with and without
    them). Anything else, or a hook anywhere on it, runs as the module does.
    """
    layers = _linear_relu_layers(mlp)
    if layers is not None:
        return _run_linear_relu(layers, x, dtype)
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


def _linear_relu_layers(mlp: nn.Module) -> tuple[nn.Module, ...] | None:
    """``mlp``'s layers if it computes exactly ``Linear (ReLU Linear)*`` (an ``nn.Sequential``,
    or torchrl's ``MLP`` with an unshaped output) and no hook would run; else ``None``.

    The layout is worked out once per MLP and re-checked at each call by what can change it:
    the same layer objects in the MLP, and every hook dictionary ``nn.Module.__call__`` reads
    (the MLP's, each layer's, the global ones) still empty. A hook added later, or a layer
    swapped in, takes the module's route from that call on.
    """
    if type(mlp) is MLP and mlp._reshape_out:
        return None
    entry = _LAYOUTS.get(mlp)
    if entry is None or entry[0] != tuple(mlp._modules.values()):
        entry = _LAYOUTS[mlp] = _layout(mlp)
    layers, hook_dicts = entry[1:]
    if (
        layers is None
        or any(hook_dicts)
        or (
            _module._global_forward_hooks
            or _module._global_forward_pre_hooks
            or _module._global_backward_hooks
            or _module._global_backward_pre_hooks
        )
    ):
        return None
    return layers


# per MLP: (its child modules, its Linear/ReLU layers or None, the hook dicts to watch)
_LAYOUTS: WeakKeyDictionary = WeakKeyDictionary()


def _layout(mlp: nn.Module) -> tuple:
    modules = tuple(mlp._modules.values())
    if type(mlp) is not nn.Sequential and type(mlp) is not MLP:
        return modules, None, ()
    layers = tuple(mlp)
    if len(layers) % 2 == 0 or any(
        type(layer) is not (nn.ReLU if i % 2 else nn.Linear) for i, layer in enumerate(layers)
    ):
        return modules, None, ()
    hook_dicts = tuple(
        getattr(m, name)
        for m in (mlp, *layers)
        for name in (
            "_forward_hooks",
            "_forward_pre_hooks",
            "_backward_hooks",
            "_backward_pre_hooks",
        )
    )
    return modules, layers, hook_dicts


def _run_linear_relu(
    layers: tuple[nn.Module, ...], x: torch.Tensor, dtype: torch.dtype | None
) -> torch.Tensor:
    """What the modules compute, layer by layer (``dtype``: as :func:`mlp_forward`)."""
    *hidden, last = layers
    if dtype is None:
        return F.linear(_hidden_layers(hidden, x), last.weight, last.bias)
    with torch.autocast(x.device.type, dtype=dtype):
        x = _hidden_layers(hidden, x)
    return F.linear(x.float(), last.weight, last.bias)


def _hidden_layers(hidden: list[nn.Module], x: torch.Tensor) -> torch.Tensor:
    # each parameter read as the module reads it (``functional_call`` and ``to_module`` swaps,
    # which move tensors between a module's dicts, hold)
    for i in range(0, len(hidden), 2):
        linear = hidden[i]
        x = F.linear(x, linear.weight, linear.bias)
        x = x.relu_() if hidden[i + 1].inplace else x.relu()
    return x
