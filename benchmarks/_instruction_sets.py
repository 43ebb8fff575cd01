"""Instruction sets drawn at random, not designed: the benchmarks' own generator.

A *code map* sends a goal to an instruction code. ``affine``: c = A·u + b with u the goal scaled
to [-1, 1]³, A a random (d × 3) matrix of random scale and b a random offset; ``smooth``: a
random two-layer tanh network of u (non-linear but smooth). Demonstrations are placed uniformly
at random in the task's goal box. Nothing in the library or its recipes is tuned on these draws:
they exist only here, generated from the seed given.
"""

from __future__ import annotations

import torch

from torchrl_goalmap.data.instructions import NUMERIC, InstructionSet
from torchrl_goalmap.envs import goal_box


class CodeMap:
    def __init__(self, task: str, family: str, seed: int, code_dim: int = 4):
        g = torch.Generator().manual_seed(seed)
        self.task, self.family, self.code_dim = task, family, code_dim
        self.low, self.high = goal_box(task)
        self.g = g
        scale = torch.exp(torch.empty(()).uniform_(-1.0, 1.0, generator=g))
        if family == "affine":
            self.A = torch.randn(code_dim, 3, generator=g) * scale
            self.b = torch.randn(code_dim, generator=g) * 2.0
        elif family == "smooth":
            self.W1 = torch.randn(16, 3, generator=g) * 1.5
            self.b1 = torch.randn(16, generator=g)
            self.W2 = torch.randn(code_dim, 16, generator=g) * scale / 4**0.5
            self.b = torch.randn(code_dim, generator=g)
        else:
            raise ValueError(f"unknown code family {family!r}")

    def unit(self, goals: torch.Tensor) -> torch.Tensor:
        half = ((self.high - self.low) / 2).clamp_min(1e-6)
        return (goals - (self.high + self.low) / 2) / half

    def codes(self, goals: torch.Tensor) -> torch.Tensor:
        u = self.unit(goals)
        if self.family == "affine":
            return u @ self.A.T + self.b
        return torch.tanh(u @ self.W1.T + self.b1) @ self.W2.T + self.b

    def goals(self, n: int) -> torch.Tensor:
        """``n`` goals uniform in the goal box (a flat axis stays at its value)."""
        return self.low + (self.high - self.low) * torch.rand(n, 3, generator=self.g)

    def draw(self, n: int) -> InstructionSet:
        goals = self.goals(n)
        codes = self.codes(goals).float()
        return InstructionSet(NUMERIC, codes.tolist(), codes, goals.float())
