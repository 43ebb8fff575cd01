"""The optimiser settings every trainer of the library shares (stage 2's DDPG, the distance head,
behaviour cloning), so that no method is compared on a slower code path than another."""

from __future__ import annotations

import torch


def adam_implementation(params: list[torch.Tensor]) -> dict:
    """Adam's keyword for its fastest implementation on these parameters' device: ``fused`` (one
    kernel per step for all tensors: CPU and CUDA) or ``foreach`` (one multi-tensor launch per
    operation). Both compute the same update as the default per-tensor loop, which CPU Adam
    otherwise uses (benchmarks/throughput.py times the three, ``update_ms``)."""
    if all(
        p.device.type in ("cpu", "cuda") and p.dtype in (torch.float32, torch.float64)
        for p in params
    ):
        return {"fused": True, "foreach": False}
    return {"fused": False, "foreach": True}
